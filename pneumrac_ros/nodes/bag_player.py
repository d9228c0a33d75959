"""bag_player: republish a rosbag2 bag with its original timing (the project's ``ros2 bag play``).

    ros2 run pneumrac_ros bag_player --ros-args -p bag:=runs/step1 [-p rate:=0.5]
        [-p topics:=/pneumrac/state,/pneumrac/reference] [-p clock:=sample_time]

Plays any bag rosbags reads (mcap or sqlite3, split or not, one of ``ros2 bag
record`` too) as the bytes that were recorded, at the recorded spacing divided by
``rate``, from ``start_offset``, once or in a ``loop``; contract topics go out under
their relative names (a player in a namespace feeds that namespace's loop).
``clock`` publishes ``/clock`` from the sample time or the log time; ``order:
sample_time`` plays each step's inputs before the next step's; ``lockstep_topics``
makes the replay wait for the controllers' answers, so replaying into controllers
with new gains shows what they would have commanded, deterministically.
docs/recording.md has the details.
"""

import heapq
import json
import math
import struct
import sys
import threading
import time
from pathlib import Path

from rclpy.duration import Duration
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_parameter_events)
from rosbags.interfaces import QosDurability
from rosbags.rosbag2 import Reader
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Float64MultiArray

from .. import bags, cdr
from .. import contract as c
from ..bags import BagError
from ..core.errors import ParameterError
from . import runtime
from .params import declare_from_schema
from .bag_recorder import PARAMETER_EVENTS, message_class, parse_topics

NODE = 'bag_player'
CLOCK_MODES = ('none', 'sample_time', 'log_time')
WAIT_POLL_S = 0.02
#: How late (log time) a message may have been received and still be played in its step
#: (order: sample_time); receive order across topics differs by milliseconds.
REORDER_WINDOW_S = 0.5
ACK_TIMEOUT_S = 2.0
# Everything a damaged storage file can raise inside rosbags (as pneumrac_ros.bags reads).
_READ_ERRORS = bags.READ_ERRORS


def parse_remap(text):
    """``{bag_topic: new_name}`` from ``'a:=b,c:=d'``; ParameterError on a malformed pair."""
    out = {}
    for item in parse_topics(text):
        src, sep, dst = item.partition(':=')
        src, dst = src.strip(), dst.strip()
        if not sep or not src or not dst:
            raise ParameterError('remap', f"{item!r} is not 'bag_topic:=new_name'")
        out[src if src.startswith('/') else '/' + src] = dst
    return out


def _check(proposed, changes):
    if not proposed['bag']:
        raise ParameterError('bag', 'give the bag to play (-p bag:=PATH)')
    parse_remap(proposed['remap'])


def publish_name(topic, remap):
    """The name the player publishes bag ``topic`` under (see the module doc)."""
    if topic in remap:
        return remap[topic]
    return c.relative(topic) if topic in c.FIELDS else topic


class SampleTime:
    """Element 0 (t) of a contract topic's serialised message, read straight from the bytes."""

    def __init__(self, topic):
        label = c.label(topic).encode('utf-8')
        self.label = label
        # the header (4), dimension count (4), label length (4), label and its NUL, padding
        # to 4; then size, stride, data_offset and the data length, padding to 8, the data
        end_label = 12 + len(label) + 1
        self.dim_tail = 4 + cdr.align(end_label - 4, 4)
        self.data = len(bags.float64_multi_array_prefix(c.label(topic), 1))
        self.store = bags.typestore()

    def __call__(self, raw):
        label = self.label
        if (len(raw) >= self.data + 8 and raw[0] == 0 and raw[1] == 1
                and raw[12:12 + len(label)] == label
                and struct.unpack_from('<II', raw, 4) == (1, len(label) + 1)):
            offset, n = struct.unpack_from('<II', raw, self.dim_tail + 8)
            if offset < n and self.data + 8 * n == len(raw):
                return struct.unpack_from('<d', raw, self.data + 8 * offset)[0]
        try:            # another layout or byte order: the general decoder
            msg = self.store.deserialize_cdr(bytes(raw), bags.FLOAT64_MULTI_ARRAY)
            return float(msg.data[msg.layout.data_offset])
        except (*_READ_ERRORS, IndexError):
            return None


def sample_time_order(stream, window_ns):
    """Re-order ``(conn, stamp, raw, t)`` items from log-time order to sample-time order.

    The key is (t, arrival); an item without a sample time (another message type)
    takes the largest t seen so far, so it stays where it was received. An item is
    released once the stream has moved ``window_ns`` of log time past it, so an
    item received up to that much late still goes before the ones it belongs
    before. Released log times are made non-decreasing (they pace the playback).
    """
    heap = []
    seq = 0
    t_last = -math.inf
    paced = None
    for conn, stamp, raw, t in stream:
        if t is not None and t > t_last:
            t_last = t
        heapq.heappush(heap, (t if t is not None else t_last, seq, stamp, conn, raw, t))
        seq += 1
        while heap and stamp - heap[0][2] >= window_ns:
            _, _, s, c_, r, tt = heapq.heappop(heap)
            paced = s if paced is None else max(paced, s)
            yield c_, paced, r, tt
    while heap:
        _, _, s, c_, r, tt = heapq.heappop(heap)
        paced = s if paced is None else max(paced, s)
        yield c_, paced, r, tt


def _open_reader(path):
    path = Path(path)
    if not path.exists():
        raise BagError(f'{path}: no such file or directory')
    if path.is_dir() and not (path / 'metadata.yaml').is_file():
        raise BagError(f'{path}: not a rosbag2 bag: no metadata.yaml (an interrupted recording? '
                       f'`pneumrac bag repair {path}` rebuilds it)')
    if path.is_file() and path.suffix not in ('.mcap', '.db3'):
        raise BagError(f'{path}: not a rosbag2 bag: expected a bag folder, or a .mcap or .db3 '
                       'storage file')
    try:
        reader = Reader(path)
        reader.open()
    except _READ_ERRORS as err:
        raise BagError(f'{path}: cannot open the bag: {bags.one_line(err)}') from None
    return reader


class BagPlayer(Node):
    """The player node; ``played``: messages published per bag topic; ``done``: set at the end."""

    def __init__(self, **node_kwargs):
        super().__init__(NODE, **node_kwargs)
        self._thread = None
        self._stop = threading.Event()
        try:
            self._build()
        except BaseException:
            Node.destroy_node(self)      # a player that cannot start leaves no node behind
            raise
        self._thread.start()

    def _build(self):
        self.params = p = declare_from_schema(self, NODE, check=_check)
        self.path = Path(p['bag'])
        remap = parse_remap(p['remap'])

        reader = _open_reader(self.path)
        try:
            by_topic = {}
            for conn in reader.connections:
                by_topic.setdefault(conn.topic, []).append(conn)
            start_ns = reader.start_time if reader.message_count else 0
            end_ns = reader.end_time if reader.message_count else 0
        finally:
            reader.close()
        wanted = parse_topics(p['topics'])
        if wanted:
            wanted = [t if t.startswith('/') else '/' + t for t in wanted]
            missing = [t for t in wanted if t not in by_topic]
            if missing:
                raise BagError(f'{self.path}: topics not in the bag: {", ".join(missing)} '
                               f'(it has: {", ".join(sorted(by_topic)) or "no topics"})')
        else:
            wanted = [t for t in by_topic if t != PARAMETER_EVENTS]
        if not wanted:
            raise BagError(f'{self.path}: no topic to play (the bag has: '
                           f'{", ".join(sorted(by_topic)) or "no topics"})')

        self.pubs = {}               # bag topic -> rclpy publisher
        self.conns = []              # rosbags connections to read
        self.sample_time = {}        # contract topic -> SampleTime (for clock: sample_time)
        log = self.get_logger()
        for topic in wanted:
            msgtype = by_topic[topic][0].msgtype
            cls = message_class(msgtype)
            if cls is None:
                log.warning(f'{topic}: message type {msgtype} is not installed here: not played')
                continue
            self.pubs[topic] = self.create_publisher(cls, publish_name(topic, remap),
                                                     self._qos(topic, by_topic[topic][0]))
            self.conns += by_topic[topic]
            if topic in c.FIELDS and msgtype == bags.FLOAT64_MULTI_ARRAY:
                self.sample_time[topic] = SampleTime(topic)
        if not self.pubs:
            raise BagError(f'{self.path}: none of the selected topics can be published here')
        self.clock_mode = p['clock']
        self.pub_clock = (self.create_publisher(ClockMsg, '/clock', 10)
                          if self.clock_mode != 'none' else None)
        self.clock_msg = ClockMsg()
        self.start_ns = start_ns + int(round(p['start_offset'] * 1e9))
        # lockstep replay: the latest sample time answered on each output topic
        self.answered = {}
        self.answer_timeouts = 0
        self.incomplete_steps = 0    # steps the bag does not hold every input of: not awaited
        self._answer = threading.Condition()
        echo_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=p['qos_depth'],
                              reliability=ReliabilityPolicy.RELIABLE)
        for name in parse_topics(p['lockstep_topics']):
            self.answered[name] = -math.inf
            self.create_subscription(Float64MultiArray, name, self._on_answer(name), echo_qos)
        if self.answered and not self.sample_time:
            raise BagError(f'{self.path}: lockstep_topics needs pneumrac topics to play (their '
                           'element 0 is the sample time that steps the replay)')
        self.played = dict.fromkeys(self.pubs, 0)
        self.passes = 0
        self.done = threading.Event()
        self._thread = threading.Thread(target=self._run, name='bag_player', daemon=True)
        span = max(end_ns - self.start_ns, 0) / 1e9
        log.info(f"playing {self.path}: {', '.join(self.pubs)} ({span:.3f} s of the bag from "
                 f"offset {p['start_offset']:g} s, rate {p['rate']:g}"
                 f"{', loop' if p['loop'] else ''}; clock: {self.clock_mode})")

    def _qos(self, topic, conn):
        if topic == PARAMETER_EVENTS:
            return qos_profile_parameter_events
        offered = list(getattr(conn.ext, 'offered_qos_profiles', None) or [])
        latched = bool(offered) and all(q.durability == QosDurability.TRANSIENT_LOCAL
                                        for q in offered)
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=self.params['qos_depth'],
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=(DurabilityPolicy.TRANSIENT_LOCAL if latched
                                      else DurabilityPolicy.VOLATILE))

    def _on_answer(self, name):
        answered, cond = self.answered, self._answer

        def on_msg(msg):
            data = msg.data
            offset = msg.layout.data_offset
            if len(data) > offset and data[offset] > answered[name]:
                with cond:
                    answered[name] = data[offset]
                    cond.notify_all()
        return on_msg

    def _await_answers(self, t):
        """Wait until every lockstep topic has answered sample time ``t``; False if stopped."""
        deadline = time.monotonic() + self.params['step_timeout_s']
        with self._answer:
            while not all(v >= t for v in self.answered.values()):
                left = deadline - time.monotonic()
                if self._stop.is_set():
                    return False
                if left <= 0.0:
                    self.answer_timeouts += 1
                    late = [n for n, v in self.answered.items() if v < t]
                    self.get_logger().warning(
                        f'lockstep replay: no answer for t = {t:.6f} s on {", ".join(late)} '
                        f"within step_timeout_s = {self.params['step_timeout_s']:g} s: going on "
                        f'({self.answer_timeouts} so far)', throttle_duration_sec=1.0)
                    return True
                self._answer.wait(min(left, WAIT_POLL_S))
        return True

    # ------------------------------------------------------------------ the playback thread
    def _wait_for_subscribers(self):
        need = self.params['wait_for_subscribers']
        if need <= 0:
            return True
        deadline = time.monotonic() + self.params['wait_timeout_s']
        while not self._stop.is_set():
            short = {t: p.get_subscription_count() for t, p in self.pubs.items()}
            short = {t: n for t, n in short.items() if n < need}
            if not short:
                return True
            if time.monotonic() >= deadline:
                self.get_logger().warning(
                    f'wait_timeout_s passed with fewer than {need} subscribers on '
                    + ', '.join(f'{t} ({n})' for t, n in short.items()) + ': playing anyway')
                return True
            self._stop.wait(WAIT_POLL_S)
        return False

    def _run(self):
        try:
            if self._wait_for_subscribers():
                while not self._stop.is_set():
                    self._play_once()
                    self.passes += 1
                    if not self.params['loop']:
                        break
                if not self._stop.is_set():
                    for pub in self.pubs.values():
                        pub.wait_for_all_acked(Duration(seconds=ACK_TIMEOUT_S))
        except (BagError, *_READ_ERRORS) as exc:
            self.get_logger().error(f'{self.path}: playback stopped: {bags.one_line(exc)}')
        except (_rclpy.InvalidHandle, _rclpy.RCLError) as exc:
            if not self._stop.is_set():     # not a shutdown under our feet
                self.get_logger().error(f'playback stopped: {bags.one_line(exc)}')
        finally:
            self.done.set()
            total = sum(self.played.values())
            late = (f', {self.answer_timeouts} lockstep steps timed out'
                    if self.answered else '')
            if self.incomplete_steps:
                late += (f', {self.incomplete_steps} steps with inputs missing from the bag not '
                         'awaited')
            self.get_logger().info(f'played {total} messages in {self.passes} pass(es){late}; '
                                   f'counts {json.dumps(self.played, sort_keys=True)}')
            if not self._stop.is_set():
                runtime.request_stop()    # the bag is done: end the process like ros2 bag play

    def _messages(self, reader, need_t):
        """(connection, log time, bytes, sample time or None) in log-time order."""
        sample_time = self.sample_time
        for conn, stamp, raw in reader.messages(connections=self.conns, start=self.start_ns):
            reader_t = sample_time.get(conn.topic) if need_t else None
            yield conn, stamp, raw, (reader_t(raw) if reader_t is not None else None)

    def _play_once(self):
        p = self.params
        scale = 1.0 / (p['rate'] * 1e9)
        period_ns = int(round(p['clock_period_s'] * 1e9))
        clock_ns = None
        lockstep = bool(self.answered)
        by_sample_time = lockstep or p['order'] == 'sample_time'
        need_t = by_sample_time or self.clock_mode == 'sample_time'
        step_t = None                # sample time of the step being played (lockstep)
        step_topics = set()          # the topics played at step_t
        timed_topics = set()         # every topic with a sample time played so far
        with self._answer:
            for name in self.answered:
                self.answered[name] = -math.inf
        reader = _open_reader(self.path)
        try:
            stream = self._messages(reader, need_t)
            if by_sample_time:
                stream = sample_time_order(stream, int(REORDER_WINDOW_S * 1e9))
            wall0 = bag0 = None
            for conn, stamp, raw, t in stream:
                topic = conn.topic
                if lockstep and t is not None:
                    if step_t is not None and t > step_t:
                        # a step the bag holds only part of the inputs of (the recording
                        # stopped inside it; a reference generator publishes one sample ahead)
                        # cannot be answered: not awaited
                        if step_topics >= timed_topics:
                            waited = time.monotonic()
                            if not self._await_answers(step_t):
                                return
                            if wall0 is not None:       # the schedule moves with the wait
                                wall0 += time.monotonic() - waited
                        else:
                            self.incomplete_steps += 1
                        step_topics = set()
                    step_t = t if step_t is None else max(step_t, t)
                    step_topics.add(topic)
                    timed_topics.add(topic)
                if wall0 is None:
                    wall0, bag0 = time.monotonic(), stamp
                else:
                    delay = wall0 + (stamp - bag0) * scale - time.monotonic()
                    if delay > 0.0 and self._stop.wait(delay):
                        return
                if self._stop.is_set():
                    return
                if self.pub_clock is not None:
                    t_ns = stamp
                    if self.clock_mode == 'sample_time':
                        t_ns = round(t * 1e9) if t is not None and 0.0 <= t < 9.2e9 else None
                    if t_ns is not None and (clock_ns is None or t_ns >= clock_ns + period_ns):
                        clock_ns = t_ns
                        self.clock_msg.clock.sec, self.clock_msg.clock.nanosec = divmod(
                            t_ns, 1_000_000_000)
                        self.pub_clock.publish(self.clock_msg)
                self.pubs[topic].publish(bytes(raw))
                self.played[topic] += 1
        finally:
            reader.close()

    # ------------------------------------------------------------------ stopping
    def stop(self, timeout=2.0):
        """Stop playing (idempotent); waits up to ``timeout`` s for the thread."""
        self._stop.set()
        if (self._thread is not None and self._thread.is_alive()
                and self._thread is not threading.current_thread()):
            self._thread.join(timeout)

    def on_shutdown(self):       # runtime.run: Ctrl-C, SIGTERM, the end of the bag
        self.stop()

    def destroy_node(self):
        self.stop()
        return super().destroy_node()


def main(args=None):
    return runtime.run(BagPlayer, args)


if __name__ == '__main__':
    sys.exit(main())
