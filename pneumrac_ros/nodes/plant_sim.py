"""plant_sim: the simulated servo-pneumatic axis (core ``Plant``) as a ROS 2 node.

Publishes the measured state on ``pneumrac/state`` (and the noise-free truth on
``pneumrac/plant/truth``, the axis on ``joint_states``), stamped with the sample
time t_k, and applies the valve ``voltage`` of ``pneumrac/valve_cmd``. ``lockstep``
(the loop-wide ``mode``) owns simulated time and advances when the valve command
stamped t_k arrives (a lockstep run equals the offline run); ``realtime`` steps on
a wall-clock timer at ``rate_hz``. It starts once its peers are there, ends at
``duration``, drops any valve command it cannot have asked for (stamped ahead of
its time), and puts the valve at null without commands. The loop's timing (missed
cycles, sample-to-command latency) is on ``~/diagnostics``, health on
``/diagnostics``; docs/timing.md tells the whole timing story. The physics is
``core.plant.Plant``.
"""

import math
import sys
import time

from rclpy.node import Node
from rclpy.task import Future
from rosgraph_msgs.msg import Clock as ClockMsg

from .. import contract as c
from ..core import plausibility
from ..core.plant import Plant
from ..core.valve import NULL_VOLTAGE
from . import io, runtime
from .diagnostics import WARN, Diagnostics, LatencyWindow, SourceWatch
from .params import PendingChanges, declare_from_schema

NODE = 'plant_sim'
# Extra settle after the peers are seen, so every endpoint pair finishes matching.
SETTLE_S = 0.25
# How often the start and lockstep-timeout checks run (wall time).
CHECK_PERIOD_S = 0.02
# Lockstep, no start timeout: how long state_0 waits for its valve command once the peers
# are there (they answer at once unless they are still on a previous run's time base).
HANDSHAKE_S = 5.0
# While waiting for its peers, the plant says who is missing this often.
WAITING_REPORT_S = 5.0
DIAGNOSTICS = ('t', 'steps', 'timeouts', 'republished', 'dropped_valve_cmd', 'stale_valve_cmd',
               'missed_cycles', 'nonfinite_output', 'running', 'finished', 'future_valve_cmd',
               'command_timeouts', 'latency_mean_s', 'latency_p99_s', 'latency_max_s',
               'missed_in_window', 'cycles_in_window', 'latency_run_p50_s', 'latency_run_p99_s',
               'latency_run_max_s', 'second_sources')


class PlantSim(Node):
    """The plant simulator node; ``finished`` is True (and ``done`` complete) at the end."""

    def __init__(self, **node_kwargs):
        super().__init__(NODE, **node_kwargs)
        self.changes = PendingChanges()
        self.params = p = declare_from_schema(self, NODE, self.changes)
        self.plant = Plant(p)
        self.lockstep = p['mode'] == 'lockstep'
        self.dt = self.plant.dt
        #: end of the experiment in sample time, s (0 = endless); bringup may set it
        self.duration = float(p['duration'])
        #: the plant waits for this many subscribers of the state (bringup sets the exact count)
        self.required_state_subscribers = int(p['state_subscribers'])
        #: called when the run reaches ``duration``: a standalone plant_sim then exits
        #: (runtime.run returns); bringup replaces it
        self.on_finish = runtime.request_stop

        self.pub_state = io.Publisher(self, c.STATE, io.STATE_QOS)
        self.pub_truth = io.Publisher(self, c.PLANT_TRUTH, io.STATE_QOS) if p['publish_truth'] else None
        # /clock is absolute on purpose: every use_sim_time node and tool listens there.
        self.pub_clock = self.create_publisher(ClockMsg, '/clock', 10) if self.lockstep else None
        self.clock_msg = ClockMsg()
        self.joints = io.JointStates(self, p['joint_name'], p['joint_state_rate_hz'], p['rate_hz'],
                                     p['area_a'], p['area_b'], p['atmospheric_pressure'])
        log = self.get_logger()
        self.warn = io.Throttled(log)
        self.valve_in = io.InputCheck(c.VALVE_CMD, log, limits=plausibility.valve_cmd())
        self.valve_topic = self.resolve_topic_name(c.relative(c.VALVE_CMD))
        io.subscribe(self, c.VALVE_CMD, self._on_valve, io.input_qos(not self.lockstep, command=True))
        self._step_soon = io.CallSoon(self, self._step_due)
        self._bus = io.LocalBus.of(self.context)

        self.voltage = NULL_VOLTAGE       # valve null until the first command
        self.valve_t = -math.inf          # stamp of the last accepted command
        self.valve_wall = None            # wall time of the last accepted command
        self.running = False
        self.finished = False
        self.done = Future()
        self.steps = self.timeouts = self.republished = 0
        self.stale_valve = self.missed = self.nonfinite = self.future_valve = 0
        self.command_timeouts = 0
        self._nulled = False              # realtime: the valve is at null for lack of commands
        self._due = False                 # lockstep: the command of this step is here
        self._handshake = self.lockstep   # lockstep: wait for valve_0 before stepping
        self._ready = False               # realtime: the next step is integrated, not yet published
        self._t0_wall = time.monotonic()
        self._ready_wall = None
        self._run_wall = None
        self._wait_since = 0.0
        self._last_retry = 0.0
        self._last_waiting_report = self._t0_wall
        self._published_wall = None       # wall time the current state went out
        self.latency = LatencyWindow()
        self._window_cycles = self._window_missed = 0
        self.missed_in_window = self.cycles_in_window = 0
        self.sources = SourceWatch(self, [c.relative(c.VALVE_CMD)])
        self.diag = Diagnostics(self, DIAGNOSTICS, self.counters, self.health)

        self._check_timer = self.create_timer(CHECK_PERIOD_S, self._on_check, clock=io.steady_clock())
        self.create_timer(1.0, self._on_second, clock=io.steady_clock())
        self._tick_timer = None
        if not self.lockstep:
            self._tick_timer = self.create_timer(self.dt, self._on_tick, clock=io.steady_clock(),
                                                 autostart=False)
        wait = (f"at most start_timeout_s = {p['start_timeout_s']:g} s" if p['start_timeout_s'] > 0.0
                else 'until they come')
        log.info(f"{p['mode']} at {p['rate_hz']:g} Hz: waiting for the peers (a valve command "
                 f'publisher, {self.required_state_subscribers} state subscribers; {wait})')

    # ------------------------------------------------------------------ start-up
    def _missing(self):
        """What the start still waits for, in words (empty: nothing)."""
        missing = []
        if self.count_publishers(self.valve_topic) < 1:
            missing.append('a valve command publisher')
        have = self.pub_state.subscriber_count()
        if have < self.required_state_subscribers:
            missing.append(f'{self.required_state_subscribers - have} more state subscribers '
                           f'(have {have} of {self.required_state_subscribers})')
        return missing

    def _on_check(self):
        now = time.monotonic()
        if not self.running and not self.finished:
            limit = self.params['start_timeout_s']
            timed_out = limit > 0.0 and now - self._t0_wall >= limit
            missing = self._missing()
            if self._ready_wall is None and (timed_out or not missing):
                self._ready_wall = now
                if missing:
                    self._handshake = False
                    self._start_note = (f'start_timeout_s = {limit:g} s elapsed, still missing '
                                        f"{' and '.join(missing)}: starting anyway at t = 0")
                else:
                    self._start_note = 'peers connected: starting at t = 0'
            elif self._ready_wall is None and now - self._last_waiting_report >= WAITING_REPORT_S:
                self._last_waiting_report = now
                self.get_logger().info(f"still waiting for {' and '.join(missing)} "
                                       f'({now - self._t0_wall:.0f} s so far)')
            if self._ready_wall is not None and (timed_out or now - self._ready_wall >= SETTLE_S):
                self._start(now)
        elif self.running and self.lockstep:
            self._lockstep_wait(now)
        self.diag.update(now)

    def _start(self, now):
        self.running = True
        self._run_wall = [now, now]
        self.valve_wall = now
        log = self.get_logger()
        (log.warning if 'anyway' in self._start_note else log.info)(self._start_note)
        self._publish_state(now)
        if self._tick_timer is not None:
            self._tick_timer.reset()

    # ------------------------------------------------------------------ lockstep
    def _lockstep_wait(self, now):
        """Re-offer state_k while waiting for valve_k; time out after lockstep_timeout_s."""
        if self._due:
            return
        waited = now - self._wait_since
        if self._handshake:
            # Before step 0 the limit is the start timeout (from node start) or, waiting for
            # the peers without one, HANDSHAKE_S from the start: controllers still on the time
            # base of a previous run do not answer state_0 (one stamp is never a new base),
            # they follow once the plant steps on.
            limit = self.params['start_timeout_s']
            waited_s = now - self._t0_wall if limit > 0.0 else now - self._run_wall[0]
            if waited_s >= (limit if limit > 0.0 else HANDSHAKE_S):
                self._handshake = False
                self.get_logger().warning(f'no valve command for state_0 within {waited_s:.1f} s: '
                                          'stepping on')
                self._timeout()
                return
        elif waited >= self.params['lockstep_timeout_s']:
            self._timeout()
            return
        retry_s = max(0.02, min(0.05, self.params['lockstep_timeout_s'] / 5.0))
        if waited >= retry_s and now - self._last_retry >= retry_s:
            self._last_retry = now
            self.republished += 1
            self.diag.mark()
            self.pub_state.publish(self.plant.measured)

    def _timeout(self):
        self.timeouts += 1
        self.voltage = NULL_VOLTAGE
        self.diag.mark()
        self.warn.warning('timeout', f'lockstep: no valve command for t = {self.plant.t:.6f} s within '
                          f"{self.params['lockstep_timeout_s']:g} s: this step with the valve at null "
                          f'({self.timeouts} timeouts so far)')
        self._advance()

    def _on_valve(self, msg):
        data = self.valve_in(msg)
        if data is None:
            self.diag.mark()
            return
        t, voltage = data[0], data[2]
        if self.running and t > self.plant.t:
            # a command cannot answer a state not yet published: never let it stand
            self.future_valve += 1
            self.diag.mark()
            self.warn.warning('future', f'valve command stamped t = {t:.6f} s dropped: ahead of the '
                              f'plant (t = {self.plant.t:.6f} s)')
            return
        if self.lockstep:
            if not self.running or t != self.plant.t or self._due:
                if t < self.plant.t or not self.running:
                    self.stale_valve += 1    # a repeat, a late null, or before the start
                return
            self._accept(t, voltage)
            self._handshake = False
            self._due = True
            if self._bus.depth:
                # deep in a chain of in-process deliveries (a composed loop: this state's
                # publish led here): step from the executor, or the chain would recurse
                self._step_soon.trigger()
            else:
                # from the middleware: step now (a task would add a round trip through the
                # executor's queue to every step)
                self._step_due()
        elif t >= self.valve_t:
            self._accept(t, voltage)
            if t == self.plant.t and self.running and not self._ready:
                self._precompute()
        else:
            self.stale_valve += 1

    def _accept(self, t, voltage):
        now = time.monotonic()
        if t == self.plant.t and self._published_wall is not None:
            self.latency.add(now - self._published_wall)
            self._published_wall = None
        self.voltage = voltage
        self.valve_t = t
        self.valve_wall = now
        if self._nulled:
            self._nulled = False
            self.diag.mark()
            self.get_logger().info(f'valve commands again at t = {t:.6f} s')

    def _step_due(self):
        if self._due and self.running:
            self._due = False
            self._advance()

    # ------------------------------------------------------------------ realtime
    def _on_tick(self):
        if not self.running:
            return
        now = time.monotonic()
        self._window_cycles += 1
        if not self._nulled and now - self.valve_wall > self.params['command_timeout_s']:
            self._nulled = True
            self.command_timeouts += 1
            self.voltage = NULL_VOLTAGE
            self.diag.mark()
            self.get_logger().warning(
                f'no valve command for {now - self.valve_wall:.3f} s (command_timeout_s = '
                f"{self.params['command_timeout_s']:g} s): valve at null until commands come again")
        if self._ready:
            # the command for the last state came in time and the step is already
            # integrated (with it, over [t_k, t_k+1), exactly as below): publish now
            self._ready = False
            self.steps += 1
            self._publish_state(now)
            return
        self.missed += 1                 # the command for the last state did not come in time
        self._window_missed += 1
        self.diag.mark()
        self._advance()

    def _precompute(self):
        """Realtime: integrate the next step as soon as its valve command is here.

        The result is the same as integrating at the next tick (the command is held over
        the whole period either way); doing the work now leaves the controllers the whole
        period, not the period minus the plant's own integration time.
        """
        changes = self.changes.take()
        if changes:
            self.plant.set_params(changes)
        if self.duration > 0.0 and self.plant.t >= self.duration - 0.5 * self.dt:
            return                       # the next tick ends the run
        self.plant.advance(self.voltage)
        self._ready = True

    # ------------------------------------------------------------------ one step
    def _advance(self):
        changes = self.changes.take()
        if changes:
            self.plant.set_params(changes)
        if self.duration > 0.0 and self.plant.t >= self.duration - 0.5 * self.dt:
            self._finish()
            return
        self.plant.advance(self.voltage)
        self.steps += 1
        self._publish_state(time.monotonic())

    def _publish_state(self, now):
        state = self.plant.measured
        truth = self.plant.truth() if self.pub_truth is not None else ()
        if not (all(map(math.isfinite, state)) and all(map(math.isfinite, truth))):
            self.nonfinite += 1
            self.get_logger().error(f'the plant state went non-finite at t = {self.plant.t:.6f} s: '
                                    'stopping, nothing published')
            self._finish(at_end=False)
            return
        self._wait_since = now
        self._last_retry = now
        self._published_wall = now
        self.pub_state.publish(state)    # first: it starts the loop's next step
        if self.pub_truth is not None:
            self.pub_truth.publish(truth)
        self.joints.sample(state)
        if self.pub_clock is not None and self.plant.k % self.params['clock_decimation'] == 0:
            ns = round(state[0] * 1e9)
            self.clock_msg.clock.sec, self.clock_msg.clock.nanosec = divmod(ns, 1_000_000_000)
            self.pub_clock.publish(self.clock_msg)

    def _finish(self, at_end=True):
        if self.finished:
            return
        self.finished = True
        self.running = False
        if self._run_wall is not None:
            self._run_wall[1] = time.monotonic()
        if self._tick_timer is not None:
            self._tick_timer.cancel()
        if self.lockstep:
            timing = f'{self.timeouts} lockstep timeouts'
        else:
            lat = self.latency
            timing = (f'{self.missed} cycles missed; sample -> valve command p50 '
                      f'{lat.run_percentile(0.5) * 1e3:.3f} ms, p99 {lat.run_percentile(0.99) * 1e3:.3f} ms, '
                      f'max {lat.run_max * 1e3:.2f} ms')
        self.get_logger().info(f'experiment over at t = {self.plant.t:.6f} s ({self.steps} steps, '
                               f'{timing})')
        self.diag.publish()
        if not self.done.done():
            self.done.set_result(self.steps)
        if at_end and self.on_finish is not None:
            self.on_finish()

    def stop(self):
        """End the experiment now (stepping stops; the node stays up)."""
        self._finish(at_end=False)

    def stepping_wall_s(self):
        """Wall time from the first state to the end (or to now), s."""
        if self._run_wall is None:
            return 0.0
        return (self._run_wall[1] if self.finished else time.monotonic()) - self._run_wall[0]

    # ------------------------------------------------------------------ diagnostics
    def _on_second(self):
        self.latency.roll()
        self.missed_in_window, self.cycles_in_window = self._window_missed, self._window_cycles
        self._window_missed = self._window_cycles = 0
        if self.sources.check():
            self.diag.mark()
        self.diag.mark()

    def counters(self):
        lat = self.latency
        return dict(t=self.plant.t, steps=self.steps, timeouts=self.timeouts,
                    republished=self.republished, dropped_valve_cmd=self.valve_in.dropped,
                    stale_valve_cmd=self.stale_valve, missed_cycles=self.missed,
                    nonfinite_output=self.nonfinite, running=self.running,
                    finished=self.finished, future_valve_cmd=self.future_valve,
                    command_timeouts=self.command_timeouts, latency_mean_s=lat.mean,
                    latency_p99_s=lat.p99, latency_max_s=lat.max,
                    missed_in_window=self.missed_in_window, cycles_in_window=self.cycles_in_window,
                    latency_run_p50_s=lat.run_percentile(0.5), latency_run_p99_s=lat.run_percentile(0.99),
                    latency_run_max_s=lat.run_max, second_sources=self.sources.count)

    def health(self, v, delta):
        problems = []
        if not v['running'] and not v['finished']:
            problems.append((WARN, 'waiting for the peers: ' + (' and '.join(self._missing()) or 'settling')))
        if self._nulled:
            problems.append((WARN, 'no valve commands: valve at null'))
        if delta.get('timeouts', 0) > 0:
            problems.append((WARN, f"{delta['timeouts']:g} lockstep timeouts"))
        if v['cycles_in_window'] and v['missed_in_window'] > 0.01 * v['cycles_in_window']:
            problems.append((WARN, f"{v['missed_in_window']:g} of {v['cycles_in_window']:g} cycles "
                             'missed in the last second'))
        dropped = delta.get('dropped_valve_cmd', 0) + delta.get('future_valve_cmd', 0)
        if dropped > 0:
            problems.append((WARN, f'{dropped:g} valve commands dropped'))
        return problems + self.sources.problems()


def main(args=None):
    return runtime.run(PlantSim, args)


if __name__ == '__main__':
    sys.exit(main())
