"""The loop's topics inside a node: QoS, messages, input checks, publishers, the fast path.

- QoS by meaning and timing mode (:func:`input_qos`): lockstep inputs are
  reliable with a small queue (each step must arrive: the plant re-offers a state
  whose step does not come back, but a bag player replaying into controllers does
  not); realtime inputs are best-effort, keep-last 1, so a node that falls behind
  acts on the newest sample and a lost one is not repaired behind the next (no
  head-of-line wait). Publishers are reliable with a deep history for passive
  subscribers (a recorder).
- :func:`make_msg`: the reusable, self-describing ``Float64MultiArray`` of a topic.
- :class:`InputCheck`: refuses malformed (label, size), non-finite and physically
  implausible input (``core.plausibility``), counts each reason, warns at most
  once a second with the count.
- :class:`Publisher` and :func:`subscribe`: a contract topic's publisher and
  subscription. Through the middleware they carry the message's CDR bytes
  (``pneumrac_ros.cdr``: a constant prefix per topic, then the values), published
  and taken raw: building and parsing message objects was a quarter of a loop
  node's own time per step across processes. With the in-process fast path of a
  composed loop
  (:class:`LocalBus`): once :func:`compose` has sealed a process's nodes, a
  message published by one of them reaches the subscriptions of the others at
  once, in the publishing call, without serialisation or the middleware, and
  still goes to the middleware for everyone outside; their middleware
  subscriptions to such a topic are removed, so each message arrives exactly once.
- :class:`CallSoon`: run a function from the executor soon (a task of the executor),
  to break a call chain or hand work over from another thread.
- :class:`JointStates`: the axis as the rest of a robot sees it (``joint_states``).
- :class:`Throttled`: a warning at most once a period per cause, with a count.
"""

import copy
import math
import struct
import time

from rclpy.clock import Clock, ClockType
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from .. import cdr, contract

__all__ = ['STATE_QOS', 'COMMAND_QOS', 'LATCHED_QOS', 'REALTIME_INPUT_QOS', 'HISTORY_DEPTH',
           'input_qos', 'make_msg', 'InputCheck', 'Publisher', 'subscribe', 'LocalBus',
           'compose', 'CallSoon', 'JointStates', 'Throttled', 'steady_clock', 'watchdog_period']

# ----------------------------------------------------------------------------- QoS

#: Measured streams (state, reference, controller states): reliable, so a lockstep run
#: never loses the sample of a step and a recorder gets every sample; depth 10 absorbs a
#: short scheduling gap (io.Publisher raises a publisher's history to HISTORY_DEPTH).
#: Reliable readers cost something: Fast DDS arms a timer per reliable reader and sample
#: and wakes its event thread for it; best-effort lockstep inputs made lockstep across
#: four processes 2234-2386 steps/s against 1915-2103 (benchmarks/ros_loop.py --only
#: lockstep4, three runs each), but a bag player's lockstep replay does not re-offer, so a
#: message lost on its way would be a lost step: the inputs stay reliable.
STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)

#: Commands (force, valve), lockstep: reliable, as a lost command is a lost control step.
COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)

#: The loop's inputs in realtime timing: the newest sample only, never a repair of an old
#: one (a controller that fell behind skips to now instead of working off a backlog; a
#: reliable reader would hold the later samples until a lost one is resent).
REALTIME_INPUT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                                reliability=ReliabilityPolicy.BEST_EFFORT,
                                durability=DurabilityPolicy.VOLATILE)

#: Configuration and status that a late joiner must still get: the last one, latched.
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)

#: History of the loop's publishers. The loop itself never has more than one sample
#: of a topic in flight, but a passive subscriber (a recorder, a test's collector)
#: that stalls for a moment (a GC pause, a descheduled process) needs what it missed
#: retransmitted from the writer's history: with depth 10 a test collector on this
#: 2-core machine now and then lost a run of 50-80 samples at ~1000 steps/s; with
#: 1000 (1 s at 1 kHz, ~100 kB) it has not in any run so far. (Reliable, keep-last:
#: a slow reader never blocks the loop; a best-effort reader matches it too.)
HISTORY_DEPTH = 1000


def input_qos(realtime, command=False):
    """QoS of a loop input in the given timing mode (module docstring)."""
    if realtime:
        return REALTIME_INPUT_QOS
    return COMMAND_QOS if command else STATE_QOS


def steady_clock():
    """The clock of every wall-time timer of the nodes (watchdogs, timeouts, realtime)."""
    return Clock(clock_type=ClockType.STEADY_TIME)


def watchdog_period(watchdog_s):
    """Check period of a wall-time watchdog: a quarter of it, within 5-50 ms."""
    return min(max(0.25 * watchdog_s, 0.005), 0.05)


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


class Throttled:
    """Warnings on ``logger`` at most once per ``period_s`` for each cause, each line
    saying how many of that cause were held back since the previous one."""

    def __init__(self, logger, period_s=1.0):
        self.logger = logger
        self.period_s = float(period_s)
        self._last = {}
        self._held = {}

    def warning(self, cause, text, level='warning'):
        """Log ``text`` for ``cause`` unless one was logged less than a period ago."""
        if self.logger is None:
            return
        now = time.monotonic()
        if now - self._last.get(cause, -math.inf) < self.period_s:
            self._held[cause] = self._held.get(cause, 0) + 1
            return
        held = self._held.pop(cause, 0)
        more = f' ({held} more like it since the last report)' if held else ''
        self._last[cause] = now
        getattr(self.logger, level)(text + more)

    def error(self, cause, text):
        self.warning(cause, text, level='error')


class InputCheck:
    """Validate incoming messages of one contract topic.

    ``check(msg)`` returns the message's values as a tuple of floats, or ``None``
    when the message is dropped: its ``layout.dim[0].label`` differs from the
    contract's, it has the wrong number of elements, an element is NaN or
    infinite, or a value lies outside ``limits`` (one ``(lo, hi)`` per field,
    inclusive; ``core.plausibility``). Drops are counted per reason in ``drops``
    (``label``, ``size``, ``non_finite``, ``implausible``) and reported on ``logger``
    as a warning naming the topic and the reason, at most once per ``throttle_s``
    per topic with the count held back.
    """

    REASONS = ('label', 'size', 'non_finite', 'implausible')

    def __init__(self, topic, logger=None, throttle_s=1.0, limits=None):
        self.topic = topic
        self.fields = contract.FIELDS[topic]
        self.label = contract.label(topic)
        self.size = len(self.fields)
        # raw CDR bytes (a middleware subscription of io.subscribe): those of a contract
        # publisher are this prefix and the values; anything else is deserialised
        self._prefix = cdr.float64_multi_array_prefix(self.label, self.size)
        self._raw_size = len(self._prefix) + 8 * self.size
        self._unpack = struct.Struct(f'<{self.size}d').unpack_from
        self.limits = tuple(limits) if limits is not None else None
        self.accepted = 0
        self.drops = dict.fromkeys(self.REASONS, 0)
        self.log = Throttled(logger, throttle_s)

    @property
    def dropped(self):
        """Total number of dropped messages."""
        return sum(self.drops.values())

    def __call__(self, msg):
        if isinstance(msg, bytes):
            prefix = self._prefix
            if len(msg) == self._raw_size and msg.startswith(prefix):
                values = self._unpack(msg, len(prefix))
                return self._checked(values)
            try:
                msg = deserialize_message(msg, Float64MultiArray)
            except Exception as exc:     # noqa: BLE001 - whatever the bytes, a drop, never a crash
                return self._drop('size', f'{len(msg)} bytes that are no Float64MultiArray ({exc})')
        dims = msg.layout.dim
        if not dims or dims[0].label != self.label:
            got = dims[0].label if dims else '(no layout)'
            return self._drop('label', f"label '{got}', expected '{self.label}'")
        data = msg.data
        if len(data) != self.size:
            return self._drop('size', f'{len(data)} elements, expected {self.size}')
        return self._checked(tuple(data))

    def _checked(self, values):
        if not all(map(math.isfinite, values)):
            bad = [f for f, v in zip(self.fields, values) if not math.isfinite(v)]
            return self._drop('non_finite', f"non-finite {', '.join(bad)}")
        limits = self.limits
        if limits is not None:
            for i, v in enumerate(values):
                lo, hi = limits[i]
                if not lo <= v <= hi:
                    return self._drop('implausible', f'{self.fields[i]} = {v:g} outside the '
                                      f'plausible {lo:g} .. {hi:g}')
        self.accepted += 1
        return values

    values = __call__

    def _drop(self, reason, detail):
        self.drops[reason] += 1
        counts = ', '.join(f'{r} {n}' for r, n in self.drops.items() if n)
        # one cause per topic: a burst of every kind of junk is one line a second
        self.log.warning(self.topic, f'{self.topic}: dropped a message: {detail}; dropped so far: {counts}')
        return None


# ----------------------------------------------------------------------------- the fast path

class LocalBus:
    """In-process delivery between the nodes of one composed process (one per context).

    Every :class:`Publisher` and :func:`subscribe` of the process registers here under
    its resolved topic name. :meth:`seal` (called by :func:`compose`, once the
    process's nodes are built) routes each topic that has a publisher here to the
    subscriptions here, in the order they were made, and removes those
    subscriptions' middleware side. Until then, and in a process that never seals
    (a node of its own), everything goes through the middleware as usual.
    """

    @classmethod
    def of(cls, context):
        """The bus of ``context`` (made on first use; it lives as long as the context)."""
        bus = getattr(context, '_pneumrac_local_bus', None)
        if bus is None:
            bus = cls(context)
            context._pneumrac_local_bus = bus
        return bus

    def __init__(self, context):
        self.context = context
        self.publishers = {}       # topic -> [Publisher]
        self.subscriptions = {}    # topic -> [(node, callback, subscription)]
        self.sealed = False
        self.depth = 0             # how deep in a chain of in-process deliveries we are
        self.held = []             # middleware publications held until the chain ends

    def add_publisher(self, topic, publisher):
        self.publishers.setdefault(topic, []).append(publisher)
        if self.sealed:
            self._route(topic)

    def add_subscription(self, topic, node, callback, subscription):
        self.subscriptions.setdefault(topic, []).append((node, callback, subscription))

    def local_subscribers(self, topic):
        """How many subscriptions of this process the topic reaches through the bus."""
        return len(self.subscriptions.get(topic, ())) if self.sealed and topic in self.publishers else 0

    def seal(self):
        self.sealed = True
        for topic in self.publishers:
            self._route(topic)

    def _route(self, topic):
        subs = self.subscriptions.get(topic, [])
        callbacks = tuple(cb for _, cb, _ in subs)
        for node, _, sub in subs:
            if sub is not None:
                node.destroy_subscription(sub)
        self.subscriptions[topic] = [(node, cb, None) for node, cb, _ in subs]
        for pub in self.publishers[topic]:
            pub.local = callbacks


def compose(nodes):
    """Seal the fast path of ``nodes`` (all of one context): see :class:`LocalBus`."""
    contexts = {id(n.context): n.context for n in nodes}
    for context in contexts.values():
        LocalBus.of(context).seal()


class Publisher:
    """A contract topic's publisher with its reused message: ``publish(values)``.

    In a composed process the subscribers of the process get the message first, in
    the same call (the shortest path from a sample to the valve), then the
    middleware does. ``subscriber_count()`` counts both.
    """

    def __init__(self, node, topic, qos):
        if qos.history == HistoryPolicy.KEEP_LAST and qos.depth < HISTORY_DEPTH:
            qos = copy.copy(qos)
            qos.depth = HISTORY_DEPTH
        name = contract.relative(topic)
        self.pub = node.create_publisher(Float64MultiArray, name, qos)
        self.msg = make_msg(topic)
        size = len(contract.FIELDS[topic])
        self._prefix = cdr.float64_multi_array_prefix(contract.label(topic), size)
        self._pack = struct.Struct(f'<{size}d').pack
        self.local = ()
        self.topic = node.resolve_topic_name(name)
        self.bus = LocalBus.of(node.context)
        self.bus.add_publisher(self.topic, self)

    def publish(self, values, local=True):
        """Publish ``values``; ``local=False`` skips the in-process subscribers (a sample the
        loop has already been given a newer one of, published for the record only).

        Inside a chain of in-process deliveries the middleware's copy waits until the chain
        ends, so a sample reaches the valve command before anything goes to the middleware.
        """
        bus = self.bus
        raw = self._prefix + self._pack(*values)
        if local and self.local:
            msg = self.msg
            msg.data = values
            bus.depth += 1
            try:
                for deliver in self.local:
                    deliver(msg)
            finally:
                bus.depth -= 1
        if bus.depth:
            bus.held.append((self.pub, raw))
            return
        if bus.held:
            held, bus.held = bus.held, []
            for pub, r in held:
                pub.publish(r)
        self.pub.publish(raw)

    def subscriber_count(self):
        """Matched middleware subscriptions plus the in-process ones of the fast path."""
        return self.pub.get_subscription_count() + self.bus.local_subscribers(self.topic)


def subscribe(node, topic, callback, qos):
    """Subscribe ``callback`` to contract ``topic`` (relative name), through the middleware
    and, in a composed process, the fast path (:class:`LocalBus`)."""
    name = contract.relative(topic)
    # raw: the callback gets the CDR bytes, which its io.InputCheck reads (the module docstring)
    sub = node.create_subscription(Float64MultiArray, name, callback, qos, raw=True)
    LocalBus.of(node.context).add_subscription(node.resolve_topic_name(name), node, callback, sub)
    return sub


class CallSoon:
    """Call ``fn()`` from the executor as soon as it can: a task of the node's executor.

    ``trigger()`` may be called from a callback (to end a call chain before the next
    step starts a new one) or from another thread (a hand-over to the executor);
    several triggers before the call make one call.

    Not a one-shot timer re-armed by each trigger, as it was: rclpy's EventsExecutor
    queues a timer update on every reset and a dispatch on every update that finds the
    timer due, and a timer re-armed from its own callback kept more and more of them in
    the queue, ahead of everything else: a composed lockstep loop, which triggers one
    step from the last, answered parameter services after 0.2, then 2.5, then 4.7 s,
    then not within 5 s (so ``ros2 param set`` on it hung). A task is one queue entry.
    An exception of ``fn`` is raised from a timer's callback instead of the task: rclpy
    7.1's EventsExecutor ends the process with a segmentation fault on an exception in
    a task, where one in a callback comes out of ``spin_once`` as usual.
    """

    def __init__(self, node, fn):
        self.fn = fn
        self.node = node
        self.pending = False
        self._error = None
        # raises fn's exception; calls fn if triggered before the node has an executor
        self._timer = node.create_timer(1e-6, self._on_timer, clock=steady_clock(), autostart=False)

    def trigger(self):
        if self.pending:
            return
        self.pending = True
        executor = self.node.executor
        if executor is None:
            self._timer.reset()
        else:
            executor.create_task(self._fire)

    def _fire(self):
        self.pending = False      # first: a trigger from now on is a new call
        try:
            self.fn()
        except BaseException as exc:   # noqa: BLE001 -- raised from _on_timer (docstring)
            self._error = exc
            self._timer.reset()

    def _on_timer(self):
        self._timer.cancel()
        error, self._error = self._error, None
        if error is not None:
            raise error
        if self.pending:
            self._fire()


class JointStates:
    """``joint_states`` (sensor_msgs/JointState) of the axis, for robot_state_publisher and RViz.

    ``sample(state)`` with each state (t, x, xdot, xddot, pa, pb) publishes every
    ``sample_rate_hz / rate_hz``-th one (none when ``rate_hz`` is 0): position x (m),
    velocity x' (m/s), effort the actuation force of Eq. 5 from the measured pressures
    (N), stamped with the node's clock (the wall, or /clock with use_sim_time).
    """

    def __init__(self, node, name, rate_hz, sample_rate_hz, area_a, area_b, atmospheric_pressure):
        self.node = node
        self.every = max(1, int(round(sample_rate_hz / rate_hz))) if rate_hz > 0.0 else 0
        self.aa, self.ab, self.patm = area_a, area_b, atmospheric_pressure
        self.pub = node.create_publisher(JointState, 'joint_states', 10) if self.every else None
        self.msg = JointState(name=[name])
        self.count = 0

    def sample(self, state):
        if not self.every:
            return
        self.count += 1
        if self.count % self.every:
            return
        _t, x, xdot, _xddot, pa, pb = state
        msg = self.msg
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.position = [x]
        msg.velocity = [xdot]
        msg.effort = [pa * self.aa - pb * self.ab - self.patm * (self.aa - self.ab)]
        self.pub.publish(msg)
