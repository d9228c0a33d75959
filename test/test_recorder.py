"""bag_recorder: every message of a lockstep run in the bag, readable by two libraries, and
what a SIGKILL leaves is recovered by ``pneumrac bag repair``.

One lockstep run of step_60mm (the four nodes as separate processes) is recorded by
three recorder processes at once, next to a listener node in the test process that
notes every message and its receive time:

- ``full``: MCAP, split every second, stopped with SIGINT at the end. Its bag must
  hold exactly what the listener received, topic by topic (and the counts it logs),
  open with rosbags (``pneumrac_ros.bags``) and, file by file, with the independent
  ``mcap`` + ``mcap_ros2`` reader and decoder, layout labels intact; a live parameter
  change made mid-run must be in it as a ``/parameter_events`` message.
- ``killed_mcap`` and ``killed_sqlite3``: SIGKILLed mid-run. ``pneumrac bag repair``
  must make a bag that opens and holds every message the listener had received more
  than one second before the kill.

The plant is started last and waits for the observers' subscriptions as well as the
loop's (as ``pneumrac bringup`` does in one process), so none of them misses the first
states. Smaller tests: SIGTERM closes a bag, the in-process hook for bring-up
(``make_recorder``), an existing path refused, the split and merged metadata offline.
Every ROS test here keeps to ROS_DOMAIN_ID 200..230. The helpers at the top are shared
with test_player.py.
"""

import collections
import json
import os
import re
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from std_msgs.msg import Float64MultiArray
import yaml

from pneumrac_ros import bags
from pneumrac_ros import contract as c
from conftest import context_on, next_domain_id, use_domain
from test_nodes_lockstep import (REPO, assert_clean_exit, node_command, node_env,
                                 scenario_files, spin_until, start_node, stop_nodes)

SIM_NODES = ('reference_generator', 'mrac_controller', 'force_controller', 'plant_sim')
RUN_S = 3.0                  # sample time recorded
KILL_AT_S = 2.0              # sample time at which the killed recorders get SIGKILL
TIMEOUT_S = 60.0
SPLIT_S = 1.0                # max_bag_duration of the 'full' recorder


# ----------------------------------------------------------------------------- helpers

def next_domain():
    """A ROS_DOMAIN_ID of 200..230 (the range these tests keep to, away from conftest's
    10..200), different for each call and usually from another test process's."""
    return next_domain_id(200, 230)


@pytest.fixture
def domain(monkeypatch):
    """This test's ROS_DOMAIN_ID, also in os.environ for the processes it starts."""
    return use_domain(monkeypatch, next_domain())


@pytest.fixture
def context(domain):
    """An initialised rclpy Context on this test's domain."""
    yield from context_on(domain)


def start_tool(name, params, log_dir, extra_args=()):
    """Start bag_recorder or bag_player as a process with ``-p name:=value`` parameters."""
    if name in ('bag_recorder', 'bag_player'):
        here = os.path.join(os.path.dirname(sys.executable), name)
        cmd = [here] if os.access(here, os.X_OK) else [sys.executable, '-m',
                                                          f'pneumrac_ros.nodes.{name}']
    else:
        cmd = node_command(name)
    args = cmd + ['--ros-args']
    for key, value in params.items():
        args += ['-p', f'{key}:={value}']
    args += list(extra_args)
    out = open(os.path.join(log_dir, f'{name}-{len(os.listdir(log_dir))}.log'), 'w+')
    proc = subprocess.Popen(args, env=node_env(), cwd=REPO, stdout=out, stderr=subprocess.STDOUT)
    proc.log = out
    proc.node_name = name
    return proc


def read_log(proc):
    proc.log.flush()
    proc.log.seek(0)
    return proc.log.read()


def logged_counts(text, what='counts'):
    """The JSON counts of the recorder's (or player's) last summary line."""
    found = re.findall(what + r' (\{.*\})\s*$', text, flags=re.M)
    assert found, f'no "{what} {{...}}" line in:\n{text[-3000:]}'
    return json.loads(found[-1])


class Listener:
    """A node in its own context that keeps every message of some Float64MultiArray topics
    as received (serialised bytes, decoded afterwards: little work per message, so it keeps
    up with the loop), with its receive time (ns since the epoch, the recorder's clock)."""

    def __init__(self, topics, name='pneumrac_test_listener', depth=20000):
        import rclpy
        from rclpy.context import Context
        from rclpy.experimental import EventsExecutor
        from rclpy.node import Node
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from std_msgs.msg import Float64MultiArray

        self.context = Context()
        rclpy.init(context=self.context, domain_id=int(os.environ['ROS_DOMAIN_ID']))
        self.node = Node(name, context=self.context)
        self.executor = EventsExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.raw = {t: [] for t in topics}
        self.stamps = {t: [] for t in topics}
        self.last_t = {t: -np.inf for t in topics}
        self._decoded = {}
        self.subs = {}
        qos = QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)
        for topic in topics:
            self.subs[topic] = self.node.create_subscription(
                Float64MultiArray, topic, self._callback(topic), qos, raw=True)

    def _callback(self, topic):
        raw, stamps, last_t = self.raw[topic], self.stamps[topic], self.last_t
        unpack = struct.Struct('<d').unpack_from
        n = len(c.FIELDS.get(topic, ())) or None

        def on_msg(data):
            stamps.append(time.time_ns())
            raw.append(data)
            if n:
                last_t[topic] = unpack(data, len(data) - 8 * n)[0]
        return on_msg

    def spin_until(self, done, timeout, what):
        spin_until(self.executor, done, timeout, what)

    def spin_for(self, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.02)

    def latest(self, topic):
        """Sample time of the last message of ``topic``."""
        return self.last_t[topic]

    def publisher_count(self, topic):
        return self.subs[topic].get_publisher_count()

    def graph_has_subscriber(self, topic, node_name):
        return any(i.node_name == node_name for i in
                   self.node.get_subscriptions_info_by_topic(topic))

    def messages(self, topic):
        """The decoded messages (std_msgs Float64MultiArray), in arrival order."""
        from rclpy.serialization import deserialize_message
        from std_msgs.msg import Float64MultiArray
        cached = self._decoded.get(topic)
        if cached is None or len(cached) != len(self.raw[topic]):
            cached = [deserialize_message(d, Float64MultiArray) for d in self.raw[topic]]
            self._decoded[topic] = cached
        return cached

    def values(self, topic, before_ns=None):
        """The messages' data as tuples, optionally only those received before ``before_ns``.

        Every message must carry the contract's layout label."""
        out = []
        label = c.label(topic) if topic in c.FIELDS else None
        for msg, stamp in zip(self.messages(topic), self.stamps[topic]):
            if label is not None:
                assert msg.layout.dim and msg.layout.dim[0].label == label, topic
            if before_ns is None or stamp < before_ns:
                out.append(tuple(msg.data))
        return out

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()


def set_parameter(listener, node, name, value, timeout=10.0):
    """Set a double parameter through ``node``'s standard service (``ros2 param set``)."""
    from rcl_interfaces.msg import Parameter as ParameterMsg
    from rcl_interfaces.msg import ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    client = listener.node.create_client(SetParameters, f'/{node}/set_parameters')
    try:
        listener.spin_until(lambda: client.service_is_ready(), timeout, f'{node} parameters')
        request = SetParameters.Request(parameters=[ParameterMsg(
            name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                            double_value=float(value)))])
        future = client.call_async(request)
        listener.spin_until(future.done, timeout, f'set {node}.{name}')
        result = future.result().results[0]
        assert result.successful, result.reason
    finally:
        listener.node.destroy_client(client)


# plant_sim as its own process, waiting for ``n`` matched state subscribers (the three
# nodes of the loop and the observers), as bringup does in one process: the loop cannot
# start before every observer hears the plant, so none misses the first states.
PLANT_WAITING_FOR = """
import sys
from pneumrac_ros.nodes import io, plant_sim, runtime

def factory():
    node = plant_sim.PlantSim()
    node.required_state_subscribers = int(sys.argv[1])
    return node

sys.exit(runtime.run(factory))
"""


def start_loop(listener, log_dir, files, observers):
    """Start the four sim nodes, the plant last and waiting for ``observers`` more state
    subscribers than the loop's three."""
    procs = []
    for name in SIM_NODES[:-1]:
        procs.append(start_node(name, files, log_dir=log_dir))
        # a node publishes only once it has inputs (the plant is not up yet); its outputs
        # are heard before the next starts
        output = {'reference_generator': c.REFERENCE, 'mrac_controller': c.MRAC_STATE,
                  'force_controller': c.VALVE_CMD}[name]
        listener.spin_until(lambda: listener.publisher_count(output) > 0, TIMEOUT_S,
                            f'the topics of {name}')
    args = [sys.executable, '-c', PLANT_WAITING_FOR, str(3 + observers), '--ros-args']
    for f in files:
        args += ['--params-file', str(f)]
    args += ['-p', 'start_timeout_s:=60.0']
    out = open(os.path.join(log_dir, 'plant_sim.log'), 'w+')
    proc = subprocess.Popen(args, env=node_env(), cwd=REPO, stdout=out, stderr=subprocess.STDOUT)
    proc.log = out
    proc.node_name = 'plant_sim'
    procs.append(proc)
    return procs


def wait_for_recorders(listener, recorders):
    """Until every recorder is up and subscribed (to the controllers' topics: its state
    subscription comes once those have publishers, and the plant waits for it)."""
    listener.spin_until(
        lambda: all(listener.graph_has_subscriber(c.VALVE_CMD, r.ros_name) for r in recorders),
        TIMEOUT_S, 'the recorders')


def record_lockstep(tmp_path, run_s, recorders, during=None):
    """Record a lockstep step_60mm run of ``run_s`` s of sample time.

    ``recorders``: {key: params} of the recorder processes (each gets a node name of its
    own, ``rec_<key>``, and a bag ``tmp_path/<key>`` unless params give a path);
    ``during(listener, procs, t)`` is called while the run goes on (t: latest sample
    time). Returns (listener, {key: (path, recorder process)}, sim exits). The recorders
    still run; the caller stops them (and closes the listener).
    """
    log_dir = str(tmp_path / 'logs')
    os.makedirs(log_dir, exist_ok=True)
    listener = Listener(c.TOPICS)
    rec = {}
    sim = []
    try:
        for key, params in recorders.items():
            params = dict(params)
            params.setdefault('path', str(tmp_path / key))
            # the recorder's wait for the loop (5 s by default) counts from its own start;
            # a loaded machine (a full test run: seven processes starting on two cores) can
            # take longer to bring the loop up, and a recorder that gave up would subscribe
            # to the state, let the plant start, and match the controllers' topics mid-run
            # (seen in CI: a killed recorder's valve commands began 1.2 s into the run)
            params.setdefault('wait_for_loop_s', TIMEOUT_S)
            proc = start_tool('bag_recorder', params, log_dir, ['-r', f'__node:=rec_{key}'])
            proc.ros_name = f'rec_{key}'
            rec[key] = (Path(params['path']), proc)
        wait_for_recorders(listener, [p for _, p in rec.values()])
        sim = start_loop(listener, log_dir, scenario_files(), observers=len(rec) + 1)
        listener.spin_until(lambda: listener.latest(c.STATE) >= 0.0, TIMEOUT_S, 'state_0')
        deadline = time.monotonic() + TIMEOUT_S
        while listener.latest(c.STATE) < run_s:
            listener.spin_for(0.05)
            if during is not None:
                during(listener, rec, listener.latest(c.STATE))
            dead = [p.node_name for p in sim if p.poll() is not None]
            assert not dead, f'{dead} exited during the run'
            assert time.monotonic() < deadline, f'no {run_s} s of sample time in {TIMEOUT_S} s'
    except BaseException:
        stop_nodes(sim + [p for _, p in rec.values()])
        listener.close()
        raise
    exits = stop_nodes(sim)
    # what the controllers sent while stopping (null valve commands) lands in the bags too
    listener.spin_for(1.0)
    return listener, rec, exits


# ----------------------------------------------------------------------------- the run

@pytest.fixture(scope='module')
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp('rec')
    mp = pytest.MonkeyPatch()
    mp.setenv('ROS_DOMAIN_ID', str(next_domain()))
    killed = {}
    changed = []

    def during(listener, rec, t):
        if t >= 1.0 and not changed:
            set_parameter(listener, 'mrac_controller', 'gamma1', 123.5)
            changed.append(time.time_ns())
        if t >= KILL_AT_S and not killed:
            for key in ('killed_mcap', 'killed_sqlite3'):
                rec[key][1].send_signal(signal.SIGKILL)
            killed['ns'] = time.time_ns()

    recorders = {'full': {'max_bag_duration': SPLIT_S},
                 'killed_mcap': {},
                 'killed_sqlite3': {'storage': 'sqlite3'}}
    try:
        t0 = time.monotonic()
        listener, rec, exits = record_lockstep(tmp, RUN_S, recorders, during)
        wall = time.monotonic() - t0
        try:
            recorder_exits = stop_nodes([rec['full'][1]])
            for key in ('killed_mcap', 'killed_sqlite3'):
                rec[key][1].wait(10)
                rec[key][1].log.close()
        finally:
            listener.close()
    finally:
        mp.undo()
    assert killed and changed, 'the run ended before the kill'
    return dict(listener=listener, bags={k: v[0] for k, v in rec.items()}, exits=exits,
                recorder=recorder_exits['bag_recorder'], kill_ns=killed['ns'],
                kill_codes={k: rec[k][1].returncode for k in ('killed_mcap', 'killed_sqlite3')},
                wall=wall)


@pytest.mark.ros
@pytest.mark.slow
def test_bag_holds_every_message_received(run):
    assert_clean_exit(run['exits'])
    code, text = run['recorder']
    assert code == 0 and 'Traceback' not in text, text[-3000:]
    listener, path = run['listener'], run['bags']['full']
    logged = logged_counts(text)
    data = bags.read_bag(path)
    meta = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    files = sorted(p.name for p in path.iterdir())
    # split every second of receive time: several storage files, every one listed
    assert len(meta['relative_file_paths']) >= 2, files
    assert files == sorted(meta['relative_file_paths'] + ['metadata.yaml'])
    for topic in c.TOPICS:
        received = listener.values(topic)
        assert len(received) > 2000, f'{topic}: only {len(received)} messages in the run'
        got = data.arrays[topic]
        in_bag = collections.Counter(map(tuple, got.tolist()))
        heard = collections.Counter(received)
        lost, extra = heard - in_bag, in_bag - heard
        assert not lost and not extra, (
            f'{topic}: {len(received)} received, {len(got)} in the bag; sample times of '
            f'those missing from the bag {sorted(r[0] for r in lost.elements())[:20]}, of '
            f'those only in the bag {sorted(r[0] for r in extra.elements())[:20]}')
        assert logged[topic] == len(received), (topic, logged[topic], len(received))
        assert data.labels[topic] == c.FIELDS[topic]
    per_topic = {e['topic_metadata']['name']: e['message_count']
                 for e in meta['topics_with_message_count']}
    assert meta['message_count'] == sum(per_topic.values()) == sum(logged.values())
    # the live gain change is in the bag
    events = bags.read_messages(path, '/parameter_events')
    changes = [(e.node, p.name, p.value.double_value) for _, e in events
               for p in e.changed_parameters]
    assert ('/mrac_controller', 'gamma1', 123.5) in changes, changes
    print(f"recorded {meta['message_count']} messages in {len(files) - 1} files; "
          f"run {run['wall']:.1f} s")


@pytest.mark.ros
@pytest.mark.slow
def test_mcap_library_decodes_the_bag_with_its_labels(run):
    """The independent mcap reader + mcap_ros2 decoder, file by file, agree with rosbags."""
    mcap_reader = pytest.importorskip('mcap.reader')
    mcap_decoder = pytest.importorskip('mcap_ros2.decoder')
    path = run['bags']['full']
    rows = collections.defaultdict(list)
    events = 0
    for storage in sorted(path.glob('*.mcap')):
        with open(storage, 'rb') as f:
            reader = mcap_reader.make_reader(f, decoder_factories=[mcap_decoder.DecoderFactory()])
            summary = reader.get_summary()
            assert summary is not None and summary.statistics.message_count > 0, storage
            for schema, channel, message, msg in reader.iter_decoded_messages():
                assert channel.message_encoding == 'cdr'
                if channel.topic == '/parameter_events':
                    assert schema.name == 'rcl_interfaces/msg/ParameterEvent'
                    events += len(msg.changed_parameters) + len(msg.new_parameters)
                    continue
                assert schema.name == 'std_msgs/msg/Float64MultiArray', schema.name
                dim = msg.layout.dim
                assert len(dim) == 1 and dim[0].label == c.label(channel.topic), channel.topic
                assert dim[0].size == dim[0].stride == len(c.FIELDS[channel.topic])
                rows[channel.topic].append((message.log_time, tuple(msg.data)))
    assert events >= 1
    data = bags.read_bag(path)
    for topic in c.TOPICS:
        got = sorted(rows[topic], key=lambda r: r[0])
        np.testing.assert_array_equal(np.array([r[0] for r in got]), data.stamps[topic])
        np.testing.assert_array_equal(np.array([r[1] for r in got]), data.arrays[topic])


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize('key', ['killed_mcap', 'killed_sqlite3'])
def test_sigkill_then_repair_keeps_all_but_the_last_second(run, key, capsys):
    from pneumrac_ros.cli import main
    path = run['bags'][key]
    assert run['kill_codes'][key] == -signal.SIGKILL
    with pytest.raises(bags.BagError):
        bags.read_bag(path)                  # a killed recording does not open as it is
    assert main(['bag', 'repair', str(path)]) == 0, capsys.readouterr().err
    data = bags.read_bag(path)
    listener, kill_ns = run['listener'], run['kill_ns']
    newest = max(int(s[-1]) for s in data.stamps.values())
    lost_s = (kill_ns - newest) / 1e9
    for topic in c.TOPICS:
        got = collections.Counter(map(tuple, data.arrays[topic].tolist()))
        # What a crash may lose is the end; the start depends on when the recorder's
        # subscription matched each publisher (checked by test_bag_holds_every_message_received),
        # so compare from the first sample time the recorder holds.
        first_t = data.arrays[topic][0, 0]
        old = collections.Counter(v for v in listener.values(topic, before_ns=kill_ns - 1_000_000_000)
                                  if v[0] >= first_t)
        missing = old - got
        assert not missing, (f'{topic}: {sum(missing.values())} of {sum(old.values())} messages '
                             f'older than 1 s before the kill are not in the repaired bag: sample '
                             f'times {sorted(v[0] for v in missing.elements())[:10]}; the bag\'s '
                             f'first {data.arrays[topic][:5, 0].tolist()}')
        # and nothing in the bag that was not sent
        assert not got - collections.Counter(listener.values(topic)), topic
        assert data.labels[topic] == c.FIELDS[topic]
    assert lost_s <= 1.0, f'the newest recovered message is {lost_s:.3f} s older than the kill'
    print(f'{key}: newest recovered message {lost_s * 1e3:.0f} ms before the kill; '
          f'{sum(len(a) for a in data.arrays.values())} messages recovered')


# ----------------------------------------------------------------------------- in process

@pytest.mark.ros
def test_make_recorder_in_process(context, tmp_path):
    """The bring-up hook: a recorder node in the loop's own context and executor."""
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node

    from pneumrac_ros.nodes import io
    from pneumrac_ros.nodes.bag_recorder import make_recorder

    path = tmp_path / 'inproc'
    recorder = make_recorder(context, path, topics=['pneumrac/state', 'pneumrac/reference'])
    talker = Node('talker', context=context)
    pub = talker.create_publisher(Float64MultiArray, 'pneumrac/state', io.STATE_QOS)
    # a reference publisher: the recorder subscribes to the state once it hears the loop
    talker.create_publisher(Float64MultiArray, 'pneumrac/reference', io.STATE_QOS)
    executor = EventsExecutor(context=context)
    executor.add_node(recorder)
    executor.add_node(talker)
    try:
        spin_until(executor, lambda: pub.get_subscription_count() > 0, 10.0, 'the recorder')
        msg = io.make_msg(c.STATE)
        for k in range(500):
            msg.data = [k * 1e-3, float(k), 0.0, 0.0, 1e5, 1e5]
            pub.publish(msg)
            executor.spin_once(timeout_sec=0.0)
        counts = recorder.close()                # takes what is still queued
    finally:
        executor.shutdown()
        recorder.destroy_node()
        talker.destroy_node()
    assert counts == {c.STATE: 500, c.REFERENCE: 0}
    state = bags.read_bag(path).arrays[c.STATE]
    np.testing.assert_array_equal(state[:, 1], np.arange(500.0))
    assert sorted(p.name for p in path.iterdir()) == ['inproc_0.mcap', 'metadata.yaml']


@pytest.mark.ros
@pytest.mark.parametrize('wait_s', [60.0, 0.5])
def test_recorder_subscribes_to_the_plant_once_it_hears_the_loop(context, tmp_path, wait_s):
    """The state (and truth) subscriptions, which a lockstep plant waits for, come only once
    every other recorded contract topic has a matched publisher (60 s: the loop appears),
    or after wait_for_loop_s (0.5 s: one of the loop's topics never gets a publisher)."""
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from pneumrac_ros.nodes import io
    from pneumrac_ros.nodes.bag_recorder import LOOP_TOPICS, PLANT_TOPICS, make_recorder

    t_created = time.monotonic()
    recorder = make_recorder(context, tmp_path / 'wait', parameter_overrides=[
        Parameter('wait_for_loop_s', value=wait_s)])
    talker = Node('talker', context=context)
    executor = EventsExecutor(context=context)
    executor.add_node(recorder)
    executor.add_node(talker)

    def publish_on(topics):
        return [talker.create_publisher(Float64MultiArray, c.relative(t), io.STATE_QOS)
                for t in topics]
    try:
        assert set(recorder.deferred) == set(PLANT_TOPICS)
        assert set(LOOP_TOPICS) <= set(recorder.subs)
        state_pub, = publish_on([c.STATE])
        publish_on(LOOP_TOPICS[:-1])                   # all but one of the loop's topics
        spin_until(executor, lambda: all(recorder.subs[t].get_publisher_count()
                                         for t in LOOP_TOPICS[:-1]), 10.0, 'the loop publishers')
        if wait_s > 10.0:
            end = time.monotonic() + 1.0
            while time.monotonic() < end:
                executor.spin_once(timeout_sec=0.02)
            assert c.STATE not in recorder.subs and state_pub.get_subscription_count() == 0
            publish_on(LOOP_TOPICS[-1:])
        spin_until(executor, lambda: state_pub.get_subscription_count() > 0, 10.0,
                   'the state subscription')
        if wait_s < 10.0:
            assert time.monotonic() - t_created >= wait_s
        assert set(PLANT_TOPICS) <= set(recorder.subs) and recorder.deferred == {}
    finally:
        executor.shutdown()
        recorder.destroy_node()
        talker.destroy_node()


@pytest.mark.ros
def test_recorder_refuses_an_existing_path(context, tmp_path):
    from pneumrac_ros.nodes.bag_recorder import make_recorder
    (tmp_path / 'taken').mkdir()
    with pytest.raises(bags.BagError, match='already exists'):
        make_recorder(context, tmp_path / 'taken')
    assert list((tmp_path / 'taken').iterdir()) == []


def test_split_bag_rolls_files_and_merges_metadata(tmp_path):
    """Offline: the storage files, their names and the merged metadata of a split bag."""
    from pneumrac_ros.bags import SplitBag
    for storage, suffix in (('mcap', '.mcap'), ('sqlite3', '.db3')):
        path = tmp_path / f'split_{storage}'
        bag = SplitBag(path, storage, max_duration_s=1.0).open()
        bag.add_topic(c.STATE, bags.FLOAT64_MULTI_ARRAY)
        prefix = bags.float64_multi_array_prefix(c.label(c.STATE), 6)
        for k in range(2500):                  # 2.5 s at 1 kHz: three files
            values = np.array([k * 1e-3, k, 0, 0, 1e5, 1e5], dtype='<f8').tobytes()
            bag.write(c.STATE, prefix + values, 10**18 + k * 1_000_000)
            if k % 400 == 0:
                bag.flush()
        bag.close()
        names = [f'{path.name}_{i}{suffix}' for i in range(3)]
        assert sorted(p.name for p in path.iterdir()) == sorted(names + ['metadata.yaml'])
        meta = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
        assert meta['relative_file_paths'] == names
        assert [f['message_count'] for f in meta['files']] == [1000, 1000, 500]
        assert meta['message_count'] == 2500 and meta['storage_identifier'] == storage
        assert meta['starting_time']['nanoseconds_since_epoch'] == 10**18
        assert meta['duration']['nanoseconds'] == 2499 * 1_000_000
        state = bags.read_bag(path).arrays[c.STATE]
        np.testing.assert_array_equal(state[:, 1], np.arange(2500.0))
        # and `pneumrac bag repair` finds it healthy as written
        from pneumrac_ros.analysis.repair import repair_bag
        assert not repair_bag(path).repaired


@pytest.mark.ros
def test_sigterm_closes_the_bag(domain, tmp_path):
    """SIGTERM (what a launch system or `kill` sends) closes the bag as Ctrl-C does."""
    from rclpy.node import Node

    from pneumrac_ros.nodes import io
    path = tmp_path / 'term'
    proc = start_tool('bag_recorder', {'path': path, 'storage': 'sqlite3',
                                       'topics': 'pneumrac/state,/pneumrac/state'}, str(tmp_path))
    listener = Listener([c.STATE])
    try:
        talker = Node('talker', context=listener.context)
        pub = talker.create_publisher(Float64MultiArray, 'pneumrac/state',
                                      io.STATE_QOS)
        listener.spin_until(lambda: listener.graph_has_subscriber(c.STATE, 'bag_recorder')
                            and pub.get_subscription_count() >= 2, TIMEOUT_S, 'the recorder')
        listener.spin_for(0.5)
        msg = io.make_msg(c.STATE)
        for k in range(200):
            msg.data = [k * 1e-3, float(k), 0.0, 0.0, 1e5, 1e5]
            pub.publish(msg)
            time.sleep(0.001)
        listener.spin_until(lambda: len(listener.raw[c.STATE]) == 200, TIMEOUT_S, 'the messages')
        listener.spin_for(0.5)
        proc.send_signal(signal.SIGTERM)
        proc.wait(TIMEOUT_S)
        text = read_log(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
        listener.close()
    assert proc.returncode == 0 and 'Traceback' not in text, text
    assert logged_counts(text) == {c.STATE: 200}          # one subscription for both names
    state = bags.read_bag(path).arrays[c.STATE]
    np.testing.assert_array_equal(state[:, 1], np.arange(200.0))
    assert sorted(p.name for p in path.iterdir()) == ['metadata.yaml', 'term_0.db3']
