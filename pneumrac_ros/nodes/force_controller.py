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

The pairing of states with commands (lockstep, late, repeat, restart) is
``common.StepPairing``, shared with the MRAC node.
"""

import math
import sys
import time

from rclpy.duration import Duration
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray

from .. import contract as c
from ..core.errors import NonFiniteInputError
from ..core.smc import ForceController
from ..core.valve import NULL_VOLTAGE
from . import common
from .common import (Diagnostics, PairedController, PendingChanges, Publisher, StepPairing,
                     steady_clock, watchdog_period)

NODE = 'force_controller'
DIAGNOSTICS = ('t', 'steps', 'late_steps', 'repeats', 'dropped_state', 'dropped_force_cmd',
               'nonfinite_output', 'stale', 'stale_events', 'time_resets')


class ForceControllerNode(PairedController, Node):

    RECOVERY = ': controlling again'      # the log line when the state comes back

    def __init__(self, **node_kwargs):
        super().__init__(NODE, **node_kwargs)
        self.changes = PendingChanges()
        self.params = common.declare_from_schema(self, NODE, self.changes)
        self.ctrl = ForceController(self.params)
        #: realtime timing: compute on each state with the latest inputs (the schema's
        #: ``mode`` if this node gets one; bringup sets it from plant_sim's mode). Off:
        #: lockstep timing, step k waits for the input stamped t_k.
        self.pairing = StepPairing(self.params.get('mode', 'lockstep') == 'realtime',
                                   self._compute, self._repeat, self._restart)

        log = self.get_logger()
        self.state_in = common.InputCheck(c.STATE, log)
        self.input_in = common.InputCheck(c.FORCE_CMD, log)
        self.out = Publisher(self, c.VALVE_CMD, common.COMMAND_QOS)
        self.pub_fstate = Publisher(self, c.FORCE_STATE, common.STATE_QOS)
        self.create_subscription(Float64MultiArray, c.relative(c.STATE), self._on_state,
                                 common.STATE_QOS)
        self.create_subscription(Float64MultiArray, c.relative(c.FORCE_CMD), self._on_input,
                                 common.COMMAND_QOS)

        self.cached = None           # the valve command of the last step, for a repeated stamp
        self.state_wall = None       # wall time of the last state
        self.stale = False
        self._last_null = 0.0
        self.steps = self.nonfinite = self.stale_events = 0
        self.diag = Diagnostics(self, DIAGNOSTICS, self.counters)
        self.create_timer(watchdog_period(self.params['watchdog_s']), self._on_watchdog,
                          clock=steady_clock())

    # ------------------------------------------------------------------ one step
    def _new_run(self):
        self.ctrl.reset()

    def _compute(self, state, cmd):
        """One step; True when it was published (common.StepPairing's compute hook)."""
        changes = self.changes.take()
        if changes:
            self.ctrl.set_params(changes)
        t, x, xdot, _xddot, pa, pb = state
        fd, fd_dot = cmd[1], cmd[2]
        try:
            fo = self.ctrl.step(pa, pb, x, xdot, fd, fd_dot)
        except NonFiniteInputError as exc:
            return self._refuse(t, str(exc))
        valve = (t, fo.u_sat, fo.voltage)
        fstate = (t, fo.f_act, fd, fo.e_f, fo.u_eq, fo.u)
        if not (all(map(math.isfinite, valve)) and all(map(math.isfinite, fstate))):
            return self._refuse(t, 'the force law gave a non-finite output')
        self.steps += 1
        self.cached = valve
        self.out.publish(valve)    # first: the plant is waiting for it
        self.pub_fstate.publish(fstate)
        return True

    # ------------------------------------------------------------------ watchdog
    def _on_watchdog(self):
        now = time.monotonic()
        limit = self.params['watchdog_s']
        if (self.state_wall is not None and not self.pairing.waiting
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
        self.out.publish((self.pairing.last_t(), 0.0, NULL_VOLTAGE))

    def on_shutdown(self):
        """Leave the valve at null when the node stops (called by common.run)."""
        if self.state_wall is not None:
            self._publish_null(time.monotonic())
            self.out.pub.wait_for_all_acked(Duration(seconds=0.2))

    # ------------------------------------------------------------------ diagnostics
    def counters(self):
        pairing = self.pairing
        return dict(t=pairing.last_t(), steps=self.steps,
                    late_steps=pairing.late, repeats=pairing.repeats,
                    dropped_state=self.state_in.dropped, dropped_force_cmd=self.input_in.dropped,
                    nonfinite_output=self.nonfinite, stale=self.stale,
                    stale_events=self.stale_events, time_resets=pairing.time_resets)


def main(args=None):
    return common.run(ForceControllerNode, args)


if __name__ == '__main__':
    sys.exit(main())
