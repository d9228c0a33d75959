"""Plumbing shared by the pneumrac_ros nodes (no equations live here).

- Parameters: :func:`declare_from_schema` turns a node's table in
  ``pneumrac_ros.core.params`` into declared ROS parameters with descriptors, and
  wires the three set-parameter callbacks: integer-for-double conversion before
  validation, validation (schema rule and cross-parameter conditions), and an
  ``apply(changes)`` hook that runs only after a change was accepted.
- Messages: :func:`make_msg` builds the reusable, self-describing
  ``Float64MultiArray`` of a contract topic; :class:`InputCheck` refuses malformed
  input (wrong label, wrong size, NaN/inf) and counts and reports what it dropped.
- QoS by meaning: :data:`STATE_QOS`, :data:`COMMAND_QOS`, :data:`LATCHED_QOS`.
- Node helpers: :class:`Publisher` (a contract topic with its reused message),
  :class:`Diagnostics` (``~/diagnostics`` counters), :class:`PendingChanges`
  (accepted parameter changes held for the next step), :class:`StepPairing`
  (which state a controller computes with which input), the steady clock of the
  wall-time timers.
- :func:`run`: the body of every ``main()``: init, build, spin, safe shutdown.
"""

import contextlib
import copy
import math
import signal
import sys
import threading
import time

import rclpy
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from .. import contract
from ..core.errors import ParameterError, PneumracError
from ..core.params import NODE_PARAMS, cross_check

__all__ = [
    'STATE_QOS', 'COMMAND_QOS', 'LATCHED_QOS',
    'descriptor', 'declare_from_schema',
    'make_msg', 'InputCheck',
    'Publisher', 'Diagnostics', 'PendingChanges', 'StepPairing', 'PairedController', 'steady_clock', 'watchdog_period',
    'run', 'request_stop', 'user_args',
]

# ----------------------------------------------------------------------------- QoS

#: Measured streams (state, reference, controller states): reliable, so a lockstep
#: run never loses the sample of a step; depth 10 absorbs a short scheduling gap.
STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)

#: Commands (force, valve): reliable, as a lost command is a lost control step.
COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)

#: Configuration and status that a late joiner must still get: the last one, latched.
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)

# ----------------------------------------------------------------------------- parameters

_ROS_TYPE = {
    'double': Parameter.Type.DOUBLE,
    'integer': Parameter.Type.INTEGER,
    'bool': Parameter.Type.BOOL,
    'string': Parameter.Type.STRING,
}


def descriptor(param):
    """The ``ParameterDescriptor`` of one schema ``Param``.

    The description carries the unit and the rule; a range is attached when both
    bounds exist (rclpy checks it, inclusively, before our callback runs). Open and
    one-sided bounds, choices and cross-parameter conditions are checked by the
    callback that :func:`declare_from_schema` installs.
    """
    unit = f' [{param.unit}]' if param.unit else ''
    d = ParameterDescriptor(
        name=param.name,
        type=_ROS_TYPE[param.kind].value,
        description=f'{param.description}{unit}; {param.rule()}',
        additional_constraints=param.rule(),
        read_only=param.read_only,
        dynamic_typing=False,
    )
    if param.lo is not None and param.hi is not None:
        if param.kind == 'double':
            d.floating_point_range = [FloatingPointRange(
                from_value=float(param.lo), to_value=float(param.hi), step=0.0)]
        elif param.kind == 'integer':
            d.integer_range = [IntegerRange(
                from_value=int(math.ceil(param.lo)), to_value=int(math.floor(param.hi)), step=1)]
    return d


def _normalized(param, parameter):
    """``parameter`` with an integer turned into a double (or an integral double into
    an integer) when the schema says so; otherwise ``parameter`` itself."""
    kind, t = param.kind, parameter.type_
    if kind == 'double' and t == Parameter.Type.INTEGER:
        return Parameter(parameter.name, Parameter.Type.DOUBLE, float(parameter.value))
    if (kind == 'integer' and t == Parameter.Type.DOUBLE
            and math.isfinite(parameter.value) and float(parameter.value).is_integer()):
        return Parameter(parameter.name, Parameter.Type.INTEGER, int(parameter.value))
    return parameter


class _SchemaCallbacks:
    """The pre-set, on-set and post-set callbacks of one node's schema parameters."""

    def __init__(self, node, key, schema, values, apply, check):
        self.node = node
        self.key = key
        self.schema = schema
        self.values = values
        self.apply = apply
        self.check = check

    def pre_set(self, parameters):
        # `ros2 param set /mrac_controller kp 4000` sends an INTEGER; rclpy would refuse
        # the type change before any validation. Hand it on as the number it means.
        out = []
        for prm in parameters:
            param = self.schema.get(prm.name)
            out.append(_normalized(param, prm) if param is not None else prm)
        return out

    def changes(self, parameters):
        """``{name: coerced value}`` of the schema parameters in ``parameters``."""
        return {prm.name: self.schema[prm.name].coerce(prm.value)
                for prm in parameters if prm.name in self.schema}

    def on_set(self, parameters):
        try:
            changes = self.changes(parameters)
            if changes:
                proposed = dict(self.values)
                proposed.update(changes)
                cross_check(self.key, proposed)
                if self.check is not None:
                    self.check(proposed, changes)
        except ValueError as exc:       # ParameterError and the node's own checks
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def post_set(self, parameters):
        changes = self.changes(parameters)
        if not changes:
            return
        self.values.update(changes)
        if self.apply is not None:
            try:
                self.apply(dict(changes))
            except ValueError as exc:
                self.node.get_logger().error(
                    f'accepted parameter change {changes} could not be applied: {exc}')


def declare_from_schema(node, key, apply=None, *, check=None, params=None):
    """Declare every parameter of ``NODE_PARAMS[key]`` on ``node``; return their values.

    ``key`` names the node's table in ``pneumrac_ros.core.params`` (normally the
    default node name, whatever the node was renamed to); ``params`` replaces that
    table with another list of ``Param`` (for nodes the schema does not cover).

    Values come from the params files and ``-p`` overrides of the command line (an
    integer given for a double is taken as that number) and are checked as a whole
    at start-up: a bad one raises ``ParameterError`` naming the parameter and rule.

    Live changes (the standard parameter services, ``ros2 param set``) are checked
    by each parameter's rule, then by ``cross_check`` of the node's whole set with
    the change applied, then by ``check(proposed, changes)`` when given (it raises
    ``ValueError`` to refuse); a refusal returns ``successful=False`` with a reason
    of the form ``'<name>: <rule>'`` (read-only and inclusive-range refusals come
    from rclpy and name the parameter too). After acceptance the returned dict is
    updated in place and ``apply(changes)`` is called with ``{name: value}`` of
    what changed; it is not called for the start-up values.
    """
    table = list(NODE_PARAMS[key] if params is None else params)
    schema = {p.name: p for p in table}

    # Integer-valued overrides of doubles (a YAML `kp: 4000`) would make the
    # declaration itself fail; rclpy offers no public way to adjust overrides.
    overrides = getattr(node, '_parameter_overrides', None)
    if isinstance(overrides, dict):
        for name, param in schema.items():
            if name in overrides:
                overrides[name] = _normalized(param, overrides[name])

    source = f'{node.get_fully_qualified_name()} start-up parameters'
    values = {}
    for param in table:
        try:
            declared = node.declare_parameter(param.name, param.default, descriptor(param))
        except (InvalidParameterValueException, InvalidParameterTypeException) as exc:
            # Say it in the schema's words when the override alone explains it.
            override = overrides.get(param.name) if isinstance(overrides, dict) else None
            if override is not None:
                param.coerce(override.value, source)
            raise ParameterError(param.name, exc.args[0] if exc.args else str(exc), source) from None
        values[param.name] = param.coerce(declared.value, source)
    cross_check(key, values, source)
    if check is not None:
        check(dict(values), dict(values))

    callbacks = _SchemaCallbacks(node, key, schema, values, apply, check)
    node.add_pre_set_parameters_callback(callbacks.pre_set)
    node.add_on_set_parameters_callback(callbacks.on_set)
    node.add_post_set_parameters_callback(callbacks.post_set)
    return values


# ----------------------------------------------------------------------------- messages

def make_msg(topic):
    """A ``Float64MultiArray`` laid out for contract ``topic``, data zeroed.

    Build one per publisher and reuse it: assign ``msg.data`` from a list or an
    ``array.array('d')`` (a numpy array is copied element by element, slowly).
    """
    fields = contract.FIELDS[topic]
    n = len(fields)
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=contract.label(topic), size=n, stride=n)]
    msg.layout.data_offset = 0
    msg.data = [0.0] * n
    return msg


class InputCheck:
    """Validate incoming messages of one contract topic.

    ``check(msg)`` (or ``check.values(msg)``) returns the message's values as a tuple
    of floats, or ``None`` when the message is dropped: its ``layout.dim[0].label``
    differs from the contract's, it has the wrong number of elements, or an element
    is NaN or infinite. Drops are counted per reason in ``drops``
    (``label``, ``size``, ``non_finite``) and reported on ``logger`` as a warning
    naming the topic and the reason, at most once per ``throttle_s`` per check
    (rclpy's own throttling is per call site, so two topics would share it).
    """

    REASONS = ('label', 'size', 'non_finite')

    def __init__(self, topic, logger=None, throttle_s=1.0):
        self.topic = topic
        self.label = contract.label(topic)
        self.size = len(contract.FIELDS[topic])
        self.logger = logger
        self.throttle_s = float(throttle_s)
        self.accepted = 0
        self.drops = dict.fromkeys(self.REASONS, 0)
        self._last_warning = -math.inf
        self._unreported = 0

    @property
    def dropped(self):
        """Total number of dropped messages."""
        return sum(self.drops.values())

    def __call__(self, msg):
        dims = msg.layout.dim
        if not dims or dims[0].label != self.label:
            got = dims[0].label if dims else '(no layout)'
            return self._drop('label', f"label '{got}', expected '{self.label}'")
        data = msg.data
        if len(data) != self.size:
            return self._drop('size', f'{len(data)} elements, expected {self.size}')
        values = tuple(data)
        if not all(map(math.isfinite, values)):
            bad = [f for f, v in zip(contract.FIELDS[self.topic], values) if not math.isfinite(v)]
            return self._drop('non_finite', f"non-finite {', '.join(bad)}")
        self.accepted += 1
        return values

    values = __call__

    def _drop(self, reason, detail):
        self.drops[reason] += 1
        self._unreported += 1
        if self.logger is not None:
            now = time.monotonic()
            if now - self._last_warning >= self.throttle_s:
                more = (f' ({self._unreported - 1} more dropped since the last report)'
                        if self._unreported > 1 else '')
                counts = ', '.join(f'{r} {n}' for r, n in self.drops.items())
                self.logger.warning(f'{self.topic}: dropped a message: {detail}{more}; '
                                    f'dropped so far: {counts}')
                self._last_warning = now
                self._unreported = 0
        return None


# ----------------------------------------------------------------------------- node helpers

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
        self.pub = node.create_publisher(Float64MultiArray, '~/diagnostics', LATCHED_QOS)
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
        self.pub = node.create_publisher(Float64MultiArray, contract.relative(topic), qos)
        self.msg = make_msg(topic)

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


class StepPairing:
    """Which state sample a controller computes with which input, and when.

    Shared by the force and MRAC controllers: both compute one step per state
    sample (t, ...) with an input stamped t (lockstep) or their latest input
    (realtime). The node gives three hooks:

    - ``compute(state, inp)``: the step; returns True when it published (a step
      refused for a non-finite output is not served: a repeat of its stamp is then
      computed again rather than answered from the cache);
    - ``repeat()``: answer a repeated stamp of the step just served (the lockstep
      plant re-offers a state while it waits) with the cached output;
    - ``restart(t)``: the state time went back (a new run): reset the controller.

    Lockstep: step k is computed as soon as both state_k and the input stamped t_k
    are here, whichever comes second, so a lockstep run equals the offline one. If
    state_(k+1) arrives while step k still waits for its input (an upstream node
    late or gone), step k is served late with the latest input (counted in
    ``late``), so the output keeps following the last input. A repeated stamp
    changes nothing while its step waits: no step is computed twice, or early.

    Realtime: every state is computed at once with the latest input (one sample
    old), so the state-to-output path is a single hop; only the first state waits
    for a first input.
    """

    def __init__(self, realtime, compute, repeat, restart):
        self.realtime = bool(realtime)
        self._compute = compute
        self._repeat = repeat
        self._restart = restart
        self.pending = None          # the latest state, not yet served
        self.latest = None           # the latest input
        self.served_t = -math.inf    # t of the last step served
        self.late = self.repeats = self.time_resets = 0

    @property
    def waiting(self):
        """A state is here and its step waits for its input."""
        return self.pending is not None

    def last_t(self, default=0.0):
        """t of the last step served, ``default`` before the first."""
        return self.served_t if math.isfinite(self.served_t) else default

    def on_state(self, state):
        t = state[0]
        if t == self.served_t:
            self.repeats += 1
            self._repeat()
            return
        if t < self.served_t or (self.pending is not None and t < self.pending[0]):
            self.time_resets += 1
            self.served_t = -math.inf
            self.pending = None
            self._restart(t)
        if self.realtime:
            if self.latest is not None:
                self._serve(state, self.latest)
            else:
                self.pending = state
            return
        if self.pending is not None and self.pending[0] < t and self.latest is not None:
            self.late += 1
            self._serve(self.pending, self.latest)
        self.pending = state
        if self.latest is not None and self.latest[0] == t:
            self._serve(state, self.latest)

    def on_input(self, inp):
        self.latest = inp
        if self.pending is not None and (self.realtime or self.pending[0] == inp[0]):
            self._serve(self.pending, inp)

    def _serve(self, state, inp):
        self.pending = None
        if self._compute(state, inp):
            self.served_t = state[0]


class PairedController:
    """The input side the two controller nodes share (a mixin for an rclpy Node).

    The node sets, in ``__init__``: ``pairing`` (a :class:`StepPairing` with the hooks
    ``_compute``, ``_repeat`` and ``_restart``), ``state_in`` and ``input_in``
    (:class:`InputCheck`), ``diag`` (:class:`Diagnostics`), ``out`` (the
    :class:`Publisher` the plant waits for), ``cached`` (its last values) and
    ``nonfinite`` (a counter), and defines ``_compute(state, inp)`` (which returns
    ``self._refuse(t, why)`` for a step it does not publish) and ``_new_run()``. It subscribes ``_on_state``
    and ``_on_input``. ``state_wall`` and ``stale`` feed the node's watchdog.
    """

    #: appended to the log line when the state comes back after a stall
    RECOVERY = ''

    @property
    def realtime(self):
        """Realtime timing (each state at once with the latest input); False: lockstep."""
        return self.pairing.realtime

    @realtime.setter
    def realtime(self, on):
        self.pairing.realtime = bool(on)

    def _on_state(self, msg):
        state = self.state_in(msg)
        if state is None:
            self.diag.mark()
            return
        self.state_wall = time.monotonic()
        if self.stale:
            self.stale = False
            self.diag.mark()
            self.get_logger().info(f'state back at t = {state[0]:.6f} s{self.RECOVERY}')
        self.pairing.on_state(state)

    def _on_input(self, msg):
        inp = self.input_in(msg)
        if inp is None:
            self.diag.mark()
            return
        self.pairing.on_input(inp)

    def _repeat(self):
        self.out.publish(self.cached)

    def _restart(self, t):
        self.get_logger().warning(f'state time went back to t = {t:.6f} s: new run, '
                                  'controller reset')
        self.cached = None
        self._new_run()

    def _refuse(self, t, why):
        """A step not published (non-finite input or output): counted in ``nonfinite``."""
        self.nonfinite += 1
        self.diag.mark()
        self.get_logger().warning(f'step at t = {t:.6f} s not published: {why} '
                                  f'({self.nonfinite} so far)', throttle_duration_sec=1.0)
        return False


# ----------------------------------------------------------------------------- main()

#: Longest wait inside one executor call; bounds how late a stop request is seen.
SPIN_TIMEOUT_S = 0.1

_active = []     # the stop events of the run() calls in progress (innermost last)


def request_stop():
    """Ask the running :func:`run` to return as after Ctrl-C (safe-state hooks run).

    Safe to call from a node callback, e.g. when an experiment has reached its end.
    """
    for stop in _active:
        stop.set()


def user_args(args=None):
    """The command-line arguments that are not ROS's (``--ros-args ...`` removed),
    without the program name, for a node's own argparse."""
    return remove_ros_args(sys.argv if args is None else list(args))[1:]


def _make_executor(kind, context):
    if kind == 'events':
        try:
            from rclpy.experimental import EventsExecutor
        except ImportError:
            rclpy.logging.get_logger('pneumrac').warning(
                'rclpy has no EventsExecutor: using the SingleThreadedExecutor, which '
                'cannot hold 1 kHz')
            return SingleThreadedExecutor(context=context)
        return EventsExecutor(context=context)
    if kind == 'single':
        return SingleThreadedExecutor(context=context)
    raise ValueError(f"executor must be 'events' or 'single', got {kind!r}")


@contextlib.contextmanager
def _stop_on_signals(stop, executor):
    """SIGINT and SIGTERM set ``stop`` and wake the executor; a second one acts at once."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        stop.set()
        executor.wake()
        # A second Ctrl-C (or `kill`) while shutting down is not ignored.
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def run(node_factory, args=None, executor='events'):
    """Initialise rclpy, build the node(s), spin until Ctrl-C/SIGTERM, shut down safely.

    ``node_factory()`` returns one node or a list of nodes (all spun by one
    executor); ``args`` are the process arguments (default ``sys.argv``; ROS's
    ``--ros-args`` are read by rclpy, the rest are the node's: see
    :func:`user_args`). ``executor`` is ``'events'`` (rclpy's EventsExecutor, the
    only one of this rclpy that holds 1 kHz) or ``'single'``.

    On SIGINT, SIGTERM or :func:`request_stop`, spinning ends while the context is
    still valid, so each node's optional ``on_shutdown()`` can still publish (a
    safe valve command, say; ``publisher.wait_for_all_acked()`` makes sure it left);
    then every node is destroyed and rclpy shut down. An external
    ``rclpy.shutdown()`` also ends the run (then ``on_shutdown`` cannot publish).

    Returns the exit code: 0, or 1 when the node could not be built from its
    parameters (logged, no traceback).
    """
    # rclpy's own signal handlers would shut the context down before on_shutdown()
    # runs; ours only ask the loop to stop.
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    context = rclpy.get_default_context()
    stop = threading.Event()
    _active.append(stop)
    status = 0
    nodes = []
    ex = None
    try:
        ex = _make_executor(executor, context)
        with _stop_on_signals(stop, ex):
            try:
                built = node_factory()
                nodes = list(built) if isinstance(built, (list, tuple)) else [built]
                for node in nodes:
                    ex.add_node(node)
                # EventsExecutor.spin() of rclpy 7.1.6 busy-waits a whole core and does
                # not return on shutdown or signals: spin in bounded steps instead.
                while not stop.is_set() and context.ok():
                    ex.spin_once(timeout_sec=SPIN_TIMEOUT_S)
            except (KeyboardInterrupt, ExternalShutdownException):
                pass
            except PneumracError as exc:
                rclpy.logging.get_logger('pneumrac').fatal(str(exc))
                status = 1
            finally:
                # Run in reverse of registration, each even if an earlier one raised:
                # the nodes' on_shutdown() hooks in order, the executor, the nodes, rclpy.
                with contextlib.ExitStack() as cleanup:
                    cleanup.callback(rclpy.try_shutdown)
                    for node in nodes:
                        cleanup.callback(node.destroy_node)
                    cleanup.callback(ex.shutdown)
                    # the executor lets go of each node's entities before they are
                    # destroyed (seen once: an abort in destroy_node after shutdown)
                    for node in nodes:
                        cleanup.callback(ex.remove_node, node)
                    for node in reversed(nodes):
                        hook = getattr(node, 'on_shutdown', None)
                        if callable(hook):
                            cleanup.callback(hook)
    finally:
        _active.remove(stop)
        rclpy.try_shutdown()
    return status
