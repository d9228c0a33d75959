"""plant_sim: the simulated servo-pneumatic axis (core ``Plant``) as a ROS 2 node.

Publishes the measured state on ``pneumrac/state`` (and the noise-free truth on
``pneumrac/plant/truth``), stamped with the sample time t_k in element 0, and
consumes the valve ``voltage`` of ``pneumrac/valve_cmd``. Two timing modes
(parameter ``mode``, read-only):

- ``lockstep``: the plant owns simulated time. It publishes state_k and advances
  to k+1 when the valve command stamped t_k arrives, exactly the step order of
  ``core.runner.run``, so a lockstep run equals the offline run. A command that
  does not come within ``lockstep_timeout_s`` (wall time) is a counted, logged
  timeout, after which the plant advances holding the last voltage. While it
  waits it re-offers state_k every ``lockstep_timeout_s / 5`` (0.02-0.2 s); the
  controllers answer a repeated stamp with their cached output and never compute
  a step twice, so a message lost before two endpoints matched costs a retry, not
  determinism. ``/clock`` is published every ``clock_decimation`` steps for tools
  and ``use_sim_time`` timers (the loop itself runs on the stamps).
- ``realtime``: a wall-clock (steady) timer at ``rate_hz`` advances the plant with
  the latest voltage received, like a machine would. A cycle whose state did not
  get its valve command before the next tick is counted as missed.

Start-up: the plant waits until its peers are connected (a publisher on the
valve command and, in lockstep, at least three matched subscribers of the state:
reference generator, MRAC and force controller, though any subscriber counts), or
``start_timeout_s``; lets discovery settle for SETTLE_S; then publishes state_0. In
lockstep it keeps offering state_0 until the valve command stamped 0 comes back,
so the whole loop is proven connected before step 0 (bounded by
``start_timeout_s`` from node start). Start-up order therefore does not change the
result. (A passive subscriber such as a recorder is not waited for: start it
first and let it discover the others.)

The experiment ends when the sample time reaches ``duration``: the schema's
plant_sim ``duration`` if it has one, else set by ``pneumrac bringup`` (from the
reference generator's); without one the plant runs until stopped. At the end the
plant stops stepping, ``finished`` becomes True, ``done`` completes and
``on_finish()`` runs (by default a standalone plant_sim then exits with 0).

Diagnostics: ``~/diagnostics`` (Float64MultiArray, latched) with the fields of
``DIAGNOSTICS``; element 0 is the sample time of the last state.

No equation lives here: the physics is ``core.plant.Plant``.
"""

import math
import sys
import time

from rclpy.node import Node
from rclpy.task import Future
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Float64MultiArray

from .. import contract as c
from ..core.plant import Plant
from ..core.valve import NULL_VOLTAGE
from . import common
from .common import Diagnostics, PendingChanges, Publisher, steady_clock

NODE = 'plant_sim'
# Extra settle after the peers are seen, so every endpoint pair finishes matching.
SETTLE_S = 0.25
# How often the start and lockstep-timeout checks run (wall time).
CHECK_PERIOD_S = 0.02
DIAGNOSTICS = ('t', 'steps', 'timeouts', 'republished', 'dropped_valve_cmd', 'stale_valve_cmd',
               'missed_cycles', 'nonfinite_output', 'running', 'finished')


class PlantSim(Node):
    """The plant simulator node; ``finished`` is True (and ``done`` complete) at the end."""

    def __init__(self, **node_kwargs):
        super().__init__(NODE, **node_kwargs)
        self.changes = PendingChanges()
        self.params = p = common.declare_from_schema(self, NODE, self.changes)
        self.plant = Plant(p)
        self.lockstep = p['mode'] == 'lockstep'
        self.dt = self.plant.dt
        #: end of the experiment in sample time, s (0 = endless): the schema's
        #: plant_sim.duration if it has one, else set by bringup
        self.duration = float(p.get('duration', 0.0))
        #: lockstep waits for this many matched state subscribers (parameter
        #: state_subscribers: reference generator, MRAC and force controller, plus any
        #: recorder that must see step 0); bringup sets the exact in-process count
        self.required_state_subscribers = int(p.get('state_subscribers', 3)) if self.lockstep else 1
        #: called when the run reaches ``duration``: a standalone plant_sim then exits
        #: (common.run returns); bringup replaces it
        self.on_finish = common.request_stop

        self.pub_state = Publisher(self, c.STATE, common.STATE_QOS)
        self.pub_truth = Publisher(self, c.PLANT_TRUTH, common.STATE_QOS) if p['publish_truth'] else None
        # /clock is absolute on purpose: every use_sim_time node and tool listens there.
        self.pub_clock = self.create_publisher(ClockMsg, '/clock', 10) if self.lockstep else None
        self.clock_msg = ClockMsg()
        self.valve_in = common.InputCheck(c.VALVE_CMD, self.get_logger())
        self.sub_valve = self.create_subscription(Float64MultiArray, c.relative(c.VALVE_CMD),
                                                  self._on_valve, common.COMMAND_QOS)

        self.voltage = NULL_VOLTAGE       # valve null until the first command
        self.valve_t = -math.inf          # stamp of the last accepted command
        self.running = False
        self.finished = False
        self.done = Future()
        self.steps = self.timeouts = self.republished = 0
        self.stale_valve = self.missed = self.nonfinite = 0
        self._handshake = self.lockstep   # lockstep: wait for valve_0 before stepping
        self._ready = False               # realtime: the next step is integrated, not yet published
        self._t0_wall = time.monotonic()
        self._ready_wall = None
        self._run_wall = None
        self._wait_since = 0.0
        self._last_retry = 0.0
        self.diag = Diagnostics(self, DIAGNOSTICS, self.counters)

        self._check_timer = self.create_timer(CHECK_PERIOD_S, self._on_check, clock=steady_clock())
        self._tick_timer = None
        if not self.lockstep:
            self._tick_timer = self.create_timer(self.dt, self._on_tick, clock=steady_clock(),
                                                 autostart=False)
        self.get_logger().info(
            f"{p['mode']} at {p['rate_hz']:g} Hz: waiting for the peers (valve command "
            f"publisher, state subscribers; at most start_timeout_s = {p['start_timeout_s']:g} s)")

    # ------------------------------------------------------------------ start-up
    def _peers_ready(self):
        return (self.sub_valve.get_publisher_count() >= 1
                and self.pub_state.pub.get_subscription_count() >= self.required_state_subscribers)

    def _on_check(self):
        now = time.monotonic()
        if not self.running and not self.finished:
            timed_out = now - self._t0_wall >= self.params['start_timeout_s']
            if self._ready_wall is None and (timed_out or self._peers_ready()):
                self._ready_wall = now
                if not self._peers_ready():
                    self._handshake = False
                    self.get_logger().warning(
                        'start_timeout_s elapsed before the peers connected: starting anyway')
            if self._ready_wall is not None and (timed_out or now - self._ready_wall >= SETTLE_S):
                self._start(now)
        elif self.running and self.lockstep:
            self._lockstep_wait(now)
        self.diag.update(now)

    def _start(self, now):
        self.running = True
        self._run_wall = [now, now]
        self.get_logger().info('peers connected: starting at t = 0')
        self._publish_state(now)
        if self._tick_timer is not None:
            self._tick_timer.reset()

    # ------------------------------------------------------------------ lockstep
    def _lockstep_wait(self, now):
        """Re-offer state_k while waiting for valve_k; time out after lockstep_timeout_s."""
        waited = now - self._wait_since
        if self._handshake:
            # before step 0 the limit is the start timeout, counted from node start
            if now - self._t0_wall >= self.params['start_timeout_s']:
                self._handshake = False
                self.get_logger().warning('no valve command for state_0 within start_timeout_s')
                self._timeout()
                return
        elif waited >= self.params['lockstep_timeout_s']:
            self._timeout()
            return
        retry_s = max(0.02, min(0.2, self.params['lockstep_timeout_s'] / 5.0))
        if waited >= retry_s and now - self._last_retry >= retry_s:
            self._last_retry = now
            self.republished += 1
            self.diag.mark()
            self.pub_state.publish(self.plant.measured)

    def _timeout(self):
        self.timeouts += 1
        self.diag.mark()
        self.get_logger().warning(
            f'lockstep: no valve command for t = {self.plant.t:.6f} s within '
            f"{self.params['lockstep_timeout_s']:g} s: holding {self.voltage:.3f} V "
            f'({self.timeouts} timeouts so far)', throttle_duration_sec=1.0)
        self._advance()

    def _on_valve(self, msg):
        data = self.valve_in(msg)
        if data is None:
            self.diag.mark()
            return
        t, voltage = data[0], data[2]
        if self.lockstep:
            if not self.running or t != self.plant.t:
                if t < self.plant.t or not self.running:
                    self.stale_valve += 1    # a repeat, a late null, or before the start
                return
            self.voltage = voltage
            self.valve_t = t
            self._handshake = False
            self._advance()
        elif t >= self.valve_t:
            self.voltage = voltage
            self.valve_t = t
            if t == self.plant.t and self.running and not self._ready:
                self._precompute()
        else:
            self.stale_valve += 1

    # ------------------------------------------------------------------ realtime
    def _on_tick(self):
        if not self.running:
            return
        if self._ready:
            # the command for the last state came in time and the step is already
            # integrated (with it, over [t_k, t_k+1), exactly as below): publish now
            self._ready = False
            self.steps += 1
            self._publish_state(time.monotonic())
            return
        self.missed += 1                 # the command for the last state did not come in time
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
        self.pub_state.publish(state)    # first: it starts the loop's next step
        if self.pub_truth is not None:
            self.pub_truth.publish(truth)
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
        self.get_logger().info(f'experiment over at t = {self.plant.t:.6f} s ({self.steps} steps, '
                               f'{self.timeouts} lockstep timeouts)')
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
    def counters(self):
        return dict(t=self.plant.t, steps=self.steps, timeouts=self.timeouts,
                    republished=self.republished, dropped_valve_cmd=self.valve_in.dropped,
                    stale_valve_cmd=self.stale_valve, missed_cycles=self.missed,
                    nonfinite_output=self.nonfinite, running=self.running,
                    finished=self.finished)


def main(args=None):
    return common.run(PlantSim, args)


if __name__ == '__main__':
    sys.exit(main())
