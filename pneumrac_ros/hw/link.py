"""The host's side of the device link: the UDP socket, frames to states, commands to frames.

The hardware_bridge node runs :class:`HostLink` in a thread of its own: each SENSOR
frame from the device becomes a state (calibrated by
:class:`~pneumrac_ros.hw.calibration.Calibration`, differentiated by
:class:`~pneumrac_ros.core.state_filter.StateFilter`) handed to the node at once;
each valve command from the controllers becomes a COMMAND frame, unless the
:class:`~pneumrac_ros.hw.safety.SafetySupervisor` holds the safe state, and then
SAFE commands go out instead. Next to the node's process runs the
:mod:`pneumrac_ros.hw.monitor`, which sends SAFE commands on the same socket when
this loop stops running. No rclpy here.
"""

import collections
import math
import select
import socket
import time

from ..core.latency import LatencyWindow
from ..core.state_filter import StateFilter
from .calibration import Calibration
from .frames import (DROP_REASONS, FLAG_DEVICE_WATCHDOG, FLAG_SAFE, MAX_FRAME, NO_SEQ,
                     CommandFrame, FrameError, HeartbeatFrame, SensorFrame, SequenceCounter,
                     SequenceTracker, bind_udp, new_session, pack, unpack)
from .safety import SAFE_REPEAT_S, SHUTDOWN_SAFE_FRAMES, SafetySupervisor

#: Counters of the host link, in this order on the node's ``~/diagnostics``.
LINK_COUNTERS = ('t', 'frames', 'lost', 'duplicates', 'out_of_order', 'foreign', 'crc', 'version',
                 'malformed', 'timestamp_errors', 'device_restarts', 'commands_sent',
                 'safe_commands_sent', 'stale_valve_cmd', 'safe', 'fault', 'faults_raised',
                 'device_safe', 'device_watchdog', 'loop_latency_mean_s', 'loop_latency_max_s',
                 'loop_latency_p99_s', 'missed_cycles',
                 'stalls', 'monitor_takeovers', 'command_holds')

ANSWERS_KEPT = 512        # sample times remembered, to tag commands with their sensor frame
LATENCY_WINDOW_S = 0.5    # the loop latency's window (mean, p99, max over this long)


def resolve(host, port, what):
    """(IPv4 address, port) of ``host``; raises ValueError naming the parameter."""
    try:
        return socket.gethostbyname(host), port
    except OSError:
        raise ValueError(f"{what}: cannot resolve '{host}' to an IPv4 address") from None


class HostLink:
    """The host's side of the protocol: frames in, state out, commands out, safety.

    ``params``: the hardware_bridge parameters (a dict updated in place by live changes).
    ``publish(values)`` gets each state (t, x, xdot, xddot, pa, pb); ``published()`` is
    called once after the frames read in one go gave states (a backlog that queued while
    this thread could not run goes out as one batch, whose newest state the loop acts on);
    ``log(severity, text)`` each log line; ``beat()`` is called on every loop iteration
    (the monitor's heartbeat). ``serve(lock, running)`` is the loop of the node's safety
    thread; the other entry points (``command``, ``clear``, ``snapshot``,
    ``monitor_took_over``) are called with ``lock`` held.
    """

    def __init__(self, params, publish, log, beat=lambda: None, clock=time.monotonic,
                 published=lambda: None):
        p = params
        self.p = p
        self.publish = publish
        self.published = published
        self._states_out = 0             # states published since the last published()
        self.log_line = log
        self.beat = beat
        self.clock = clock
        self.period = 1.0 / p['rate_hz']
        self.period_us = 1e6 * self.period
        self.cal = Calibration.from_params(p)
        self.filter = StateFilter(p['velocity_filter_hz'], p['acceleration_filter_hz'], self.period,
                                  p['gap_fill_max'])
        self.sup = SafetySupervisor(p)
        self.device = resolve(p['device_address'], p['device_port'], 'device_address')
        bind = resolve(p['bind_address'], p['bind_port'], 'bind_address')
        try:
            self.sock = bind_udp(bind)
        except OSError as exc:
            raise ValueError(f'bind_port: cannot bind UDP {bind[0]}:{bind[1]}: {exc.strerror}') from None
        self.bind = self.sock.getsockname()
        # the loop wakes at least this often, frames or not (watchdogs, SAFE repeats)
        self.tick_s = min(max(0.25 * min(p['sensor_timeout_s'], p['command_timeout_s']), 0.001), 0.01)
        self.session = new_session()
        self.cmd_seq = SequenceCounter()
        self.beat_seq = SequenceCounter()
        self.sensor_track = SequenceTracker()
        self.beat_track = SequenceTracker()
        self.ts_prev = None
        self.ts_base = 0
        self.t_base = 0.0
        self.t_last = None
        self.answers = {}                # sample time t -> (sensor sequence, wall time received)
        self.device_flags = 0
        self.device_beat = None
        self.frames = 0
        self.drops = dict.fromkeys(DROP_REASONS, 0)
        self.foreign = self.timestamp_errors = 0
        self.commands_sent = self.safe_sent = self.send_errors = 0
        self.stale_cmd = self.stalls = self.takeovers = self.holds = 0
        self._holding = False            # the valve put at null for want of a command
        self.latency = LatencyWindow()   # frame arrival -> its valve command, s
        self._lat_t0 = clock()
        self.missed = 0                  # frames whose command came after the next frame
        self._commanded_t = None         # t of the newest state a command answered
        self._last_safe_sent = -math.inf
        self._next_beat = 0.0
        self._last_loop = None
        self._last_state = None
        # (time, state) of the latest transitions: the state when a stall began (_state_at)
        self._transitions = collections.deque(maxlen=16)
        self.changed = True              # something the diagnostics should show at once
        self._log_last = {}

    # ------------------------------------------------------------------ the loop
    def serve(self, lock, running):
        """The safety thread: until ``running()`` is false; ends with SAFE commands."""
        try:
            while running():
                readable = select.select([self.sock], [], [], self.tick_s)[0]
                with lock:
                    now = self.clock()
                    if readable:
                        self._drain(now)
                        if self._states_out:
                            self._states_out = 0
                            self.published()
                    self._tick(now)
                self.beat()
        finally:
            self.safe_now(SHUTDOWN_SAFE_FRAMES)

    def safe_now(self, times=1):
        for _ in range(times):
            self._send_safe(self.clock())

    def close(self):
        self.sock.close()

    def _drain(self, now):
        for _ in range(1000):
            try:
                data, source = self.sock.recvfrom(MAX_FRAME + 1)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            self._on_datagram(now, data, source)

    def _log(self, severity, text, key=None, throttle_s=0.0):
        if key is not None:
            now = self.clock()
            if now - self._log_last.get(key, -math.inf) < throttle_s:
                return
            self._log_last[key] = now
        self.log_line(severity, text)

    # ------------------------------------------------------------------ device -> state
    def _on_datagram(self, now, data, source):
        if source != self.device:
            self.foreign += 1
            self.changed = True
            self._log('warning', f'dropped a frame from {source[0]}:{source[1]}: not the device '
                      f'({self.device[0]}:{self.device[1]}); {self.foreign} so far', 'foreign', 2.0)
            return
        try:
            frame = unpack(data)
        except FrameError as exc:
            self.drops[exc.reason] += 1
            if exc.reason == 'version':
                self._log('error', f'device frame dropped: {exc} (docs/protocol.md, versioning); '
                          f"{self.drops['version']} so far", 'version', 2.0)
            else:
                self._log('warning', f'device frame dropped: {exc}', 'malformed', 2.0)
            return
        if isinstance(frame, SensorFrame):
            self._on_sensor(now, frame)
        elif isinstance(frame, HeartbeatFrame):
            if self.beat_track.accept(frame.session, frame.seq) not in ('duplicate', 'old'):
                self.device_beat = frame
        else:
            self.drops['type'] += 1          # a command frame sent to the host

    def _on_sensor(self, now, frame):
        verdict = self.sensor_track.accept(frame.session, frame.seq)
        if verdict in ('duplicate', 'old'):
            return
        ts = frame.timestamp_us
        steps = 0
        if verdict in ('first', 'restart'):
            if verdict == 'restart':
                self._announce(now, self.sup.restart(f'new device session {frame.session:#010x} '
                                                     '(the device restarted)'))
            self.ts_base = ts
            self.t_base = 0.0 if self.t_last is None else self.t_last + self.period
        else:
            dts = ts - self.ts_prev
            if dts <= 0:
                self.timestamp_errors += 1
                self._log('warning', f'sensor frame {frame.seq} dropped: its timestamp does not advance',
                          'timestamp', 2.0)
                return
            steps = max(1, int(round(dts / self.period_us)))
        self.ts_prev = ts
        self.frames += 1
        if (self._last_state == 'running' and self.t_last is not None
                and self._commanded_t != self.t_last):
            self.missed += 1                 # the last state's command did not come in time
        t = self.t_base + (ts - self.ts_base) * 1e-6
        self.t_last = t
        volts = (frame.position_v, frame.pressure_a_v, frame.pressure_b_v)
        x, pa, pb = self.cal.to_si(*volts)
        if steps == 0 or not self.sup.sensor_fresh(now):
            self.filter.reset(x)
            xdot = xddot = 0.0
        else:
            xdot, xddot = self.filter.update(x, steps)
        self.device_flags = frame.flags
        self._announce(now, self.sup.sample(now, x, pa, pb, volts))
        self.answers[t] = (frame.seq, now)
        if len(self.answers) > ANSWERS_KEPT:
            del self.answers[next(iter(self.answers))]
        if self.sup.safe(now):
            self._send_safe(now)
        else:
            self._hold_at_null(now, t, xdot)
        self.publish((t, x, xdot, xddot, pa, pb))
        self._states_out += 1
        self._transition(now)

    # ------------------------------------------------------------------ commands -> device
    def command(self, now, t_cmd, voltage):
        """A valve command from the controllers, stamped with the state's t."""
        p = self.p
        if self.t_last is not None and self.t_last - t_cmd > p['command_timeout_s']:
            self.stale_cmd += 1
            self._log('warning', f'stale valve command (t = {t_cmd:.6f} s, state at {self.t_last:.6f} s): '
                      'not sent', 'stale', 2.0)
            return
        self.sup.command(now)
        answered = self.answers.get(t_cmd)
        if answered is not None:
            lat = now - answered[1]
            self.latency.add(lat)
            self._commanded_t = t_cmd
        if not self.sup.safe(now):
            v = min(max(voltage, p['valve_min_voltage']), p['valve_max_voltage'])
            self._send(CommandFrame(self.session, self.cmd_seq.next(), int(now * 1e6), v, False,
                                    NO_SEQ if answered is None else answered[0]))
            self.commands_sent += 1
            self._holding = False
        self._transition(now)

    def _hold_at_null(self, now, t, xdot):
        """Running, the axis at rest, and no command has answered a sample of the last
        command_hold_s: the valve to null with a plain command until the next command.

        At rest the force loop's command is chatter about the null (a few % of the valve's
        travel either way, on sensor noise); the device would keep the last one through a
        late cycle of the controllers (a process descheduled for a few ms) and pump air
        into one chamber: a force step that slips a piston held by static friction. In
        motion the last command is the best guess of the flow the move needs, so it is kept.
        """
        p = self.p
        hold = p['command_hold_s']
        if (hold <= 0.0 or self._holding or self._last_state != 'running'
                or self._commanded_t is None or t - self._commanded_t <= hold
                or abs(xdot) >= p['command_hold_velocity']):
            return
        self._holding = True
        self.holds += 1
        self.changed = True
        self._send(CommandFrame(self.session, self.cmd_seq.next(), int(now * 1e6),
                                p['valve_null_voltage'], False))
        self._log('info', f'no valve command for {1e3 * (t - self._commanded_t):.1f} ms of samples at '
                  f'rest: the valve at null until the next one ({self.holds} so far)', 'hold', 5.0)

    def clear(self, now):
        ok, message = self.sup.clear(now)
        self.changed = True
        self._transition(now)
        return ok, message

    def second_source(self, now, detail):
        """The valve command topic has another publisher (``detail``), or none any more (None)."""
        self._announce(now, self.sup.second_source(detail))
        self.changed = True
        self._transition(now)

    def monitor_took_over(self, now, stalled_s):
        """The monitor sent SAFE while this process was stalled: a latched fault if the
        controllers were driving the valve then (otherwise the output was SAFE anyway)."""
        self.takeovers += 1
        # running when the stall began (the report comes a beat later, by when the first
        # valve command may have started the loop: that start was after the stall)
        if self._state_at(now - stalled_s) == 'running':
            self._announce(now, self.sup.internal(
                f'the bridge process stalled for {stalled_s:.3f} s and its monitor commanded SAFE'))

    def _send(self, frame):
        try:
            self.sock.sendto(pack(frame), self.device)
        except OSError:
            self.send_errors += 1

    def _send_safe(self, now):
        self._last_safe_sent = now
        self.safe_sent += 1
        self._send(CommandFrame(self.session, self.cmd_seq.next(), int(now * 1e6),
                                self.p['valve_null_voltage'], True))

    # ------------------------------------------------------------------ watchdogs, heartbeat
    def _tick(self, now):
        if self._last_loop is not None and now - self._last_loop > self.p['sensor_timeout_s']:
            # this loop runs every tick_s: a gap this long means the process was not running it;
            # a fault if the controllers were driving the valve when it began (the state at
            # the last tick before it). Not if they started during it: then the valve was
            # safe until their first command, which this process's other thread passed on
            # (it was running), and the watchdogs below judge the samples and commands from
            # here on. (In the composed process this thread missed 65-74 ms at start-up, just
            # as the first commands came, in 3 of 3 HIL runs one day: each was a fault before
            # the loop had moved the axis.) Not the state now: after a stall of the whole
            # process the other thread may pass a command first, with the samples stale
            # ('waiting'), and this thread's first frame makes it 'running' again.
            self.stalls += 1
            if self._state_at(self._last_loop) == 'running':
                self._announce(now, self.sup.internal(f'the safety loop stalled for '
                                                      f'{now - self._last_loop:.3f} s'))
        self._last_loop = now
        self._announce(now, self.sup.tick(now))
        if self.sup.safe(now) and now - self._last_safe_sent >= SAFE_REPEAT_S:
            self._send_safe(now)
        if now >= self._next_beat:
            self._next_beat = now + self.p['heartbeat_period_s']
            dropped = (sum(self.drops.values()) + self.foreign + self.sensor_track.duplicates
                       + self.sensor_track.out_of_order)
            self._send(HeartbeatFrame(self.session, self.beat_seq.next(), int(now * 1e6), self.frames,
                                      dropped, 0))
        if now - self._lat_t0 >= LATENCY_WINDOW_S:
            self._lat_t0 = now
            self.latency.roll()
        self._transition(now)

    def _announce(self, now, new_faults):
        if new_faults:
            self._send_safe(now)
            self.changed = True
        for name in new_faults:
            self._log('error', f'FAULT {name}: {self.sup.faults[name]}: safe state (valve '
                      f"{self.p['valve_null_voltage']:g} V) until ~/clear_fault")

    def _transition(self, now):
        state = self.sup.state(now)
        if state == self._last_state:
            return
        if state != 'running':
            self._send_safe(now)
        self._last_state = state
        self.changed = True
        self._transitions.append((now, state))
        if state == 'running':
            self._log('info', 'running: valve commands pass to the device')
        elif state == 'waiting':
            self._log('warning', f'safe state: waiting for {self.sup.waiting_for(now)}')

    def _state_at(self, t):
        """The state at time ``t`` (as of the transitions kept), None before the first."""
        for when, state in reversed(self._transitions):
            if when <= t:
                return state
        return None

    # ------------------------------------------------------------------ diagnostics
    def snapshot(self, now):
        """State, faults and counters, for the diagnostics."""
        flags = self.device_flags
        beat = self.device_beat
        counters = dict(
            t=self.t_last or 0.0, frames=self.frames, lost=self.sensor_track.lost,
            duplicates=self.sensor_track.duplicates, out_of_order=self.sensor_track.out_of_order,
            foreign=self.foreign, crc=self.drops['crc'], version=self.drops['version'],
            malformed=sum(v for k, v in self.drops.items() if k not in ('crc', 'version')),
            timestamp_errors=self.timestamp_errors, device_restarts=self.sensor_track.restarts,
            commands_sent=self.commands_sent, safe_commands_sent=self.safe_sent,
            stale_valve_cmd=self.stale_cmd, safe=float(self.sup.safe(now)),
            fault=float(bool(self.sup.faults)), faults_raised=self.sup.raised,
            device_safe=float(bool(flags & FLAG_SAFE)),
            device_watchdog=float(bool(flags & FLAG_DEVICE_WATCHDOG)),
            loop_latency_mean_s=self.latency.mean, loop_latency_max_s=self.latency.max,
            loop_latency_p99_s=self.latency.p99, missed_cycles=self.missed,
            stalls=self.stalls, monitor_takeovers=self.takeovers, command_holds=self.holds)
        self.changed = False
        return {'state': self.sup.state(now), 'faults': dict(self.sup.faults),
                'waiting_for': self.sup.waiting_for(now), 'counters': counters,
                'device': {'rx_ok': beat.rx_ok, 'rx_dropped': beat.rx_dropped} if beat else None}
