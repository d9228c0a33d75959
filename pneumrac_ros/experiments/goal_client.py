"""An application's view of the axis: a node that sends goals and trajectories and keeps
what it hears (the goals benchmark and ``test/test_goals.py`` are such an application).

It publishes ``pneumrac/goal`` and ``pneumrac/joint_trajectory`` and records, with the
wall time of arrival where it matters:

- ``in_position``: ``(wall, value)`` of the latched ``pneumrac/in_position``;
- ``truth``: ``(wall, t, x)`` of ``pneumrac/plant/truth`` (the plant's noise-free x, m);
- ``refs``: ``(t, r)`` of ``pneumrac/reference``;
- ``counters``: the reference generator's latest ``~/diagnostics`` counters by name.

Imports rclpy: import this module only once the ROS environment is set.
"""

import time

import numpy as np
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Bool, Float64, Float64MultiArray
from trajectory_msgs.msg import JointTrajectory

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


class GoalClient(Node):
    """The application node (see the module docstring)."""

    def __init__(self, name, context=None):
        super().__init__(name, context=context)
        self.pub_goal = self.create_publisher(Float64, 'pneumrac/goal', 10)
        self.pub_traj = self.create_publisher(JointTrajectory, 'pneumrac/joint_trajectory', 10)
        self.in_position = []
        self.create_subscription(Bool, 'pneumrac/in_position',
                                 lambda m: self.in_position.append((time.monotonic(), m.data)), LATCHED)
        self.truth = []
        self.create_subscription(Float64MultiArray, 'pneumrac/plant/truth',
                                 lambda m: self.truth.append((time.monotonic(), m.data[0], m.data[1])), 100)
        self.refs = []
        self.create_subscription(Float64MultiArray, 'pneumrac/reference',
                                 lambda m: self.refs.append((m.data[0], m.data[1])), 100)
        self.counters = {}
        self.create_subscription(Float64MultiArray, '/reference_generator/diagnostics',
                                 lambda m: self.counters.update(zip(m.layout.dim[0].label.split(','), m.data)),
                                 LATCHED)

    def goal(self, value):
        """Send a position goal (m)."""
        self.pub_goal.publish(Float64(data=float(value)))

    def x_now(self):
        """The newest true position heard (m)."""
        return self.truth[-1][2]

    def x_between(self, w0, w1=None):
        """The true positions heard between wall times w0 and w1 (s; open-ended without w1)."""
        return np.array([x for w, _, x in self.truth if w >= w0 and (w1 is None or w <= w1)])

    def ready(self):
        """The loop hears the goals, and the truth and a first in_position have come."""
        return self.pub_goal.get_subscription_count() > 0 and bool(self.truth) and bool(self.in_position)
