"""axis: the whole loop in one process, each node its own, joined by the fast path.

    ros2 run pneumrac_ros axis --ros-args --params-file config/paper.yaml \\
        --params-file config/scenarios/step_60mm.yaml [-p axis:plant:=hardware ...]

The ROS 2 composition pattern: ``plant_sim`` (or ``hardware_bridge``), the reference
generator, the MRAC (not for a force scenario) and the force controller, optionally a
``bag_recorder``, each a Node with its own name, parameters and topics, on one
EventsExecutor, joined by ``io.compose``: a message reaches the process's other nodes
in the same call chain and still goes to the middleware for everyone outside
(docs/timing.md). A node named ``axis`` holds the process's own parameters (``plant``,
``record``, ``bag``, ``observers``, ``priority``, ``lock_memory``, ``gc_control``).
Every node must run the loop's one ``mode``; a real axis runs realtime. ``pneumrac
bringup`` is this process with command-line options.
"""

import sys
import time

from rclpy.node import Node

from ..core.errors import ParameterError, PneumracError
from . import io, runtime
from .diagnostics import WARN, Diagnostics
from .params import declare_from_schema

NODE = 'axis'
DIAGNOSTICS = ('t', 'nodes', 'priority', 'memory_locked', 'gc_controlled')


class AxisNode(Node):
    """The composed process's own node: its parameters, real-time practice, diagnostics."""

    def __init__(self, **node_kwargs):
        super().__init__(NODE, **node_kwargs)
        self.params = declare_from_schema(self, NODE)
        p = self.params
        self.practice = runtime.RealtimePractice(p['priority'], p['lock_memory'], p['gc_control'])
        self.warnings = []
        self.nodes = []
        self.diag = Diagnostics(self, DIAGNOSTICS, self.counters, self.health)
        self.create_timer(1.0, lambda: self.diag.update(time.monotonic()), clock=io.steady_clock())

    def start(self, nodes):
        """The loop is built: apply the real-time practice (after start-up, so the objects
        built so far are frozen out of the collector and every thread gets the priority)."""
        self.nodes = nodes
        for warning in self.practice.apply():
            self.warnings.append(warning)
            self.get_logger().warning(warning)
        if self.practice.gc_control:
            self.create_timer(self.practice.GC_PERIOD_S, self.practice.collect, clock=io.steady_clock())
        names = ', '.join(n.get_fully_qualified_name() for n in nodes if n is not self)
        applied = '; '.join(self.practice.applied) or 'normal scheduling'
        self.get_logger().info(f'composed loop: {names} ({applied})')
        self.diag.mark()

    def stop_when(self, done):
        """End the process's run (as Ctrl-C does, safe-state hooks and all) once ``done()``."""
        def check():
            if done():
                timer.cancel()
                self.get_logger().info('the scenario\'s duration is reached: stopping')
                runtime.request_stop()
        timer = self.create_timer(0.01, check, clock=io.steady_clock())

    def on_shutdown(self):
        self.practice.undo()

    def counters(self):
        applied = ' '.join(self.practice.applied)
        return dict(t=0.0, nodes=len(self.nodes), priority=self.practice.priority if 'SCHED_FIFO'
                    in applied else 0, memory_locked='mlockall' in applied,
                    gc_controlled='gc frozen' in applied)

    def health(self, v, delta):
        return [(WARN, w) for w in self.warnings]


def build(context=None, params=None, recorder_bag=None, node_kwargs=None):
    """The loop's nodes in ``context`` (default: rclpy's), composed: a :class:`Loop`.

    ``params`` are the validated values of the process's params files (``core.params``),
    used to tell what the recorder records; ``recorder_bag`` overrides ``axis.bag``
    (and turns recording on).
    """
    from .force_controller import ForceControllerNode
    from .mrac_controller import MracControllerNode
    from .reference_generator import ReferenceGeneratorNode
    kw = dict(node_kwargs or {})
    if context is not None:
        kw['context'] = context
    axis = AxisNode(**kw)
    nodes = [axis]
    try:
        hardware = axis.params['plant'] == 'hardware'
        if not hardware:
            from .plant_sim import PlantSim
            nodes.append(PlantSim(**kw))
        # The order the fast path serves a state in: reference, MRAC, force loop.
        ref = ReferenceGeneratorNode(**kw)
        nodes.append(ref)
        force_target = ref.force_target
        mrac = None if force_target else MracControllerNode(**kw)
        if mrac is not None:
            nodes.append(mrac)
        force = ForceControllerNode(**kw)
        nodes.append(force)
        if hardware:
            # Last: its safety thread starts at once, and everything built before it is then
            # frozen out of the collector (its constructor collects once), so the thread is
            # not stalled by start-up work.
            from .hardware_bridge import HardwareBridge
            nodes.insert(1, HardwareBridge(**kw))
        plant = nodes[1]
        loop = Loop(axis, plant, ref, mrac, force)
        _check_one_timing(loop, hardware)
        bag = recorder_bag or axis.params['bag']
        if recorder_bag is not None or axis.params['record']:
            loop.recorder = _recorder(context, bag, params, force_target, loop.realtime, node_kwargs)
            nodes.append(loop.recorder)
        if not hardware:
            # every subscriber of the state the plant waits for is in this process
            plant.required_state_subscribers = ((2 if force_target else 3) + (loop.recorder is not None)
                                                + axis.params['observers'])
            plant.duration = ref.params['duration']
        loop.nodes = nodes
        io.compose(nodes)
        axis.start(nodes)
        if hardware and ref.params['duration'] > 0.0:
            axis.stop_when(lambda: ref.finished)     # a simulated plant ends the run itself
        return loop
    except BaseException:
        for node in reversed(nodes):
            hook = getattr(node, 'on_shutdown', None)
            if callable(hook):
                hook()
            node.destroy_node()
        raise


def _check_one_timing(loop, hardware):
    modes = {n.get_name(): n.params['mode'] for n in loop.controllers()}
    if len(set(modes.values())) > 1:
        raise ParameterError('mode', 'the nodes of the loop disagree ('
                             + ', '.join(f'{k}: {v}' for k, v in modes.items())
                             + '): set it once for every node under /**')
    if not hardware and loop.plant.params['mode'] != loop.mode:
        raise ParameterError('mode', f"plant_sim runs {loop.plant.params['mode']} but the controllers "
                             f'{loop.mode}: set it once for every node under /**')
    if hardware and loop.mode != 'realtime':
        raise ParameterError('mode', 'a real axis keeps its own clock: the loop must run realtime '
                             '(config/hardware.yaml sets it under /**; give it last)')


def _recorder(context, bag, params, force_target, realtime, node_kwargs):
    from rclpy.parameter import Parameter

    from .. import contract as c
    from ..core.runner import published_topics
    from .bag_recorder import PARAMETER_EVENTS, make_recorder
    if params is not None:
        topics = [c.relative(t) for t in published_topics(params)]
    else:
        topics = [c.relative(t) for t in c.TOPICS
                  if not (force_target and t in (c.REFERENCE, c.MRAC_STATE))]
    kw = dict(node_kwargs or {})
    overrides = list(kw.pop('parameter_overrides', []))
    overrides.append(Parameter('mode', value='realtime' if realtime else 'lockstep'))
    from .bag_recorder import default_path
    return make_recorder(context, bag or default_path(), topics=topics + [PARAMETER_EVENTS],
                         parameter_overrides=overrides, **kw)


class Loop:
    """The nodes of one composed loop."""

    def __init__(self, axis, plant, ref, mrac, force):
        self.axis, self.plant, self.ref, self.mrac, self.force = axis, plant, ref, mrac, force
        self.recorder = None
        self.nodes = []

    def controllers(self):
        return [n for n in (self.ref, self.mrac, self.force) if n is not None]

    @property
    def mode(self):
        return self.force.params['mode']

    @property
    def realtime(self):
        return self.mode == 'realtime'

    @property
    def hardware(self):
        return self.axis.params['plant'] == 'hardware'


def main(args=None):
    def factory():
        return build().nodes
    try:
        return runtime.run(factory, args)
    except PneumracError as exc:          # raised before spinning, e.g. a recorder path
        print(f'axis: {exc}', file=sys.stderr)
        return 1


if __name__ == '__main__':
    sys.exit(main())
