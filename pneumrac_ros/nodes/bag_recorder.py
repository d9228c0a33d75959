"""bag_recorder: record the loop's topics to a rosbag2 bag (the project's ``ros2 bag record``).

    ros2 run pneumrac_ros bag_recorder --ros-args -p path:=runs/step1 [-p storage:=sqlite3]

Records every topic of the contract and ``/parameter_events`` (or the list in
``topics``) as the serialised bytes that came, to an MCAP (or sqlite3) rosbag2 bag
that ``ros2 bag`` reads, split by ``max_bag_duration`` / ``max_bag_size``, with one
``metadata.yaml``. Every ``flush_period_s`` the buffered messages go to the file, so
a SIGKILL loses at most that much (``pneumrac bag repair`` rebuilds the rest);
Ctrl-C and SIGTERM close it cleanly. In lockstep the plant's topics are subscribed
last, once the loop's other topics have publishers, so a plant that waits for the
recorder starts when it hears the whole loop; in realtime everything at once.
docs/recording.md has the details (QoS, start-up, storage, what it needs of rosbags).
"""

import datetime
import importlib
import json
import math
import shutil
import sqlite3
import struct
import sys
import time
from pathlib import Path

from rclpy.clock import Clock, ClockType
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_parameter_events)

from .. import bags
from .. import contract as c
from ..bags import BagError, SplitBag
from ..core.errors import ParameterError
from . import runtime
from .params import declare_from_schema

NODE = 'bag_recorder'
PARAMETER_EVENTS = '/parameter_events'
#: What is recorded when ``topics`` is empty: the contract (relative names, so a recorder
#: in the loop's namespace follows it) and the global parameter events.
DEFAULT_TOPICS = tuple(c.relative(t) for t in c.TOPICS) + (PARAMETER_EVENTS,)
#: Types known without asking the graph.
KNOWN_TYPES = {PARAMETER_EVENTS: bags.PARAMETER_EVENT,
               '/clock': 'rosgraph_msgs/msg/Clock',
               '/rosout': 'rcl_interfaces/msg/Log',
               **{t: bags.FLOAT64_MULTI_ARRAY for t in c.TOPICS}}
#: Messages taken per subscription when the recorder stops (what was queued, not more).
DRAIN_LIMIT = 1_000_000
DISCOVERY_PERIOD_S = 1.0
#: Published by the plant (or the hardware bridge): subscribed last (``wait_for_loop_s``).
PLANT_TOPICS = (c.STATE, c.PLANT_TRUTH)
#: Published by the loop's other nodes, which are up before a lockstep plant's first step.
LOOP_TOPICS = tuple(t for t in c.TOPICS if t not in PLANT_TOPICS)
LOOP_CHECK_S = 0.05
#: s after every loop topic has a matched publisher before the plant's topics are
#: subscribed: the publishers' writers match this recorder's readers on their own discovery.
LOOP_GRACE_S = 0.3


def parse_topics(text):
    """The topic names of a comma-separated list (empty entries dropped, order kept)."""
    names = [t.strip() for t in str(text).split(',')]
    return list(dict.fromkeys(t for t in names if t))


def bag_topic(name):
    """The name a topic is written under: ``pneumrac/state`` -> ``/pneumrac/state``."""
    return name if name.startswith('/') else '/' + name


def default_path(now=None):
    """``pneumrac_YYYY_MM_DD-HH_MM_SS`` (local time), like ``ros2 bag record``'s default."""
    now = now or datetime.datetime.now()
    return now.strftime('pneumrac_%Y_%m_%d-%H_%M_%S')


def message_class(msgtype):
    """The rclpy message class of ``'pkg/msg/Name'``, or None if it cannot be imported."""
    try:
        package, kind, name = msgtype.split('/')
        return getattr(importlib.import_module(f'{package}.{kind}'), name)
    except (ValueError, ImportError, AttributeError):
        return None


# ----------------------------------------------------------------------------- the node

def _check(proposed, changes):
    for name in parse_topics(proposed['topics']):
        if name.startswith('~') or '{' in name:
            raise ParameterError('topics', f'{name!r}: give plain topic names (no ~ or '
                                 'substitutions)')


def _steady():
    return Clock(clock_type=ClockType.STEADY_TIME)


class BagRecorder(Node):
    """The recorder node. ``received``: messages received per bag topic (also when stopped)."""

    def __init__(self, **node_kwargs):
        super().__init__(NODE, **node_kwargs)
        self.closed = True           # until the bag is open
        self.bag = None
        try:
            self._build()
        except BaseException:
            # a recorder that cannot start leaves nothing behind: no node, no bag folder
            if self.bag is not None and self.bag.is_open:
                self.bag.abort()
                shutil.rmtree(self.path, ignore_errors=True)
            Node.destroy_node(self)
            raise

    def _build(self):
        self.params = p = declare_from_schema(self, NODE, check=_check)
        self.path = Path(p['path'] or default_path())
        names = parse_topics(p['topics']) or list(DEFAULT_TOPICS)
        bag = SplitBag(self.path, p['storage'], p['version'], p['max_bag_duration'],
                       p['max_bag_size'])
        bag.open()
        self.bag = bag
        self.received = {}
        self.last_t = {}
        self.write_errors = 0
        self.closed = False
        self.subs = {}               # bag topic -> subscription
        self.pending = {}            # bag topic -> name to subscribe, type not known yet
        self._clock = self.get_clock()
        recorded = {bag_topic(name) for name in names}
        # Realtime: every topic at once (the plant, waiting for its state subscribers, starts
        # the run only when this recorder is one of them, so the bag holds it from its first
        # sample). Lockstep: the plant's topics last (module docstring).
        hold = (p['mode'] == 'lockstep' and p['wait_for_loop_s'] > 0.0
                and not recorded.isdisjoint(LOOP_TOPICS))
        self.deferred = {}           # bag topic -> name: the plant's, subscribed last
        for name in names:
            topic = bag_topic(name)
            if topic in self.received:
                continue                # 'pneumrac/state' and '/pneumrac/state': once
            self.received[topic] = 0
            msgtype = KNOWN_TYPES.get(topic)
            if msgtype is None:
                self.pending[topic] = name
            elif hold and topic in PLANT_TOPICS:
                self.deferred[topic] = name
            else:
                self._subscribe(topic, name, msgtype)
        self._loop_wait = None
        self._matched_at = None      # when every loop topic first had a matched publisher
        if self.deferred:
            self._loop_t0 = time.monotonic()
            self._loop_wait = self.create_timer(LOOP_CHECK_S, self._check_loop, clock=_steady())
        self.create_timer(p['flush_period_s'], self.flush, clock=_steady())
        self._discovery = None
        if self.pending:
            self._discovery = self.create_timer(DISCOVERY_PERIOD_S, self._discover, clock=_steady())
            self._discover()
        log = self.get_logger()
        if not self.bag.flush_supported:
            log.warning('this rosbags version offers no way to flush its storage writer: the bag '
                        'is safe only once closed (a SIGKILL loses the open chunk)')
        waiting = f'; waiting for the type of {", ".join(self.pending)}' if self.pending else ''
        if self.deferred:
            waiting += (f'; {", ".join(self.deferred)} once the loop\'s other topics have '
                        f"publishers (at most wait_for_loop_s = {p['wait_for_loop_s']:g} s)")
        log.info(f"recording {len(self.subs)} topics to {self.path} ({p['storage']}, flush every "
                 f"{p['flush_period_s']:g} s){waiting}")

    # ------------------------------------------------------------------ subscriptions
    def _qos(self, topic, name):
        """Subscription QoS and offered QoS for the bag of a topic."""
        if topic == PARAMETER_EVENTS:
            return qos_profile_parameter_events, bags.PARAMETER_EVENTS_QOS
        reliable, latched, depth = True, False, 10
        if topic not in c.FIELDS:
            infos = self.get_publishers_info_by_topic(self.resolve_topic_name(name))
            if infos:
                reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE
                               for i in infos)
                latched = all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                              for i in infos)
                depth = max(int(i.qos_profile.depth) for i in infos) or 10
        sub_qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=self.params['qos_depth'],
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
        return sub_qos, bags.qos_profile(depth, reliable, latched)

    def _subscribe(self, topic, name, msgtype):
        cls = message_class(msgtype)
        if cls is None or msgtype not in bags.typestore().types:
            self.get_logger().error(f'{topic}: type {msgtype} is not available here (rclpy '
                                    'message package or Jazzy typestore): not recorded')
            return
        sub_qos, offered = self._qos(topic, name)
        self.bag.add_topic(topic, msgtype, offered)
        self.subs[topic] = self.create_subscription(cls, name, self._callback(topic), sub_qos,
                                                    raw=True)

    def _callback(self, topic):
        received = self.received
        clock = self._clock
        bag = self.bag
        # element 0 (the sample time) of a contract message is the first of the n doubles
        # that end its CDR bytes: kept per topic for latest() (the bring-up ends on it)
        n = len(c.FIELDS.get(topic, ()))
        last_t = self.last_t
        unpack = struct.Struct('<d').unpack_from

        def on_message(data):
            if not bag.is_open:
                return                  # closed (in process, the node may still be spun)
            received[topic] += 1
            if n and len(data) >= 8 * n:
                last_t[topic] = unpack(data, len(data) - 8 * n)[0]
            try:
                bag.write(topic, data, clock.now().nanoseconds)
            except (BagError, OSError, sqlite3.Error) as exc:
                self._write_failed(topic, exc)
        return on_message

    def latest(self, topic):
        """Sample time of the last message of contract ``topic`` received (-inf: none yet)."""
        return self.last_t.get(topic, -math.inf)

    def _write_failed(self, topic, exc):
        self.write_errors += 1
        self.get_logger().error(f'{topic}: message not written ({self.write_errors} so far): '
                                f'{bags.one_line(exc)}', throttle_duration_sec=1.0)

    def _discover(self):
        if not self.pending:
            return
        graph = dict(self.get_topic_names_and_types())
        for topic, name in list(self.pending.items()):
            types = graph.get(self.resolve_topic_name(name))
            if not types:
                continue
            del self.pending[topic]
            if len(types) > 1:
                self.get_logger().warning(f'{topic} has several types ({", ".join(types)}): '
                                          f'recording {types[0]}')
            self._subscribe(topic, name, types[0])
            self.get_logger().info(f'{topic}: recording {types[0]}')
        if not self.pending and self._discovery is not None:
            self._discovery.cancel()

    def _check_loop(self):
        """Subscribe to the plant's topics once the recorder hears the rest of the loop.

        A lockstep plant starts when its state has ``state_subscribers`` matched
        subscriptions; a recorder whose state subscription is one of them, and comes
        only after its subscriptions to the controllers' topics have matched their
        publishers, cannot miss a controller's first samples (discovery between two
        processes can take a second or more on a busy machine, and the loop's
        publishers keep no history for a late reader).
        """
        unmatched = [t for t in LOOP_TOPICS if t in self.subs
                     and self.subs[t].get_publisher_count() == 0]
        now = time.monotonic()
        waited = now - self._loop_t0
        if unmatched and waited < self.params['wait_for_loop_s']:
            return
        if not unmatched:
            # A subscription counts a publisher once it has matched the publisher's writer;
            # the writer matches this reader when it discovers it in turn, a moment later,
            # and sends it nothing before (CI: a bag without the first 74 valve commands
            # the test's listener heard). LOOP_GRACE_S for the writers to catch up.
            if self._matched_at is None:
                self._matched_at = now
            if now - self._matched_at < LOOP_GRACE_S:
                return
        self._loop_wait.cancel()
        log = self.get_logger()
        if unmatched:
            log.warning(f'no publisher on {", ".join(unmatched)} after {waited:.1f} s '
                        f'(wait_for_loop_s): recording {", ".join(self.deferred)} anyway')
        else:
            log.info(f'the loop\'s topics have publishers ({waited:.2f} s): recording '
                     f'{", ".join(self.deferred)} too')
        for topic, name in self.deferred.items():
            self._subscribe(topic, name, KNOWN_TYPES[topic])
        self.deferred = {}

    # ------------------------------------------------------------------ flushing, closing
    def flush(self):
        if self.closed:
            return
        try:
            self.bag.flush()
        except (OSError, ValueError, sqlite3.Error) as exc:
            self.get_logger().error(f'{self.path}: flush failed: {bags.one_line(exc)}',
                                    throttle_duration_sec=5.0)

    def _drain(self):
        """Write what the middleware still holds for the subscriptions (taken, not spun)."""
        for topic, sub in self.subs.items():
            on_message = self._callback(topic)
            for _ in range(DRAIN_LIMIT):
                try:
                    with sub.handle:
                        taken = sub.handle.take_message(sub.msg_type, sub.raw)
                except (_rclpy.InvalidHandle, _rclpy.RCLError, RuntimeError):
                    break           # the handle is gone already (external shutdown)
                if taken is None:
                    break
                on_message(taken[0])

    def close(self):
        """Take what is still queued, close the bag, log the counts (once; returns the counts)."""
        if self.closed:
            return dict(self.received)
        self.closed = True
        self._drain()
        log = self.get_logger()
        try:
            self.bag.close()
        except (BagError, OSError) as exc:
            log.error(f'{self.path}: {bags.one_line(exc)}')
        written = sum(self.bag.counts.values())
        extra = f', {self.write_errors} write errors' if self.write_errors else ''
        log.info(f'closed {self.path}: {written} messages in {len(self.bag.files)} storage '
                 f'file(s){extra}; counts {json.dumps(self.received, sort_keys=True)}')
        return dict(self.received)

    def on_shutdown(self):       # called by runtime.run on Ctrl-C, SIGTERM, external shutdown
        self.close()

    def destroy_node(self):
        self.close()
        return super().destroy_node()


def make_recorder(context, path, storage='mcap', topics=None, parameter_overrides=(),
                  **node_kwargs):
    """A :class:`BagRecorder` in ``context`` recording to the new bag ``path`` (for bring-up).

    ``topics``: names to record (default: the contract and /parameter_events).
    Add it to the executor with the loop's nodes (the plant must wait for one more
    state subscriber); ``destroy_node()`` (or ``close()``) finishes the bag and
    returns/logs the counts. Raises BagError if ``path`` exists.
    """
    overrides = [Parameter('path', value=str(path)), Parameter('storage', value=str(storage))]
    if topics:
        overrides.append(Parameter('topics', value=','.join(topics)))
    return BagRecorder(context=context, parameter_overrides=overrides + list(parameter_overrides),
                       **node_kwargs)


def main(args=None):
    return runtime.run(BagRecorder, args)


if __name__ == '__main__':
    sys.exit(main())
