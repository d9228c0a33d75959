"""``pneumrac bringup``: the whole loop in one process, on one EventsExecutor.

    pneumrac bringup --params FILE [--scenario NAME] [--duration S] [--bag DIR | --no-bag]
                     [--ros-args ...]

Starts plant_sim, force_controller, mrac_controller (not for a force-target
scenario, which has no position loop) and reference_generator in one process,
on one ``rclpy.experimental.EventsExecutor`` (measured the fastest executor in
this rclpy; design.md 3). The parameters come from the params files exactly as
for separately started nodes: ``--params FILE`` then the scenario file go to
rclpy as ``--ros-args --params-file`` (after being validated against the schema
here, so a bad file fails before ROS starts, with the parameter named); any
``--ros-args`` of the command line come after them and win. ``--duration``
overrides reference_generator.duration.

The run ends when the sample time reaches the duration (the plant stops
stepping); the command then exits 0. A duration of 0 runs until Ctrl-C (or
SIGTERM), which also exits 0. The spinning, signals and shutdown are
``common.run``'s, as for every node executable.

Recording is on by default, as in the launch file: a ``bag_recorder`` node in the
same executor records every contract topic of the run and ``/parameter_events``
to ``--bag DIR`` (default: ``pneumrac_YYYY_MM_DD-HH_MM_SS`` in the working
directory), flushing every ``flush_period_s`` and closing the bag on the way out
(after Ctrl-C too); the plant waits for it, so the bag starts at step 0.
``--no-bag`` records nothing. Exit codes: 0 done, 1 a node (or the recorder)
could not start, 2 bad arguments or params files.

``Collector`` gathers topics in memory, for the tests and ``processes``.
"""

import argparse
import math
import os
import sys
import time

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.utilities import remove_ros_args
from std_msgs.msg import Float64MultiArray

from .. import contract as c
from ..core import params as core_params
from ..core.errors import PneumracError
from ..core.runner import published_topics
from . import common


class Collector(Node):
    """Subscribes to contract topics and keeps every well-formed message's values.

    ``arrays()`` gives ``{topic: ndarray (n, nfields)}`` (the layout of
    ``contract.FIELDS``); with ``dedupe`` a repeated sample time keeps its first
    row (the lockstep plant re-offers a step while it waits).
    """

    def __init__(self, topics=None, name='pneumrac_collector', depth=10000, **node_kwargs):
        super().__init__(name, **node_kwargs)
        self.rows = {}
        self.last_t = {}
        self.dropped = 0
        # Reliable like the loop's publishers (so nothing is lost), and a deep queue
        # so a burst is buffered rather than overwritten.
        qos = QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)
        self.subs = {}
        for topic in (topics or c.TOPICS):
            self.rows[topic] = []
            self.subs[topic] = self.create_subscription(
                Float64MultiArray, c.relative(topic), self._callback(topic), qos)

    def _callback(self, topic):
        label, n, rows, last = c.label(topic), len(c.FIELDS[topic]), self.rows[topic], self.last_t

        def on_msg(msg):
            dim = msg.layout.dim
            if not dim or dim[0].label != label or len(msg.data) != n:
                self.dropped += 1
                return
            row = tuple(msg.data)
            rows.append(row)
            last[topic] = row[0]
        return on_msg

    def matched(self):
        """Topics whose subscription has at least one matched publisher."""
        return [t for t, s in self.subs.items() if s.get_publisher_count() > 0]

    def latest(self, topic):
        return self.last_t.get(topic, -math.inf)

    def arrays(self, dedupe=True):
        from ..bags import first_row_per_t
        out = {topic: np.array(rows, dtype=float) for topic, rows in self.rows.items() if rows}
        return first_row_per_t(out) if dedupe else out


def _parser():
    p = argparse.ArgumentParser(
        prog='pneumrac bringup',
        description='Run plant_sim, force_controller, mrac_controller and reference_generator in one '
                    'process (one EventsExecutor) until the scenario ends.')
    p.add_argument('--params', metavar='FILE', default=None,
                   help='ROS 2 params file (default: config/paper.yaml of the package)')
    p.add_argument('--scenario', metavar='NAME',
                   help='scenario name from config/scenarios/, or a path to a params file, '
                        'overlaid on --params')
    p.add_argument('--duration', metavar='S', type=float,
                   help='length of the run in sample time, s (default: reference_generator.duration; '
                        '0 = until Ctrl-C)')
    bag = p.add_mutually_exclusive_group()
    bag.add_argument('--bag', metavar='DIR',
                     help='record the run to a new rosbag2 bag at DIR (default: '
                          'pneumrac_YYYY_MM_DD-HH_MM_SS in the working directory)')
    bag.add_argument('--no-bag', action='store_true', help='do not record')
    return p


def build_nodes(context, params, duration, bag=None, node_kwargs=None):
    """The loop's nodes in ``context``: (plant, [all nodes], recorder or None).

    With ``bag``, a ``bag_recorder`` node writing the run to that new bag, which the
    plant waits for as one more state subscriber.
    """
    from .bag_recorder import PARAMETER_EVENTS, make_recorder
    from .force_controller import ForceControllerNode
    from .mrac_controller import MracControllerNode
    from .plant_sim import PlantSim
    from .reference_generator import ReferenceGeneratorNode
    kw = dict(node_kwargs or {})
    if context is not None:
        kw['context'] = context
    force_target = params['reference_generator']['target'] == 'force'
    ref_overrides = [Parameter('duration', value=float(duration))]
    nodes = [PlantSim(**kw), ForceControllerNode(**kw)]
    if not force_target:
        nodes.append(MracControllerNode(**kw))
    nodes.append(ReferenceGeneratorNode(parameter_overrides=ref_overrides, **kw))
    recorder = None
    if bag is not None:
        recorder = make_recorder(context, bag, topics=[c.relative(t) for t in published_topics(params)]
                                 + [PARAMETER_EVENTS], **(node_kwargs or {}))
        nodes.append(recorder)
    plant = nodes[0]
    plant.duration = float(duration)
    for node in nodes[1:]:
        if hasattr(node, 'realtime'):    # the controllers follow the plant's timing mode
            node.realtime = not plant.lockstep
    # every subscriber of the state is in this process: wait for exactly those
    plant.required_state_subscribers = (2 if force_target else 3) + (recorder is not None)
    return plant, nodes, recorder


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    args = _parser().parse_args(remove_ros_args(argv))

    def log(text):
        print(text, file=sys.stderr)

    try:
        files = [args.params or core_params.config_path('paper.yaml')]
        if args.scenario:
            files.append(core_params.scenario_path(args.scenario))
        params = core_params.load_params(files)
    except PneumracError as exc:
        log(f'pneumrac bringup: {exc}')
        return 2
    bag = None
    if not args.no_bag:
        from .bag_recorder import default_path
        bag = args.bag or default_path()
        if os.path.exists(bag):
            log(f'pneumrac bringup: --bag {bag}: already exists (a bag is never overwritten)')
            return 2
    duration = params['reference_generator']['duration'] if args.duration is None else args.duration
    if not (math.isfinite(duration) and duration >= 0.0):
        log(f'pneumrac bringup: --duration must be >= 0 s, got {duration!r}')
        return 2

    ros_args = ['pneumrac_bringup', '--ros-args']
    for f in files:
        ros_args += ['--params-file', str(f)]
    ros_args.append('--')          # ends this section; the command line's --ros-args follow

    built = {}

    def factory():
        plant, nodes, recorder = build_nodes(None, params, duration, bag=bag)
        built.update(plant=plant, recorder=recorder)
        plant.on_finish = lambda: _stop_when_flushed(plant, recorder)
        return nodes

    # common.run: one EventsExecutor, clean Ctrl-C/SIGTERM, the nodes' on_shutdown hooks
    status = common.run(factory, ros_args + argv)
    plant, recorder = built.get('plant'), built.get('recorder')
    if plant is None:
        return status or 1
    wall = plant.stepping_wall_s()
    timing = (f'{plant.timeouts} lockstep timeouts' if plant.lockstep else
              f'{plant.missed} of {plant.steps} cycles without their valve command in time')
    end = 'run over' if plant.finished else 'interrupted'
    log(f'pneumrac bringup: {end} at t = {plant.plant.t:.3f} s: {plant.steps} steps in {wall:.2f} s '
        f'of stepping ({plant.steps / max(wall, 1e-9):.0f} steps/s), {timing}')
    if recorder is not None:
        log(f'pneumrac bringup: bag written to {recorder.path} '
            f'({sum(recorder.received.values())} messages)')
    return status


def _stop_when_flushed(plant, recorder, limit_s=1.0):
    """End common.run once the last valve command has reached the recorder (or after
    ``limit_s``): it is published in the same step that ends the run."""
    t_end = plant.plant.t
    since = time.monotonic()

    def check():
        if (recorder is None or recorder.latest(c.VALVE_CMD) >= t_end
                or time.monotonic() - since > limit_s):
            timer.cancel()
            common.request_stop()
    timer = plant.create_timer(0.005, check, clock=Clock(clock_type=ClockType.STEADY_TIME))


if __name__ == '__main__':
    sys.exit(main())
