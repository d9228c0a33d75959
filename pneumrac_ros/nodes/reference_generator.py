"""reference_generator: the reference (core ``Reference``) as a ROS 2 node.

On each ``pneumrac/state`` stamped t_k it publishes, stamped t_k, ``pneumrac/reference``
(t,r) for the MRAC, or ``pneumrac/force_cmd`` (t,fd,fd_dot) for a force target (rod
clamped, no MRAC). In lockstep timing it looks one sample ahead: a lockstep plant
stamps its states k * dt, so on state_k the generator also publishes the reference of
t_(k+1), and the controller has it when state_(k+1) comes: the reference is off the
loop's critical path (a step is three hops, plant -> MRAC -> force controller ->
plant, not four). A state whose stamp the look-ahead did not foresee is answered as it
comes (docs/timing.md). It times the scenario from the first state it sees and approaches
the scenario's first level from the measured position (take-over, docs/timing.md);
``duration`` ends the experiment. A reference beyond ``travel_min .. travel_max`` is
refused as a setting. ``waveform: goal`` follows position goals (``pneumrac/goal``,
std_msgs/Float64, m) and trajectories (``pneumrac/joint_trajectory``, the one joint
``joint_name``), shaped by ``core.goals``; a goal outside the travel is refused, logged
and counted. ``pneumrac/in_position`` (std_msgs/Bool, latched, on change) turns true
once the reference stands and r - x, averaged over ``position_window_s``, stays within
``position_tolerance`` for ``settle_time``. Counters on ``~/diagnostics``, health on ``/diagnostics``.
"""

import math
import sys
import time

from rclpy.node import Node
from std_msgs.msg import Bool, Float64
from trajectory_msgs.msg import JointTrajectory

from .. import contract as c
from ..core import plausibility
from ..core.errors import TrajectoryError
from ..core.goals import GoalError, MotionComplete
from ..core.reference import Reference, load_csv
from . import io, runtime
from .diagnostics import ERROR, WARN, Diagnostics, SourceWatch
from .pairing import LockstepStamps, TimeBase
from .params import PendingChanges, declare_from_schema

NODE = 'reference_generator'
DIAGNOSTICS = ('t', 'steps', 'dropped_state', 'nonfinite_output', 'finished', 'rejected_changes',
               'dropped_stamps', 'time_resets', 'second_sources', 'goals', 'rejected_goals',
               'in_position')


def _check_file(proposed, changes):
    """Refuse (at start-up or live) a 'file' waveform whose CSV cannot be read, or whose
    positions leave the travel."""
    if proposed['waveform'] == 'file' and ({'file', 'waveform', 'travel_min', 'travel_max'} & set(changes)):
        try:
            _, values = load_csv(proposed['file'])
        except TrajectoryError as exc:
            raise TrajectoryError(f'file: {exc}') from None
        if proposed['target'] == 'position' and (values.min() < proposed['travel_min']
                                                 or values.max() > proposed['travel_max']):
            raise TrajectoryError(f"file: {proposed['file']} spans {values.min():g} .. {values.max():g} m, "
                                  f"beyond the travel {proposed['travel_min']:g} .. "
                                  f"{proposed['travel_max']:g} m")


class ReferenceGeneratorNode(Node):

    def __init__(self, **node_kwargs):
        super().__init__(NODE, **node_kwargs)
        self.changes = PendingChanges()
        self.params = p = declare_from_schema(self, NODE, self.changes, check=_check_file)
        self.ref = Reference(p)
        self.force_target = p['target'] == 'force'
        self.topic = c.FORCE_CMD if self.force_target else c.REFERENCE
        qos = io.COMMAND_QOS if self.force_target else io.STATE_QOS
        self.pub = io.Publisher(self, self.topic, qos)
        log = self.get_logger()
        self.warn = io.Throttled(log)
        self.state_in = io.InputCheck(c.STATE, log, limits=plausibility.state(p['stroke']))
        self.time_base = TimeBase(p['max_time_gap_s'])
        io.subscribe(self, c.STATE, self._on_state, io.input_qos(p['mode'] == 'realtime'))
        self.with_rate = self.force_target
        # goals from an application (waveform goal); commands: reliable, a few deep
        self.create_subscription(Float64, 'pneumrac/goal', self._on_goal, io.COMMAND_QOS)
        self.create_subscription(JointTrajectory, 'pneumrac/joint_trajectory', self._on_trajectory,
                                 io.COMMAND_QOS)
        self.pub_in_position = self.create_publisher(Bool, 'pneumrac/in_position', io.LATCHED_QOS)
        self.pending_goal = None     # ('goal', m) or ('trajectory', points), for the next state
        self.in_position = None
        self.lookahead = p['mode'] == 'lockstep'
        self.stamps = LockstepStamps()
        self.ahead = None            # (t, r, r_dot, values) published ahead of its state
        self.current = None          # (t, values) of the latest state answered
        self.published_ahead = 0
        self.motion = MotionComplete()
        self._r_prev = None
        self.goals = self.rejected_goals = 0
        self.last_t = 0.0
        self.finished = False
        self.steps = self.nonfinite = self.rejected = 0
        self.sources = SourceWatch(self, [c.relative(c.STATE)])
        self.diag = Diagnostics(self, DIAGNOSTICS, self.counters, self.health)
        self.create_timer(0.1, lambda: self.diag.update(time.monotonic()), clock=io.steady_clock())
        self.create_timer(1.0, self._on_sources, clock=io.steady_clock())

    def _on_state(self, msg):
        state = self.state_in(msg)
        if state is None:
            self.diag.mark()
            return
        t, x = state[0], state[1]
        verdict = self.time_base.check(t)
        if verdict in ('back', 'jump'):
            self.diag.mark()
            self.warn.warning('state_stamp', f'state stamped t = {t:.6f} s dropped: it does not continue the '
                              f'run at t = {self.time_base.last:.6f} s')
            return
        changes = self.changes.take()
        if changes:
            self._apply(changes)
        if verdict in ('first', 'new_base'):
            if verdict == 'new_base':
                self.warn.warning('new_base', f'new time base from t = {t:.6f} s: the scenario starts again')
                self.finished = False
            self.ref.start(t, x)
            self.stamps.reset()
            self.ahead = self.current = None
            if self.ref.approach is not None:
                move = self.ref.approach
                self.get_logger().info(
                    f'taking the axis over at {x * 1e3:.2f} mm: a {move.duration:.2f} s move to the '
                    f"scenario's first level, {move.end * 1e3:.2f} mm, then the scenario")
        current = self.current
        if verdict == 'repeat' and current is not None and current[0] == t:
            # the plant offers state_k again while it waits: the same answer, and ahead of
            # it the look-ahead's (a controller restarted meanwhile needs both)
            self.pub.publish(current[1])
            if self.ahead is not None:
                self.pub.publish(self.ahead[3])
            return
        ahead, self.ahead = self.ahead, None
        if ahead is not None and ahead[0] == t:
            r, r_dot, out = ahead[1], ahead[2], ahead[3]   # published with the previous state
            self.published_ahead += 1
        else:
            published = self._publish(t)
            if published is None:
                return
            r, r_dot, out = published
        self.current = (t, out)
        self.steps += 1
        self.last_t = t
        if not self.force_target:
            self._motion_complete(t, x, r, r_dot)
        duration = self.params['duration']
        if not self.finished and duration > 0.0 and self.ref.elapsed(t) >= duration - 1e-9:
            self.finished = True
            self.diag.mark()
            ahead_note = (f' ({self.published_ahead} of {self.steps} references published a '
                          'sample ahead)' if self.lookahead else '')
            self.get_logger().info(f'experiment duration {duration:g} s reached{ahead_note}')
        if self.lookahead:
            t_next = self.stamps.next(t)
            # the plant steps on while its t is below duration - dt/2 (plant_sim)
            if t_next is not None and (duration <= 0.0 or t < duration - 0.5 * (t_next - t)):
                published = self._publish(t_next)
                if published is not None:
                    self.ahead = (t_next, *published)

    def _publish(self, t):
        """Publish the reference of sample time ``t``: (r, r', the values published), or
        None when not finite."""
        if self.pending_goal is not None:
            self._take_goal(t)
        r, r_dot = self.ref(t)
        out = (t, r, r_dot) if self.with_rate else (t, r)
        if not all(map(math.isfinite, out)):
            self.nonfinite += 1
            self.diag.mark()
            self.warn.warning('nonfinite', f'reference at t = {t:.6f} s is not finite: not published')
            return None
        self.pub.publish(out)
        return r, r_dot, out

    # ------------------------------------------------------------------ goals
    def _refuse_goal(self, why):
        self.rejected_goals += 1
        self.diag.mark()
        self.warn.warning('goal', f'goal refused: {why} ({self.rejected_goals} refused so far)')

    def _on_goal(self, msg):
        if self.ref.goals is None:
            return self._refuse_goal(f"the reference generator runs waveform '{self.params['waveform']}', "
                                     "not 'goal'")
        self.pending_goal = ('goal', float(msg.data))

    def _on_trajectory(self, msg):
        if self.ref.goals is None:
            return self._refuse_goal(f"the reference generator runs waveform '{self.params['waveform']}', "
                                     "not 'goal'")
        name = self.params['joint_name']
        if list(msg.joint_names) != [name]:
            return self._refuse_goal(f'a trajectory for joints {list(msg.joint_names)}: this axis is the '
                                     f"one joint '{name}'")
        points = []
        for i, pt in enumerate(msg.points):
            if len(pt.positions) != 1 or len(pt.velocities) not in (0, 1):
                return self._refuse_goal(f'point {i}: one position (and at most one velocity) expected')
            tau = pt.time_from_start.sec + pt.time_from_start.nanosec * 1e-9
            points.append((tau, pt.positions[0], pt.velocities[0] if pt.velocities else None))
        self.pending_goal = ('trajectory', points)

    def _take_goal(self, t):
        kind, value = self.pending_goal
        self.pending_goal = None
        try:
            if kind == 'goal':
                self.ref.goals.goal(t, value)
            else:
                self.ref.goals.trajectory(t, value)
        except GoalError as exc:
            return self._refuse_goal(str(exc))
        self.goals += 1
        self.diag.mark()
        self.motion.reset()
        self._set_in_position(False)
        self.get_logger().info(f'{kind} taken at t = {t:.3f} s' + (f': {value * 1e3:.3f} mm' if kind == 'goal'
                                                                 else f': {len(value)} points'))

    def _motion_complete(self, t, x, r, r_dot):
        """in_position: the reference stands and the axis stays within the tolerance of it."""
        standing = (self.ref.goals.at_rest if self.ref.goals is not None
                    else r_dot == 0.0 and r == self._r_prev)
        self._r_prev = r
        p = self.params
        value = self.motion.update(t, r, x, standing, p['position_tolerance'], p['settle_time'],
                                   p['position_window_s'])
        if value is not None:
            self._set_in_position(value)

    def _set_in_position(self, value):
        if value != self.in_position:
            self.in_position = value
            self.diag.mark()
            self.pub_in_position.publish(Bool(data=bool(value)))

    def _apply(self, changes):
        try:
            self.ref.set_params(changes)
        except TrajectoryError as exc:
            # the file was readable when the change was accepted, not any more
            self.rejected += 1
            self.diag.mark()
            self.get_logger().error(f'{exc}: keeping the previous trajectory')

    def _on_sources(self):
        if self.sources.check():
            self.diag.mark()

    def counters(self):
        return dict(t=self.last_t, steps=self.steps, dropped_state=self.state_in.dropped,
                    nonfinite_output=self.nonfinite, finished=self.finished,
                    rejected_changes=self.rejected, dropped_stamps=self.time_base.dropped,
                    time_resets=self.time_base.new_bases, second_sources=self.sources.count,
                    goals=self.goals, rejected_goals=self.rejected_goals,
                    in_position=bool(self.in_position))

    def health(self, v, delta):
        problems = []
        if delta.get('nonfinite_output', 0) > 0:
            problems.append((ERROR, 'references not published: non-finite'))
        dropped = delta.get('dropped_state', 0) + delta.get('dropped_stamps', 0)
        if dropped > 0:
            problems.append((WARN, f'{dropped:g} states dropped'))
        if delta.get('rejected_changes', 0) > 0:
            problems.append((WARN, 'a trajectory change could not be applied'))
        if delta.get('rejected_goals', 0) > 0:
            problems.append((WARN, f"{delta['rejected_goals']:g} goals refused"))
        return problems + self.sources.problems()


def main(args=None):
    return runtime.run(ReferenceGeneratorNode, args)


if __name__ == '__main__':
    sys.exit(main())
