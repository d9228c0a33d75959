"""hardware_bridge: a real axis, through its UDP I/O device, on plant_sim's topics.

Swap ``plant_sim`` for this node and nothing else changes: it publishes
``pneumrac/state`` (t,x,xdot,xddot,pa,pb; SI, Pa absolute) from the device's sensor
frames and sends the ``voltage`` of each ``pneumrac/valve_cmd`` to the device
(docs/protocol.md), through ``hw.link.HostLink`` in a safety thread of its own. The
safety rules (``hw.safety``: soft limits, watchdogs, latched faults cleared by
``~/clear_fault``, a second commander), the monitor process that commands SAFE when
this process stalls, the calibration and the filters are in docs/hardware.md.
``joint_states`` carries the axis for the robot model. Status on ``/diagnostics``
(OK running, WARN waiting, ERROR fault), counters and the loop's timing on
``~/diagnostics``. On shutdown the valve goes to the safe state.
"""

import collections
import gc
import json
import math
import os
import socket
import subprocess
import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from std_srvs.srv import Trigger

from .. import contract as c
from ..core import plausibility
from ..core.errors import ParameterError
from ..hw.link import LINK_COUNTERS, HostLink
from ..hw.monitor import MON_BEAT, MON_PARAMS, MON_QUIT, MON_TOOK_OVER
from ..hw.safety import SHUTDOWN_SAFE_FRAMES
from . import io, runtime
from .diagnostics import SourceWatch
from .params import declare_from_schema

NODE = 'hardware_bridge'
DIAGNOSTICS = LINK_COUNTERS + ('dropped_valve_cmd',)
DIAG_TIMER_S = 0.02            # the executor's diagnostics timer (a change is published this soon)
DIAG_PERIOD_S = 0.5
BEAT_S = 0.005                 # the safety thread beats to the monitor at most this often
_MONITOR_CODE = 'import sys; from pneumrac_ros.hw.monitor import main; sys.exit(main())'
_PACKAGE_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _labeled_msg(fields, values):
    """A Float64MultiArray with ``fields`` as its layout label (private helper: io's
    make_msg only knows the contract topics)."""
    msg = Float64MultiArray()
    n = len(fields)
    msg.layout.dim = [MultiArrayDimension(label=','.join(fields), size=n, stride=n)]
    msg.data = [float(v) for v in values]
    return msg


class HardwareBridge(Node):
    """The bridge node; see the module docstring."""

    def __init__(self, **node_kwargs):
        super().__init__(NODE, **node_kwargs)
        self.values = declare_from_schema(self, NODE, apply=self._on_params)
        self.lock = threading.Lock()
        self._alive = True
        self._shut = False
        self._last_beat = -math.inf
        self._last_diag = -math.inf
        self.pub_state = io.Publisher(self, c.STATE, io.STATE_QOS)
        # States reach the loop from the executor thread: the safety thread hands each one
        # over (it never waits on the middleware, and in a composed process the
        # controllers it feeds run where their timers and parameters do).
        self._states = collections.deque()
        self._hand_over = io.CallSoon(self, self._publish_states)
        p = self.values
        self.joints = io.JointStates(self, p['joint_name'], p['joint_state_rate_hz'], p['rate_hz'],
                                     p['area_a'], p['area_b'], p['atmospheric_pressure'])
        try:
            self.link = HostLink(self.values, self._publish_state, self._log_line, self._beat,
                                 published=self._hand_over.trigger)
        except ValueError as exc:
            name, _, rule = str(exc).partition(': ')
            raise ParameterError(name, rule) from None
        try:
            self.monitor, self.mon_ctl = self._start_monitor()
        except BaseException:
            self.link.close()
            raise
        # /diagnostics is absolute on purpose: the standard topic of the diagnostics tools.
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics',
                                              QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        self.pub_counters = self.create_publisher(Float64MultiArray, '~/diagnostics', io.LATCHED_QOS)
        self.valve_in = io.InputCheck(c.VALVE_CMD, self.get_logger(), limits=plausibility.valve_cmd())
        io.subscribe(self, c.VALVE_CMD, self._on_valve, io.input_qos(True, command=True))
        # Two publishers of valve commands would take turns at a real valve: a fault, the
        # safe state, until one is gone and ~/clear_fault is called.
        self.sources = SourceWatch(self, [c.relative(c.VALVE_CMD)], on_change=self._on_second_source)
        self.create_timer(1.0, self.sources.check, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.create_service(Trigger, '~/clear_fault', self._on_clear_fault)
        self.create_timer(DIAG_TIMER_S, self._on_diag_timer, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.thread = threading.Thread(target=self.link.serve, args=(self.lock, lambda: self._alive),
                                       name='hardware_bridge_safety', daemon=True)
        # everything built so far lives as long as the node: out of the garbage collector's
        # way, so that its full collections (milliseconds) do not pause the loop
        gc.collect()
        gc.freeze()
        self.thread.start()
        p, bind = self.values, self.link.bind
        self.get_logger().info(
            f"listening on udp://{bind[0]}:{bind[1]} for the device at udp://{p['device_address']}:"
            f"{p['device_port']} ({p['rate_hz']:g} Hz; sensor_timeout_s {p['sensor_timeout_s']:g} s, "
            f"command_timeout_s {p['command_timeout_s']:g} s; monitor process {self.monitor.pid}); "
            'safe state until the device streams and the controllers command')

    # ------------------------------------------------------------------ the monitor process
    def _monitor_settings(self):
        p = self.values
        return MON_PARAMS + json.dumps({
            'timeout': min(p['sensor_timeout_s'], p['command_timeout_s']),
            'null': p['valve_null_voltage'], 'device': list(self.link.device)}).encode()

    def _start_monitor(self):
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        udp_fd = self.link.sock.fileno()
        env = dict(os.environ)
        env['PYTHONPATH'] = _PACKAGE_ROOT + os.pathsep + env.get('PYTHONPATH', '')
        try:
            monitor = subprocess.Popen(
                [sys.executable, '-c', _MONITOR_CODE, str(udp_fd), str(theirs.fileno())],
                pass_fds=(udp_fd, theirs.fileno()), env=env, stdin=subprocess.DEVNULL)
        except OSError:
            ours.close()
            raise
        finally:
            theirs.close()
        ours.send(self._monitor_settings())
        return monitor, ours

    def _beat(self):
        """Called by the safety thread on every iteration (without the lock)."""
        now = time.monotonic()
        if now - self._last_beat < BEAT_S:
            return
        self._last_beat = now
        try:
            self.mon_ctl.send(MON_BEAT, socket.MSG_DONTWAIT)
            msg = self.mon_ctl.recv(4096, socket.MSG_DONTWAIT)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            msg = b''
        if msg.startswith(MON_TOOK_OVER):
            with self.lock:
                self.link.monitor_took_over(now, json.loads(msg[1:])['stalled'])
        elif not msg and self._alive:
            self._log_line('error', 'the monitor process is gone: a stall of this process would not be '
                                    'covered (the device watchdog still is)')
            self._last_beat = math.inf           # say it once

    # ------------------------------------------------------------------ link callbacks
    def _publish_state(self, values):
        """Called by the safety thread for each state: handed over to the executor once the
        frames it read in one go are done (``published``). At start-up this process's other
        work kept the thread from reading for up to 65 ms; handed over one by one, the
        backlog's oldest states reached the controllers first, and their next state was
        65 ms later (valve commands 1.5-2.7 V off null at a take-over)."""
        self._states.append(values)

    def _publish_states(self):
        """Every state handed over goes out; the loop in this process computes on the newest
        only (realtime: a backlog of stale samples would only delay the current one)."""
        states = self._states
        while states:
            values = states.popleft()
            self.pub_state.publish(list(values), local=not states)
            self.joints.sample(values)

    def _log_line(self, severity, text):
        logger = self.get_logger()
        if severity == 'error':
            logger.error(text)
        elif severity == 'warning':
            logger.warning(text)
        else:
            logger.info(text)

    # ------------------------------------------------------------------ commands, service, parameters
    def _on_valve(self, msg):
        values = self.valve_in(msg)
        if values is None:
            self.link.changed = True
            return
        with self.lock:
            self.link.command(time.monotonic(), values[0], values[2])

    def _on_second_source(self, topic, publishers):
        # Two nodes of different names commanding the valve is a fault; the same name twice is
        # most often a force controller restarted after a kill -9 (its ghost leaves the graph
        # when its lease ends): reported, not a fault.
        distinct = sorted(set(publishers))
        detail = (f'{topic} has {len(distinct)} publishing nodes ({", ".join(distinct)}): one '
                  'controller must command the valve') if len(distinct) > 1 else None
        with self.lock:
            self.link.second_source(time.monotonic(), detail)

    def _on_params(self, changes):
        self.get_logger().info('parameters changed: ' + ', '.join(f'{k} = {v}' for k, v in changes.items()))
        with self.lock:
            self.link.changed = True
        if {'sensor_timeout_s', 'command_timeout_s'} & set(changes):
            try:
                self.mon_ctl.send(self._monitor_settings(), socket.MSG_DONTWAIT)
            except OSError:
                pass

    def _on_clear_fault(self, request, response):
        with self.lock:
            response.success, response.message = self.link.clear(time.monotonic())
        if response.success:
            self.get_logger().info(f'~/clear_fault: {response.message}')
        else:
            self.get_logger().warning(f'~/clear_fault: {response.message}')
        return response

    # ------------------------------------------------------------------ diagnostics
    def _on_diag_timer(self):
        now = time.monotonic()
        with self.lock:
            if not (self.link.changed or now - self._last_diag >= DIAG_PERIOD_S):
                return
            snap = self.link.snapshot(now)
        self._last_diag = now
        self._publish_diagnostics(snap)

    def _publish_diagnostics(self, snap):
        values = dict(snap['counters'], dropped_valve_cmd=self.valve_in.dropped)
        self.pub_counters.publish(_labeled_msg(DIAGNOSTICS, [values[k] for k in DIAGNOSTICS]))
        state, faults = snap['state'], snap['faults']
        status = DiagnosticStatus()
        status.name = self.get_fully_qualified_name()
        status.hardware_id = f"udp://{self.values['device_address']}:{self.values['device_port']}"
        if state == 'fault':
            status.level = DiagnosticStatus.ERROR
            status.message = ('FAULT, safe state until ~/clear_fault: '
                              + '; '.join(f'{k}: {v}' for k, v in faults.items()))
        elif state == 'waiting':
            status.level = DiagnosticStatus.WARN
            status.message = f"safe state: waiting for {snap['waiting_for']}"
        else:
            status.level = DiagnosticStatus.OK
            status.message = 'running'
        for level, text in self.sources.problems():
            if status.level < level:
                status.level = level
            status.message += f'; {text}'
        kv = [KeyValue(key='state', value=state), KeyValue(key='faults', value=','.join(faults))]
        kv += [KeyValue(key=k, value=f'{values[k]:g}') for k in DIAGNOSTICS]
        device = snap['device']
        if device:
            kv += [KeyValue(key='device_rx_ok', value=str(device['rx_ok'])),
                   KeyValue(key='device_rx_dropped', value=str(device['rx_dropped']))]
        status.values = kv
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [status]
        self.pub_diag.publish(msg)

    # ------------------------------------------------------------------ shutdown
    def on_shutdown(self):
        """Safe state on the way out (runtime.run calls this from its finally)."""
        if self._shut:
            return
        self._shut = True
        try:
            self._alive = False
            self.thread.join(timeout=1.0)       # its finally: three SAFE frames
            if self.thread.is_alive():
                self.link.safe_now(SHUTDOWN_SAFE_FRAMES)
            self.get_logger().info('shutdown: safe state commanded')
        finally:
            try:
                self.mon_ctl.send(MON_QUIT, socket.MSG_DONTWAIT)
            except OSError:
                pass
            try:
                self.monitor.wait(timeout=2.0)
            except subprocess.TimeoutExpired:
                self.monitor.terminate()
                self.monitor.wait(timeout=2.0)
            self.mon_ctl.close()
            self.link.close()

    def destroy_node(self):
        self.on_shutdown()
        return super().destroy_node()


def main(args=None):
    return runtime.run(HardwareBridge, args)


if __name__ == '__main__':
    sys.exit(main())
