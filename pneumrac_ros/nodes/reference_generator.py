"""reference_generator: the reference trajectory (core ``Reference``) as a ROS 2 node.

On each ``pneumrac/state`` message stamped t_k it evaluates the trajectory at
t_k and publishes, stamped t_k:

- ``target: position``: ``pneumrac/reference`` (t,r, and r_dot when the contract
  carries it), for the MRAC controller;
- ``target: force``: ``pneumrac/force_cmd`` (t,fd,fd_dot) directly, for the
  force-tracking experiment (rod clamped, no MRAC).

Driving the reference from the state's sample time (instead of a timer of its
own) is what makes a lockstep run equal the offline run, and it works unchanged
in realtime. A repeated stamp is answered again (the trajectory has no state).

``duration`` (sample time, 0 = endless) is the length of the experiment: the
node logs when it is reached and ``finished`` becomes True; ``pneumrac bringup``
stops the plant there. A ``waveform: file`` whose CSV cannot be read is refused
(at start-up, or as a live change, with the reason); should the file become
unreadable between acceptance and use, that is logged and the previous
trajectory kept. ``target`` is read-only (it decides the output topic).
Counters on ``~/diagnostics`` (fields ``DIAGNOSTICS``).
"""

import math
import sys
import time

from rclpy.node import Node
from std_msgs.msg import Float64MultiArray

from .. import contract as c
from ..core.errors import TrajectoryError
from ..core.reference import Reference, load_csv
from . import common
from .common import Diagnostics, PendingChanges, Publisher, steady_clock

NODE = 'reference_generator'
DIAGNOSTICS = ('t', 'steps', 'dropped_state', 'nonfinite_output', 'finished', 'rejected_changes')


def _check_file(proposed, changes):
    """Refuse (at start-up or live) a 'file' waveform whose CSV cannot be read."""
    if proposed['waveform'] == 'file' and ('file' in changes or 'waveform' in changes):
        try:
            load_csv(proposed['file'])
        except TrajectoryError as exc:
            raise TrajectoryError(f'file: {exc}') from None


class ReferenceGeneratorNode(Node):

    def __init__(self, **node_kwargs):
        super().__init__(NODE, **node_kwargs)
        self.changes = PendingChanges()
        self.params = common.declare_from_schema(self, NODE, self.changes, check=_check_file)
        self.ref = Reference(self.params)
        self.force_target = self.params['target'] == 'force'
        self.topic = c.FORCE_CMD if self.force_target else c.REFERENCE
        qos = common.COMMAND_QOS if self.force_target else common.STATE_QOS
        self.pub = Publisher(self, self.topic, qos)
        self.state_in = common.InputCheck(c.STATE, self.get_logger())
        self.create_subscription(Float64MultiArray, c.relative(c.STATE), self._on_state,
                                 common.STATE_QOS)
        self.with_rate = self.force_target or 'r_dot' in c.FIELDS[c.REFERENCE]
        self.last_t = 0.0
        self.finished = False
        self.steps = self.nonfinite = self.rejected = 0
        self.diag = Diagnostics(self, DIAGNOSTICS, self.counters)
        self.create_timer(0.1, lambda: self.diag.update(time.monotonic()), clock=steady_clock())

    def _on_state(self, msg):
        state = self.state_in(msg)
        if state is None:
            self.diag.mark()
            return
        changes = self.changes.take()
        if changes:
            self._apply(changes)
        t = state[0]
        r, r_dot = self.ref(t)
        out = (t, r, r_dot) if self.with_rate else (t, r)
        if not all(map(math.isfinite, out)):
            self.nonfinite += 1
            self.diag.mark()
            self.get_logger().warning(f'reference at t = {t:.6f} s is not finite: not published',
                                      throttle_duration_sec=1.0)
            return
        self.steps += 1
        self.last_t = t
        self.pub.publish(out)
        duration = self.params['duration']
        if not self.finished and duration > 0.0 and t >= duration - 1e-9:
            self.finished = True
            self.diag.mark()
            self.get_logger().info(f'experiment duration {duration:g} s reached')

    def _apply(self, changes):
        previous = dict(self.ref.params)
        try:
            self.ref.set_params(changes)
        except TrajectoryError as exc:
            # the file was readable when the change was accepted, not any more
            self.rejected += 1
            self.diag.mark()
            self.get_logger().error(f'{exc}: keeping the previous trajectory')
            self.ref = Reference(previous)

    def counters(self):
        return dict(t=self.last_t, steps=self.steps, dropped_state=self.state_in.dropped,
                    nonfinite_output=self.nonfinite, finished=self.finished,
                    rejected_changes=self.rejected)


def main(args=None):
    return common.run(ReferenceGeneratorNode, args)


if __name__ == '__main__':
    sys.exit(main())
