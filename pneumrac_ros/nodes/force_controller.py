"""force_controller: the sliding-mode force loop (core ``ForceController``) as a ROS 2 node.

Inputs ``pneumrac/state`` (t,x,xdot,xddot,pa,pb) and ``pneumrac/force_cmd``
(t,fd,fd_dot); outputs ``pneumrac/valve_cmd`` (t,u,voltage) and
``pneumrac/force/state`` (t,f_act,fd,e_f,u_eq,u), stamped with the state's t.

Timing. Lockstep (default): step k is computed as soon as the node holds state_k
and the force command stamped t_k, which makes a lockstep run equal the offline
one. If state_{k+1} arrives while step k still waits for its command (an
upstream node late or gone), step k is computed late with the latest command,
so the valve keeps following the last desired force. Realtime (``realtime``
True): every state is computed at once with the latest command, so the
state-to-valve path is one hop (the command is one sample old, as between any
two nodes that run on their own). A repeated state stamp (the lockstep plant re-offering a
step) is answered with the cached valve command once the step is done, and
changes nothing while the step waits: no step is computed twice, or early.
A state whose t goes back starts a new run (``ForceController.reset()``).

Watchdog (wall time, ``watchdog_s``): when no state has arrived for longer than
that, and no step is waiting for its command, the node commands the valve null
(u = 0, 5 V, stamped with the last state's t) and repeats it every
``watchdog_s`` while the state stays stale; it recovers on the next state. (A
step waiting for its command means the plant is waiting for this node, not the
other way round; and in lockstep the null, stamped with a step already served,
is ignored by the plant, so a wall-time stall never changes a lockstep run.)
On shutdown the node commands the null once more.

Every input passes ``common.InputCheck`` (label, count, finiteness); a
non-finite output is never published (counted, warned). Counters are on
``~/diagnostics`` (fields ``DIAGNOSTICS``).

The small helpers the four node modules share (``Publisher``, ``Diagnostics``,
``PendingChanges``, ``steady_clock``, ``watchdog_period``) live here for now;
they belong in ``common``.
"""

import copy
import math
import sys
import time

from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import HistoryPolicy
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from .. import contract as c
from ..core.errors import NonFiniteInputError
from ..core.smc import ForceController
from ..core.valve import NULL_VOLTAGE
from . import common

NODE = 'force_controller'
DIAGNOSTICS = ('t', 'steps', 'late_steps', 'repeats', 'dropped_state', 'dropped_force_cmd',
               'nonfinite_output', 'stale', 'stale_events', 'time_resets')


def watchdog_period(watchdog_s):
    """Check period of a wall-time watchdog: a quarter of it, within 5-50 ms."""
    return min(max(0.25 * watchdog_s, 0.005), 0.05)


def steady_clock():
    """The clock of every wall-time timer of the nodes (watchdogs, timeouts, realtime)."""
    return Clock(clock_type=ClockType.STEADY_TIME)


class Diagnostics:
    """A node's counters on ``~/diagnostics``: a latched, self-describing Float64MultiArray.

    ``fields`` names the values (element 0 is the node's last sample time t, like
    every topic of the contract). ``update(now)`` publishes when something was
    marked changed (at most every 0.1 s) and at least once a second.
    """

    def __init__(self, node, fields, values):
        self.fields = tuple(fields)
        self.values = values
        self.pub = node.create_publisher(Float64MultiArray, '~/diagnostics', common.LATCHED_QOS)
        n = len(self.fields)
        self.msg = Float64MultiArray()
        self.msg.layout.dim = [MultiArrayDimension(label=','.join(self.fields), size=n, stride=n)]
        self.dirty = True
        self.last = -math.inf

    def mark(self):
        self.dirty = True

    def update(self, now):
        if (self.dirty and now - self.last >= 0.1) or now - self.last >= 1.0:
            self.publish(now)

    def publish(self, now=None):
        self.last = time.monotonic() if now is None else now
        self.dirty = False
        v = self.values()
        self.msg.data = [float(v[k]) for k in self.fields]
        self.pub.publish(self.msg)


#: History of the loop's publishers. The loop itself never has more than one sample
#: of a topic in flight, but a passive subscriber (a recorder, a test's collector)
#: that stalls for a moment (a GC pause, a descheduled process) needs what it missed
#: retransmitted from the writer's history: with common's depth 10 a test collector
#: on this 2-core machine now and then lost a run of 50-80 samples at ~1000 steps/s;
#: with 1000 (1 s at 1 kHz, ~100 kB) it has not in any run so far. Subscriptions
#: keep common's depth. (Reliable, keep-last: a slow reader never blocks the loop.)
HISTORY_DEPTH = 1000


class Publisher:
    """A contract topic's publisher with its reused message: ``publish(values)``."""

    def __init__(self, node, topic, qos):
        if qos.history == HistoryPolicy.KEEP_LAST and qos.depth < HISTORY_DEPTH:
            qos = copy.copy(qos)
            qos.depth = HISTORY_DEPTH
        self.pub = node.create_publisher(Float64MultiArray, c.relative(topic), qos)
        self.msg = common.make_msg(topic)

    def publish(self, values):
        self.msg.data = values
        self.pub.publish(self.msg)


class PendingChanges:
    """Accepted parameter changes, held until the next control step takes them."""

    def __init__(self):
        self.changes = {}

    def __call__(self, changes):        # the apply() hook of common.declare_from_schema
        self.changes.update(changes)

    def take(self):
        changes, self.changes = self.changes, {}
        return changes


class ForceControllerNode(Node):

    def __init__(self, **node_kwargs):
        super().__init__(NODE, **node_kwargs)
        self.changes = PendingChanges()
        self.params = common.declare_from_schema(self, NODE, self.changes)
        self.ctrl = ForceController(self.params)
        #: realtime timing: compute on each state with the latest inputs (the schema's
        #: ``mode`` if this node gets one; bringup sets it from plant_sim's mode). Off:
        #: lockstep timing, step k waits for the input stamped t_k.
        self.realtime = self.params.get('mode', 'lockstep') == 'realtime'

        log = self.get_logger()
        self.state_in = common.InputCheck(c.STATE, log)
        self.cmd_in = common.InputCheck(c.FORCE_CMD, log)
        self.pub_valve = Publisher(self, c.VALVE_CMD, common.COMMAND_QOS)
        self.pub_fstate = Publisher(self, c.FORCE_STATE, common.STATE_QOS)
        self.create_subscription(Float64MultiArray, c.relative(c.STATE), self._on_state,
                                 common.STATE_QOS)
        self.create_subscription(Float64MultiArray, c.relative(c.FORCE_CMD), self._on_cmd,
                                 common.COMMAND_QOS)

        self.pending = None          # the latest state, not yet served
        self.cmd = None              # the latest force command
        self.served_t = -math.inf    # t of the last step computed
        self.cached_valve = None     # its valve command, for a repeated stamp
        self.state_wall = None       # wall time of the last state
        self.stale = False
        self._last_null = 0.0
        self.steps = self.late = self.repeats = self.nonfinite = 0
        self.stale_events = self.time_resets = 0
        self.diag = Diagnostics(self, DIAGNOSTICS, self.counters)
        self.create_timer(watchdog_period(self.params['watchdog_s']), self._on_watchdog,
                          clock=steady_clock())

    # ------------------------------------------------------------------ inputs
    def _on_state(self, msg):
        state = self.state_in(msg)
        if state is None:
            self.diag.mark()
            return
        self.state_wall = time.monotonic()
        if self.stale:
            self.stale = False
            self.diag.mark()
            self.get_logger().info(f'state back at t = {state[0]:.6f} s: controlling again')
        t = state[0]
        if t == self.served_t:
            if self.cached_valve is not None:
                self.repeats += 1
                self.pub_valve.publish(self.cached_valve)
            return
        if t < self.served_t or (self.pending is not None and t < self.pending[0]):
            self.time_resets += 1
            self.get_logger().warning(f'state time went back to t = {t:.6f} s: new run, '
                                      'controller reset')
            self.ctrl.reset()
            self.served_t = -math.inf
            self.cached_valve = None
            self.pending = None
        if self.realtime:
            # realtime: every state is computed at once with the latest command
            # (one sample old), so the state-to-valve path is a single hop
            if self.cmd is not None:
                self._compute(state, self.cmd)
            else:
                self.pending = state     # the first step waits for a first input
            return
        if self.pending is not None and self.pending[0] < t and self.cmd is not None:
            # the pending step never got its input and a newer state is here: serve it
            # late with the latest one (realtime; a repeat of the same t is not this)
            self.late += 1
            self._compute(self.pending, self.cmd)
        self.pending = state
        if self.cmd is not None and self.cmd[0] == t:
            self._compute(state, self.cmd)

    def _on_cmd(self, msg):
        cmd = self.cmd_in(msg)
        if cmd is None:
            self.diag.mark()
            return
        self.cmd = cmd
        if self.pending is not None and (self.realtime or self.pending[0] == cmd[0]):
            self._compute(self.pending, cmd)

    # ------------------------------------------------------------------ one step
    def _compute(self, state, cmd):
        self.pending = None
        changes = self.changes.take()
        if changes:
            self.ctrl.set_params(changes)
        t, x, xdot, _xddot, pa, pb = state
        fd, fd_dot = cmd[1], cmd[2]
        try:
            fo = self.ctrl.step(pa, pb, x, xdot, fd, fd_dot)
        except NonFiniteInputError as exc:
            self._refuse(t, str(exc))
            return
        valve = (t, fo.u_sat, fo.voltage)
        fstate = (t, fo.f_act, fd, fo.e_f, fo.u_eq, fo.u)
        if not (all(map(math.isfinite, valve)) and all(map(math.isfinite, fstate))):
            self._refuse(t, 'the force law gave a non-finite output')
            return
        self.served_t = t
        self.steps += 1
        self.cached_valve = valve
        self.pub_valve.publish(valve)    # first: the plant is waiting for it
        self.pub_fstate.publish(fstate)

    def _refuse(self, t, why):
        self.nonfinite += 1
        self.diag.mark()
        self.get_logger().warning(f'step at t = {t:.6f} s not published: {why} '
                                  f'({self.nonfinite} so far)', throttle_duration_sec=1.0)

    # ------------------------------------------------------------------ watchdog
    def _on_watchdog(self):
        now = time.monotonic()
        limit = self.params['watchdog_s']
        if (self.state_wall is not None and self.pending is None
                and now - self.state_wall > limit):
            if not self.stale:
                self.stale = True
                self.stale_events += 1
                self.diag.mark()
                self.get_logger().warning(
                    f'no state for {now - self.state_wall:.3f} s (watchdog_s = {limit:g} s): '
                    f'valve to null ({NULL_VOLTAGE:g} V)')
                self._publish_null(now)
            elif now - self._last_null >= limit:
                self._publish_null(now)
        self.diag.update(now)

    def _publish_null(self, now):
        self._last_null = now
        t = self.served_t if math.isfinite(self.served_t) else 0.0
        self.pub_valve.publish((t, 0.0, NULL_VOLTAGE))

    def on_shutdown(self):
        """Leave the valve at null when the node stops (called by common.run)."""
        if self.state_wall is not None:
            self._publish_null(time.monotonic())
            self.pub_valve.pub.wait_for_all_acked(Duration(seconds=0.2))

    # ------------------------------------------------------------------ diagnostics
    def counters(self):
        return dict(t=self.served_t if math.isfinite(self.served_t) else 0.0, steps=self.steps,
                    late_steps=self.late, repeats=self.repeats,
                    dropped_state=self.state_in.dropped, dropped_force_cmd=self.cmd_in.dropped,
                    nonfinite_output=self.nonfinite, stale=self.stale,
                    stale_events=self.stale_events, time_resets=self.time_resets)


def main(args=None):
    return common.run(ForceControllerNode, args)


if __name__ == '__main__':
    sys.exit(main())
