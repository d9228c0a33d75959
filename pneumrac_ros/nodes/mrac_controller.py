"""mrac_controller: the MRAC position loop (core ``MracController``) as a ROS 2 node.

Inputs ``pneumrac/state`` (t,x,xdot,xddot,pa,pb) and ``pneumrac/reference``
(t,r, and r_dot when the contract carries it); outputs ``pneumrac/force_cmd``
(t,fd,fd_dot) and ``pneumrac/mrac/state``
(t,xm,xm_dot,xm_ddot,e,e_dot,e1,fv_hat,fcpos_hat,fcneg_hat), stamped with the
state's t.

Timing. Lockstep (default): step k is computed when the node holds state_k and
the reference stamped t_k, with dt = t_k - t_{k-1} rounded to the nanosecond (0 on
the first step), exactly as ``core.runner.run`` does; if state_{k+1} arrives
first (reference late or gone), step k is computed late with the latest
reference. Realtime (``realtime`` True): every state is computed at once with the
latest reference (one sample old). A repeated state stamp is answered with the
cached force command once the step is done, and changes nothing while it waits
(the pairing is ``common.StepPairing``, shared with the force controller). A
state whose t goes back starts a new run (``MracController.reset()``). Without ``r_dot`` in the reference (the contract of
now) r_dot = 0 is used, which is exact for steps and squares only.

Watchdog (wall time, ``watchdog_s``): when no state has arrived for longer than
that, and no step waits for its reference, ``controller.hold`` is set (no
adaptation); a step whose dt spans more than ``watchdog_s`` of sample time (the
first one after a gap) is computed with the hold still on, so the estimates do
not integrate the gap; the next one adapts again. The rule uses sample time, so
a lockstep run, whose dt is always the period, is not changed by wall-time
stalls.

Service ``~/reset_estimates`` (std_srvs/Trigger): the friction estimates back to
``fv_hat0``, ``fcpos_hat0``, ``fcneg_hat0`` (with any accepted parameter change
applied first). Counters on ``~/diagnostics`` (fields ``DIAGNOSTICS``).
"""

import math
import sys
import time

from rclpy.node import Node
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

from .. import contract as c
from ..core.errors import NonFiniteInputError
from ..core.mrac import MracController
from . import common
from .common import (Diagnostics, PairedController, PendingChanges, Publisher, StepPairing,
                     steady_clock, watchdog_period)

NODE = 'mrac_controller'
DIAGNOSTICS = ('t', 'steps', 'late_steps', 'repeats', 'dropped_state', 'dropped_reference',
               'nonfinite_output', 'stale', 'stale_events', 'hold', 'held_steps', 'time_resets',
               'resets')
# index of r_dot in the reference message, if the contract has that field
_R_DOT = c.FIELDS[c.REFERENCE].index('r_dot') if 'r_dot' in c.FIELDS[c.REFERENCE] else None


def sample_interval(t, t_prev):
    """t - t_prev rounded to the nanosecond (the resolution of ROS stamps and bags).

    The plant stamps t_k = k / rate_hz, so the plain difference of two stamps is the
    period only to within an ulp (0.002 - 0.001 != 0.001 in floating point); the
    offline runner steps the MRAC with exactly 1 / rate_hz. Rounding to 1 ns gives
    that same double for every rate whose period is a whole number of nanoseconds
    (1 kHz: 1e6 ns), which keeps a lockstep run bit-equal to the offline one; any
    ulp of difference would otherwise grow through the dead band and stiction.
    """
    return round((t - t_prev) * 1e9) / 1e9


class MracControllerNode(PairedController, Node):

    def __init__(self, **node_kwargs):
        super().__init__(NODE, **node_kwargs)
        self.changes = PendingChanges()
        self.params = common.declare_from_schema(self, NODE, self.changes)
        self.ctrl = MracController(self.params)
        #: realtime timing: compute on each state with the latest inputs (the schema's
        #: ``mode`` if this node gets one; bringup sets it from plant_sim's mode). Off:
        #: lockstep timing, step k waits for the input stamped t_k.
        self.pairing = StepPairing(self.params.get('mode', 'lockstep') == 'realtime',
                                   self._compute, self._repeat, self._restart)

        log = self.get_logger()
        self.state_in = common.InputCheck(c.STATE, log)
        self.input_in = common.InputCheck(c.REFERENCE, log)
        self.out = Publisher(self, c.FORCE_CMD, common.COMMAND_QOS)
        self.pub_mstate = Publisher(self, c.MRAC_STATE, common.STATE_QOS)
        self.create_subscription(Float64MultiArray, c.relative(c.STATE), self._on_state,
                                 common.STATE_QOS)
        self.create_subscription(Float64MultiArray, c.relative(c.REFERENCE), self._on_input,
                                 common.STATE_QOS)
        self.create_service(Trigger, '~/reset_estimates', self._on_reset_estimates)

        self.prev_t = None           # t of the previous step (for dt)
        self.cached = None           # the force command of the last step, for a repeated stamp
        self.state_wall = None
        self.stale = False
        self.steps = self.nonfinite = self.stale_events = self.held = self.resets = 0
        self.diag = Diagnostics(self, DIAGNOSTICS, self.counters)
        self.create_timer(watchdog_period(self.params['watchdog_s']), self._on_watchdog,
                          clock=steady_clock())

    # ------------------------------------------------------------------ one step
    def _new_run(self):
        self._apply_changes()
        self.ctrl.reset()
        self.prev_t = None

    def _apply_changes(self):
        changes = self.changes.take()
        if changes:
            self.ctrl.set_params(changes)

    def _compute(self, state, ref):
        """One step; True when it was published (common.StepPairing's compute hook)."""
        self._apply_changes()
        t, x, xdot, xddot = state[0], state[1], state[2], state[3]
        r = ref[1]
        r_dot = ref[_R_DOT] if _R_DOT is not None else 0.0
        dt = 0.0 if self.prev_t is None else sample_interval(t, self.prev_t)
        hold = dt > self.params['watchdog_s']
        if hold:
            self.held += 1
            self.diag.mark()
        self.ctrl.hold = hold
        try:
            mo = self.ctrl.step(dt, x, xdot, xddot, r, r_dot)
        except NonFiniteInputError as exc:
            return self._refuse(t, str(exc))
        cmd = (t, mo.fd, mo.fd_dot)
        mstate = (t, mo.xm, mo.xm_dot, mo.xm_ddot, mo.e, mo.e_dot, mo.e1,
                  mo.fv_hat, mo.fcpos_hat, mo.fcneg_hat)
        self.prev_t = t
        if not (all(map(math.isfinite, cmd)) and all(map(math.isfinite, mstate))):
            return self._refuse(t, 'the MRAC law gave a non-finite output')
        self.steps += 1
        self.cached = cmd
        self.pub_mstate.publish(mstate)
        self.out.publish(cmd)
        return True

    # ------------------------------------------------------------------ service
    def _on_reset_estimates(self, request, response):
        self._apply_changes()
        self.ctrl.reset_estimates()
        self.resets += 1
        self.diag.mark()
        p = self.ctrl.params
        response.success = True
        response.message = (f"estimates reset to fv_hat0 = {p['fv_hat0']:g} N*s/m, "
                            f"fcpos_hat0 = {p['fcpos_hat0']:g} N, fcneg_hat0 = {p['fcneg_hat0']:g} N")
        self.get_logger().info(response.message)
        return response

    # ------------------------------------------------------------------ watchdog
    def _on_watchdog(self):
        now = time.monotonic()
        limit = self.params['watchdog_s']
        if (not self.stale and self.state_wall is not None and not self.pairing.waiting
                and now - self.state_wall > limit):
            self.stale = True
            self.ctrl.hold = True
            self.stale_events += 1
            self.diag.mark()
            self.get_logger().warning(f'no state for {now - self.state_wall:.3f} s '
                                      f'(watchdog_s = {limit:g} s): adaptation on hold')
        self.diag.update(now)

    # ------------------------------------------------------------------ diagnostics
    def counters(self):
        pairing = self.pairing
        return dict(t=pairing.last_t(), steps=self.steps,
                    late_steps=pairing.late, repeats=pairing.repeats,
                    dropped_state=self.state_in.dropped, dropped_reference=self.input_in.dropped,
                    nonfinite_output=self.nonfinite, stale=self.stale,
                    stale_events=self.stale_events, hold=self.ctrl.hold,
                    held_steps=self.held, time_resets=pairing.time_resets, resets=self.resets)


def main(args=None):
    return common.run(MracControllerNode, args)


if __name__ == '__main__':
    sys.exit(main())
