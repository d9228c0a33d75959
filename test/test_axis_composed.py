"""The composed loop (the ``axis`` process): the separate nodes' names, topics and parameters,
and the in-process fast path delivering each message exactly once.

- Fast path: two nodes of one process composed, a third node in another context (another
  participant, as another process would be): every message published reaches the
  in-process subscriber once, in order, in the publishing call, and the outside one too.
- ``axis`` as its own process: its nodes carry the same names and parameters as the
  separate executables, the standard parameter services answer (what ``ros2 param set
  /mrac_controller kp 4000`` calls), and the contract topics are in the graph.
- The real-time practice: the collector frozen and off after start-up, back on after.
"""

import gc
import subprocess
import time

import pytest
from rclpy.context import Context
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from std_msgs.msg import Float64MultiArray

from pneumrac_ros import contract as c
from pneumrac_ros.core import params as core_params
from pneumrac_ros.nodes import io
from pneumrac_ros.nodes.runtime import RealtimePractice
from test_nodes_lockstep import PAPER, answered, node_command, node_env, spin_until

TIMEOUT_S = 30.0
ANSWER_S = 10.0         # per request, sent up to three times (answered)


@pytest.mark.ros
def test_the_fast_path_delivers_each_message_exactly_once(ros_domain, ros_context):
    import rclpy
    outside_context = Context()
    rclpy.init(context=outside_context, domain_id=ros_domain)
    sender = Node('fast_sender', context=ros_context)
    receiver = Node('fast_receiver', context=ros_context)
    outsider = Node('fast_outsider', context=outside_context)
    pub = io.Publisher(sender, c.STATE, io.STATE_QOS)
    got, outside, in_call = [], [], []

    def on_state(msg):
        got.append(msg.data[0])
        in_call.append(publishing[0])
    io.subscribe(receiver, c.STATE, on_state, io.STATE_QOS)
    outside_sub = outsider.create_subscription(Float64MultiArray, c.relative(c.STATE),
                                               lambda m: outside.append(m.data[0]), io.STATE_QOS)
    io.compose([sender, receiver])
    assert not [s for s in receiver.subscriptions if s.topic_name.endswith('pneumrac/state')], \
        'the in-process subscriber kept its middleware subscription'
    assert pub.subscriber_count() >= 1
    ex, ex_out = EventsExecutor(context=ros_context), EventsExecutor(context=outside_context)
    for node in (sender, receiver):
        ex.add_node(node)
    ex_out.add_node(outsider)
    publishing = [False]
    try:
        # (each side of a match completes on its own: both must know the other)
        spin_until(ex_out, lambda: pub.pub.get_subscription_count() >= 1
                   and outside_sub.get_publisher_count() >= 1, TIMEOUT_S, 'the outsider')
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            ex_out.spin_once(timeout_sec=0.01)
        n = 200
        for k in range(n):
            publishing[0] = True
            pub.publish([k * 1e-3, 0.0, 0.0, 0.0, 3e5, 3e5])
            publishing[0] = False
            ex.spin_once(timeout_sec=0.0)
            ex_out.spin_once(timeout_sec=0.001)
        end = time.monotonic() + 5.0
        while time.monotonic() < end and len(outside) < n:
            ex_out.spin_once(timeout_sec=0.01)
            ex.spin_once(timeout_sec=0.0)
        assert got == [k * 1e-3 for k in range(n)], 'not each once, in order'
        assert all(in_call), 'a message came later than in the publishing call'
        assert sorted(outside) == [k * 1e-3 for k in range(n)], 'the middleware copy is missing'
    finally:
        ex.shutdown()
        ex_out.shutdown()
        for node in (sender, receiver, outsider):
            node.destroy_node()
        outside_context.try_shutdown()


@pytest.mark.ros
@pytest.mark.slow
def test_the_axis_process_has_the_nodes_parameters_and_topics_of_the_separate_nodes(ros_context):
    scenario = core_params.scenario_path('step_60mm')
    proc = subprocess.Popen(node_command('axis') + [
        '--ros-args', '--params-file', PAPER, '--params-file', scenario, '-p', 'plant_sim:duration:=0.0',
        '-p', 'reference_generator:duration:=0.0'],
        env=node_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    client = Node('composed_test_client', context=ros_context)
    ex = EventsExecutor(context=ros_context)
    ex.add_node(client)
    expected = core_params.load_params([PAPER, scenario])
    try:
        names = {'axis', 'plant_sim', 'reference_generator', 'mrac_controller', 'force_controller'}
        spin_until(ex, lambda: names <= set(client.get_node_names()), TIMEOUT_S, 'the composed nodes')
        clients = {}
        for name in sorted(names):
            pc = clients[name] = AsyncParameterClient(client, name)
            spin_until(ex, pc.services_are_ready, TIMEOUT_S, f'{name} parameter services')
            listed = set(answered(ex, pc.list_parameters, ANSWER_S, f'{name} list_parameters').result.names)
            assert set(core_params.SCHEMA[name]) <= listed, (name, set(core_params.SCHEMA[name]) - listed)
            if name != 'axis':
                names_got = ['mode', 'rate_hz' if name == 'plant_sim' else 'watchdog_s'
                             if name != 'reference_generator' else 'waveform']
                answered(ex, lambda: pc.get_parameters(names_got), ANSWER_S, f'{name} get_parameters')
        # ros2 param set /mrac_controller kp 4000 (an integer: taken as the number it means)
        pc = clients['mrac_controller']
        result = answered(ex, lambda: pc.set_parameters([Parameter('kp', value=4000)]), ANSWER_S, 'set kp')
        assert result.results[0].successful
        result = answered(ex, lambda: pc.get_parameters(['kp', 'gamma2']), ANSWER_S, 'get kp')
        kp, gamma2 = (v.double_value for v in result.values)
        assert kp == 4000.0 and gamma2 == expected['mrac_controller']['gamma2']
        # and it keeps answering while its lockstep loop runs flat out (its step hand-over
        # had kept the executor's queue growing: 0.2, 2.5, 4.7 s, then no answer)
        for k in range(10):
            answered(ex, lambda: pc.get_parameters(['kp']), 5.0, f'get kp, request {k}', attempts=1)
        topics = dict(client.get_topic_names_and_types())
        for topic in c.TOPICS:
            assert topic in topics, f'{topic} is not in the graph'
        assert 'pneumrac/in_position' in {t.lstrip('/') for t in topics}
    finally:
        proc.send_signal(2)
        try:
            _, err = proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate()
        ex.shutdown()
        client.destroy_node()
    assert proc.returncode == 0 and 'Traceback' not in err, err[-3000:]
    assert 'composed loop: /plant_sim, /reference_generator, /mrac_controller, /force_controller' in err


def test_realtime_practice_keeps_the_collector_out_and_gives_it_back():
    practice = RealtimePractice(priority=0, lock_memory=False, gc_control=True)
    assert gc.isenabled()
    try:
        assert practice.apply() == []
        assert not gc.isenabled() and gc.get_freeze_count() > 0
        practice.collect()                       # a young-generation collection, between callbacks
    finally:
        practice.undo()
    assert gc.isenabled() and gc.get_freeze_count() == 0
