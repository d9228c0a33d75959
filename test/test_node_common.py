"""pneumrac_ros.nodes.common against real rclpy nodes and the real parameter services.

Every ROS test has its own Context on its own ROS_DOMAIN_ID (conftest.py).
"""

import array
import math
import os
import signal
import struct
import subprocess
import sys
import textwrap
import time

import pytest
import yaml
from rcl_interfaces.msg import ParameterType
from rclpy.executors import SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from pneumrac_ros import contract
from pneumrac_ros.core.errors import ParameterError
from pneumrac_ros.core.params import NODE_PARAMS, SCHEMA, defaults
from pneumrac_ros.nodes import io, runtime, pairing, params as node_params

from test_nodes_lockstep import answered, retire_node, spin_until

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TIMEOUT_S = 15.0


# ----------------------------------------------------------------------------- helpers

class SchemaNode(Node):
    """A node that declares one schema table and records what apply() receives."""

    def __init__(self, key, context, name=None, cli_args=None, check=None):
        super().__init__(name or key, context=context, cli_args=cli_args)
        self.applied = []
        self.params = node_params.declare_from_schema(self, key, self.applied.append, check=check)


def call(executor, send):
    """The answer to the repeatable request ``send()`` makes (sent again if none comes)."""
    return answered(executor, send, TIMEOUT_S)


@pytest.fixture
def graph(ros_context):
    """(context, executor, client node) with an EventsExecutor, as the nodes use."""
    executor = EventsExecutor(context=ros_context)
    client = Node('param_test_client', context=ros_context)
    executor.add_node(client)
    yield ros_context, executor, client
    executor.shutdown()
    client.destroy_node()


def remote(executor, client, name):
    pc = AsyncParameterClient(client, name)
    assert pc.wait_for_services(timeout_sec=TIMEOUT_S), f'no parameter services of {name}'
    return pc


def set_remote(executor, pc, name, value, type_=None):
    """Set one parameter through /<node>/set_parameters, as `ros2 param set` does."""
    prm = Parameter(name, type_, value) if type_ is not None else Parameter(name, value=value)
    result = call(executor, lambda: pc.set_parameters([prm]))
    assert len(result.results) == 1
    return result.results[0]


def get_remote(executor, pc, name):
    result = call(executor, lambda: pc.get_parameters([name]))
    return parameter_value_to_python(result.values[0]), result.values[0].type


def dump_remote(executor, pc, node_name):
    """The node's parameters via list_parameters + get_parameters, as a params-file dict."""
    names = sorted(call(executor, lambda: pc.list_parameters()).result.names)
    values = call(executor, lambda: pc.get_parameters(names)).values
    return {node_name: {'ros__parameters': {
        n: parameter_value_to_python(v) for n, v in zip(names, values)}}}


# ----------------------------------------------------------------------------- descriptors

def test_descriptor_carries_unit_rule_range_and_read_only():
    kp = node_params.descriptor(SCHEMA['mrac_controller']['kp'])
    assert kp.type == ParameterType.PARAMETER_DOUBLE
    assert 'rad/s^2' in kp.description and 'must be > 0' in kp.description
    # a physically meaningful range (kp = 1e300 is not a gain); its open lower bound is
    # the callback's job (rclpy's range is inclusive)
    assert kp.additional_constraints == 'must be > 0 and <= 1e+07'
    (krng,) = kp.floating_point_range
    assert (krng.from_value, krng.to_value) == (0.0, 1e7)
    assert not kp.read_only and not kp.dynamic_typing

    theta = node_params.descriptor(SCHEMA['mrac_controller']['theta'])
    (rng,) = theta.floating_point_range
    assert (rng.from_value, rng.to_value, rng.step) == (-math.pi, math.pi, 0.0)

    # structural: not read-only for rclpy (the file of `ros2 param dump` must load back),
    # the callback refuses a change; the description says so
    substeps = node_params.descriptor(SCHEMA['plant_sim']['physics_substeps'])
    assert substeps.type == ParameterType.PARAMETER_INTEGER and not substeps.read_only
    assert 'structural' in substeps.description
    (irng,) = substeps.integer_range
    assert (irng.from_value, irng.to_value) == (1, 100)

    variant = node_params.descriptor(SCHEMA['mrac_controller']['variant'])
    assert variant.type == ParameterType.PARAMETER_STRING
    assert "'paper'" in variant.additional_constraints


@pytest.mark.ros
@pytest.mark.parametrize('key', sorted(NODE_PARAMS))
def test_declare_from_schema_declares_every_parameter(ros_context, key):
    node = SchemaNode(key, ros_context)
    try:
        assert node.params == defaults(key)
        for param in NODE_PARAMS[key]:
            d = node.describe_parameter(param.name)
            assert not d.read_only and (('structural' in d.description) == param.read_only)
            assert param.rule() in d.description
            assert node.get_parameter(param.name).value == param.default
    finally:
        node.destroy_node()


# ----------------------------------------------------------------------------- live changes

@pytest.mark.ros
def test_live_changes_through_the_parameter_services(graph):
    context, executor, client = graph
    node = SchemaNode('mrac_controller', context)
    executor.add_node(node)
    try:
        pc = remote(executor, client, 'mrac_controller')

        # `ros2 param set /mrac_controller kp 4000` sends an INTEGER.
        r = set_remote(executor, pc, 'kp', 4000, Parameter.Type.INTEGER)
        assert r.successful, r.reason
        value, type_ = get_remote(executor, pc, 'kp')
        assert (value, type_) == (4000.0, ParameterType.PARAMETER_DOUBLE)
        assert node.params['kp'] == 4000.0 and isinstance(node.params['kp'], float)
        assert node.applied == [{'kp': 4000.0}]

        r = set_remote(executor, pc, 'kp', 5000.5)
        assert r.successful, r.reason
        assert node.applied[-1] == {'kp': 5000.5} and node.params['kp'] == 5000.5

        # An open bound: checked by our callback (rclpy's range is inclusive), the reason
        # names parameter and rule.
        r = set_remote(executor, pc, 'kp', 0.0)
        assert not r.successful
        assert r.reason.startswith('kp: ') and 'must be > 0' in r.reason
        # Beyond the physically meaningful range: kp = 1e300 is not a gain.
        r = set_remote(executor, pc, 'kp', 1e300)
        assert not r.successful and 'kp' in r.reason and node.params['kp'] == 5000.5

        # Both bounds: rclpy's range check refuses first, naming the parameter.
        r = set_remote(executor, pc, 'theta', 10.0)
        assert not r.successful and 'theta' in r.reason

        # A condition of the method across parameters (SPR: 0 < eta < kv).
        r = set_remote(executor, pc, 'eta', 250.0)
        assert not r.successful
        assert r.reason.startswith('eta: ') and 'kv' in r.reason
        r = set_remote(executor, pc, 'kv', 20.0)
        assert not r.successful and r.reason.startswith('eta: ')

        # Choices.
        r = set_remote(executor, pc, 'variant', 'bogus')
        assert not r.successful and r.reason.startswith('variant: ')

        # Refusals changed nothing and applied nothing.
        assert node.params['eta'] == 30.0 and node.params['kv'] == 200.0
        assert node.get_parameter('eta').value == 30.0
        assert len(node.applied) == 2

        # An accepted change that makes room for another.
        assert set_remote(executor, pc, 'kv', 400.0).successful
        assert set_remote(executor, pc, 'eta', 250.0).successful
        assert node.applied[-2:] == [{'kv': 400.0}, {'eta': 250.0}]
    finally:
        retire_node(executor, node)


def _pick(predicate, what):
    """The first (node key, Param) of the schema that satisfies ``predicate``."""
    for key in sorted(NODE_PARAMS):
        for param in NODE_PARAMS[key]:
            if predicate(param):
                return key, param
    pytest.skip(f'the schema has no {what}')


@pytest.mark.ros
def test_read_only_parameter_is_refused(graph):
    context, executor, client = graph
    key, param = _pick(lambda p: p.read_only and p.kind == 'double', 'read-only double')
    node = SchemaNode(key, context)
    executor.add_node(node)
    try:
        pc = remote(executor, client, key)
        r = set_remote(executor, pc, param.name, float(param.default) * 0.5 + 1.0)
        assert not r.successful and r.reason.startswith(f'{param.name}: structural')
        # its current value is accepted and changes nothing (`ros2 param load` of a dump)
        r = set_remote(executor, pc, param.name, float(param.default))
        assert r.successful
        assert node.applied == []
    finally:
        retire_node(executor, node)


@pytest.mark.ros
def test_open_bound_and_wrong_type_are_refused(graph):
    context, executor, client = graph
    key, param = _pick(lambda p: p.kind == 'double' and not p.read_only and p.hi is not None
                       and p.lo is not None and p.hi_open, 'settable double with an open upper bound')
    node = SchemaNode(key, context)
    executor.add_node(node)
    try:
        pc = remote(executor, client, key)
        # At the edge rclpy's inclusive range lets it through; the schema's rule does not.
        r = set_remote(executor, pc, param.name, float(param.hi))
        assert not r.successful and r.reason.startswith(f'{param.name}: ')
        # A bool is never a number (rclpy's type check refuses it).
        r = set_remote(executor, pc, param.name, True)
        assert not r.successful
        assert node.params[param.name] == param.default and node.applied == []
    finally:
        retire_node(executor, node)


@pytest.mark.ros
def test_integral_double_for_an_integer_parameter(graph, tmp_path):
    context, executor, client = graph
    key, param = _pick(lambda p: p.kind == 'integer', 'integer parameter')
    value = param.default       # given as a double; any other value might break a cross-check
    path = tmp_path / 'int.yaml'
    path.write_text(yaml.safe_dump({key: {'ros__parameters': {param.name: float(value)}}}),
                    encoding='utf-8')
    node = SchemaNode(key, context, cli_args=['--ros-args', '--params-file', str(path)])
    executor.add_node(node)
    try:
        assert node.params[param.name] == value and isinstance(node.params[param.name], int)
        assert node.get_parameter(param.name).type_ == Parameter.Type.INTEGER
        if not param.read_only:
            pc = remote(executor, client, key)
            r = set_remote(executor, pc, param.name, float(param.default))
            assert r.successful, r.reason
            assert get_remote(executor, pc, param.name) == (param.default,
                                                            ParameterType.PARAMETER_INTEGER)
            r = set_remote(executor, pc, param.name, 2.5)
            assert not r.successful
    finally:
        retire_node(executor, node)


@pytest.mark.ros
def test_node_check_hook_can_refuse(ros_context):
    def check(proposed, changes):
        if proposed['amplitude'] > 0.04:
            raise ParameterError('amplitude', 'must keep the swing inside the stroke')

    node = SchemaNode('reference_generator', ros_context, check=check)
    try:
        (r,) = node.set_parameters([Parameter('amplitude', value=0.041)])
        assert not r.successful and r.reason == 'amplitude: must keep the swing inside the stroke'
        # the schema's own cross-check comes first: beyond the travel
        (r,) = node.set_parameters([Parameter('amplitude', value=0.05)])
        assert not r.successful and 'beyond the travel' in r.reason
        (r,) = node.set_parameters([Parameter('amplitude', value=0.02)])
        assert r.successful and node.applied == [{'amplitude': 0.02}]
        # Parameters outside the schema (use_sim_time) pass untouched.
        (r,) = node.set_parameters([Parameter('use_sim_time', value=True)])
        assert r.successful and node.applied == [{'amplitude': 0.02}]
    finally:
        node.destroy_node()


# ----------------------------------------------------------------------------- params files

@pytest.mark.ros
def test_dump_round_trip_through_a_params_file(graph, tmp_path):
    context, executor, client = graph
    node = SchemaNode('mrac_controller', context)
    executor.add_node(node)
    try:
        pc = remote(executor, client, 'mrac_controller')
        assert set_remote(executor, pc, 'kp', 4500, Parameter.Type.INTEGER).successful
        assert set_remote(executor, pc, 'coulomb_model', 'symmetric').successful
        assert set_remote(executor, pc, 'fc_min', -12.5).successful
        dump = dump_remote(executor, pc, 'mrac_controller')
        expected = dict(node.params)
    finally:
        retire_node(executor, node)

    params = dump['mrac_controller']['ros__parameters']
    assert 'use_sim_time' in params and params['kp'] == 4500.0
    path = tmp_path / 'dump.yaml'
    path.write_text(yaml.safe_dump(dump, default_flow_style=False), encoding='utf-8')

    again = SchemaNode('mrac_controller', context,
                       cli_args=['--ros-args', '--params-file', str(path)])
    try:
        assert again.params == expected
        assert again.params['kp'] == 4500.0 and again.params['coulomb_model'] == 'symmetric'
        assert again.applied == []
    finally:
        again.destroy_node()


@pytest.mark.ros
def test_params_file_integer_for_double_and_bad_values(ros_context, tmp_path):
    good = tmp_path / 'good.yaml'
    good.write_text(textwrap.dedent('''\
        mrac_controller:
          ros__parameters:
            kp: 4000
            kv: 250
            gamma2: 10
    '''), encoding='utf-8')
    node = SchemaNode('mrac_controller', ros_context,
                      cli_args=['--ros-args', '--params-file', str(good)])
    try:
        assert node.params['kp'] == 4000.0 and isinstance(node.params['kp'], float)
        assert node.get_parameter('kv').type_ == Parameter.Type.DOUBLE
        assert node.params['gamma2'] == 10.0
    finally:
        node.destroy_node()

    # A value against a rule, and one against a condition between parameters.
    for override, name in ((['-p', 'kp:=-5.0'], 'kp'), (['-p', 'eta:=500.0'], 'eta'),
                           (['-p', 'theta:=7.0'], 'theta'), (['-p', 'kp:=fast'], 'kp')):
        with pytest.raises(ParameterError) as info:
            SchemaNode('mrac_controller', ros_context, name='mrac_controller',
                       cli_args=['--ros-args', *override])
        assert info.value.name == name, str(info.value)


def _config_files():
    config = os.path.join(REPO, 'config')
    paper = os.path.join(config, 'paper.yaml')
    if not os.path.isfile(paper):
        return []
    scenarios = os.path.join(config, 'scenarios')
    names = sorted(f for f in os.listdir(scenarios) if f.endswith('.yaml')) \
        if os.path.isdir(scenarios) else []
    return [[paper]] + [[paper, os.path.join(scenarios, n)] for n in names]


@pytest.mark.ros
@pytest.mark.parametrize('files', _config_files() or [pytest.param(None, marks=pytest.mark.skip(
    reason='config/paper.yaml not written yet'))],
    ids=lambda files: '+'.join(os.path.basename(f) for f in files) if files else 'none')
def test_config_files_load_into_real_nodes(ros_context, files):
    args = ['--ros-args']
    for f in files:
        args += ['--params-file', f]
    for key in sorted(NODE_PARAMS):
        node = SchemaNode(key, ros_context, cli_args=args)
        node.destroy_node()


# ----------------------------------------------------------------------------- messages

def _msg(label, data):
    msg = Float64MultiArray()
    if label is not None:
        msg.layout.dim = [MultiArrayDimension(label=label, size=len(data), stride=len(data))]
    msg.data = data
    return msg


def test_make_msg_layout_and_reuse():
    msg = io.make_msg(contract.MRAC_STATE)
    (dim,) = msg.layout.dim
    assert dim.label == 't,xm,xm_dot,xm_ddot,e,e_dot,e1,fv_hat,fcpos_hat,fcneg_hat'
    assert dim.size == dim.stride == 10 and msg.layout.data_offset == 0
    assert list(msg.data) == [0.0] * 10
    msg.data = array.array('d', range(10))
    assert list(msg.data) == [float(i) for i in range(10)]
    msg.data = [0.5] * 10
    assert list(msg.data) == [0.5] * 10
    for topic in contract.TOPICS:
        m = io.make_msg(topic)
        assert io.InputCheck(topic)(m) == (0.0,) * len(contract.FIELDS[topic])


class _Logger:
    def __init__(self):
        self.warnings = []

    def warning(self, message, **kwargs):
        self.warnings.append(message)


def test_input_check_drops_and_counts():
    log = _Logger()
    check = io.InputCheck(contract.STATE, log, throttle_s=1.0)
    good = [0.001, 0.01, 0.0, 0.0, 4e5, 3e5]
    assert check(_msg(contract.label(contract.STATE), good)) == tuple(good)
    assert check(_msg('t,x', good)) is None
    assert check(_msg(None, good)) is None
    assert check(_msg(contract.label(contract.STATE), good[:5])) is None
    assert check(_msg(contract.label(contract.STATE), good[:5] + [math.nan])) is None
    assert check(_msg(contract.label(contract.STATE), [math.inf] + good[1:])) is None
    assert check(_msg(contract.label(contract.STATE), good[:2] + [-math.inf] + good[3:])) is None
    assert check.drops == {'label': 2, 'size': 1, 'non_finite': 3, 'implausible': 0}
    assert check.dropped == 6 and check.accepted == 1
    # Throttled: one warning for the burst, naming the topic and the reason.
    assert len(log.warnings) == 1
    assert log.warnings[0].startswith('/pneumrac/state: ') and "label 't,x'" in log.warnings[0]

    check.log.period_s = 0.0
    check(_msg(contract.label(contract.STATE), good[:1] + [math.nan] + good[2:]))
    assert 'non-finite x' in log.warnings[-1] and '5 more like it' in log.warnings[-1]


def test_input_check_reads_raw_cdr_as_the_message():
    """A middleware subscription of io.subscribe hands the check the CDR bytes: those of a
    contract publisher are read behind their prefix, anything else is deserialised, and
    every drop rule holds either way."""
    from rclpy.serialization import serialize_message
    from pneumrac_ros import cdr
    check = io.InputCheck(contract.STATE, _Logger())
    lab = contract.label(contract.STATE)
    good = [0.001, 0.01, 0.0, 0.0, 4e5, 3e5]
    ours = cdr.float64_multi_array_prefix(lab, 6) + struct.pack('<6d', *good)
    assert check(ours) == tuple(good)
    # rclpy's own serialisation (padding bytes unspecified): the same values
    assert check(serialize_message(_msg(lab, good))) == tuple(good)
    # the drop rules on bytes
    assert check(serialize_message(_msg('t,x', good))) is None
    assert check(serialize_message(_msg(lab, good[:5]))) is None
    assert check(cdr.float64_multi_array_prefix(lab, 6) + struct.pack('<6d', *good[:5], math.nan)) is None
    assert check(b'\x00\x01\x00\x00garbage') is None
    assert check(b'') is None
    assert check.drops == {'label': 1, 'size': 3, 'non_finite': 1, 'implausible': 0}
    assert check.accepted == 2


def test_contract_cdr_bytes_deserialise_to_the_message():
    """What io.Publisher publishes raw (the topic's prefix, the packed values) is the
    contract message to any reader."""
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Float64MultiArray
    from pneumrac_ros import cdr
    for topic in contract.TOPICS:
        n = len(contract.FIELDS[topic])
        values = [0.5 + i for i in range(n)]
        raw = cdr.float64_multi_array_prefix(contract.label(topic), n) + struct.pack(f'<{n}d', *values)
        msg = deserialize_message(raw, Float64MultiArray)
        assert msg.layout.dim[0].label == contract.label(topic) and msg.layout.dim[0].size == n
        assert list(msg.data) == values
        assert io.InputCheck(topic)(raw) == tuple(values)


def test_input_check_drops_what_the_axis_cannot_give():
    from pneumrac_ros.core import plausibility
    check = io.InputCheck(contract.STATE, _Logger(), limits=plausibility.state(0.1, 652200.0))
    good = [0.001, 0.01, 0.0, 0.0, 4e5, 3e5]
    lab = contract.label(contract.STATE)
    assert check(_msg(lab, good)) == tuple(good)
    for i, bad in ((0, 1e300), (0, -1.0), (1, 0.061), (1, -1e300), (2, 11.0), (3, 2e4),
                   (4, -1.0), (5, 1.0e6)):
        assert check(_msg(lab, good[:i] + [bad] + good[i + 1:])) is None, (i, bad)
    assert check.drops['implausible'] == 8 and check.accepted == 1


@pytest.mark.ros
def test_input_check_with_a_node_logger(ros_context):
    node = Node('input_check_test', context=ros_context)
    try:
        check = io.InputCheck(contract.REFERENCE, node.get_logger())
        assert check(_msg('t,r', [0.0, math.nan])) is None
        assert check(_msg('t,r', [0.0, 0.01])) == (0.0, 0.01)
    finally:
        node.destroy_node()


@pytest.mark.ros
def test_call_soon_one_call_per_burst_from_any_thread_and_its_exception_raised(ros_context):
    """CallSoon: triggers before the call make one call, from a callback or another
    thread; a call that triggers the next (a composed lockstep loop) leaves the executor
    free for everything else (a timer it had re-armed kept growing its queue); an
    exception of the function comes out of spin_once (a task's own would end the process
    with rclpy 7.1's EventsExecutor)."""
    import threading

    executor = EventsExecutor(context=ros_context)
    node = Node('call_soon_test', context=ros_context)
    executor.add_node(node)
    try:
        calls = []
        soon = io.CallSoon(node, lambda: calls.append(1))
        for _ in range(5):
            soon.trigger()
        spin_until(executor, lambda: calls, 5.0, 'the call')
        for _ in range(5):
            executor.spin_once(timeout_sec=0.01)
        assert len(calls) == 1
        worker = threading.Thread(target=soon.trigger)
        worker.start()
        worker.join()
        spin_until(executor, lambda: len(calls) == 2, 5.0, 'the call from another thread')

        # a chain: each call triggers the next; a timer of the node still runs on time
        chained = []
        chain = io.CallSoon(node, lambda: (chained.append(1), chain.trigger()))
        ticks = []
        node.create_timer(0.01, lambda: ticks.append(time.monotonic()), clock=io.steady_clock())
        chain.trigger()
        t0 = time.monotonic()
        spin_until(executor, lambda: len(ticks) >= 20, 10.0, '20 ticks of a 10 ms timer')
        assert time.monotonic() - t0 < 2.0, 'the chain kept the timer waiting'
        assert len(chained) > 100

        def boom():
            raise ValueError('boom from the function')
        failing = io.CallSoon(node, boom)
        failing.trigger()
        with pytest.raises(ValueError, match='boom from the function'):
            for _ in range(100):
                executor.spin_once(timeout_sec=0.01)
    finally:
        executor.shutdown()
        node.destroy_node()


def test_qos_profiles():
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
    assert io.STATE_QOS.reliability == ReliabilityPolicy.RELIABLE
    assert io.STATE_QOS.depth == 10
    assert io.COMMAND_QOS.reliability == ReliabilityPolicy.RELIABLE
    assert io.LATCHED_QOS.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert io.LATCHED_QOS.depth == 1
    # the loop's inputs: reliable in lockstep (every step arrives), newest-only in realtime
    assert io.input_qos(False).reliability == ReliabilityPolicy.RELIABLE
    assert io.input_qos(False).depth == 10
    assert io.input_qos(True).reliability == ReliabilityPolicy.BEST_EFFORT
    assert io.input_qos(True).depth == 1


def test_user_args_removes_ros_args():
    argv = ['prog', '--scenario', 'step', '--ros-args', '-p', 'kp:=1.0', '--', '--out', 'x']
    assert runtime.user_args(argv) == ['--scenario', 'step', '--out', 'x']


# ----------------------------------------------------------------------------- step pairing

class _Steps:
    """A controller's hooks for pairing.StepPairing, recording what it was asked to do."""

    def __init__(self, realtime=False, refuse=()):
        self.computed, self.repeated = [], 0
        self.refuse = set(refuse)
        self.pairing = pairing.StepPairing(realtime, self.compute, self.repeat)

    def compute(self, state, inp):
        self.computed.append((state[0], inp[0]))
        return state[0] not in self.refuse

    def repeat(self):
        self.repeated += 1


def test_step_pairing_lockstep_pairs_equal_stamps_in_either_order():
    s = _Steps()
    s.pairing.on_state((0.0,))          # state first: waits for its input
    assert s.computed == [] and s.pairing.waiting
    s.pairing.on_input((0.0,))
    s.pairing.on_input((0.001,))        # input first: waits for its state
    assert s.computed == [(0.0, 0.0)] and not s.pairing.waiting
    s.pairing.on_state((0.001,))
    assert s.computed == [(0.0, 0.0), (0.001, 0.001)]
    assert s.pairing.last_t() == 0.001 and s.pairing.late == 0


def test_step_pairing_serves_a_starved_step_late_and_answers_repeats():
    s = _Steps()
    s.pairing.on_state((0.0,))
    s.pairing.on_input((0.0,))
    s.pairing.on_state((0.0,))          # the plant re-offers the step just served
    assert s.repeated == 1 and s.computed == [(0.0, 0.0)]
    s.pairing.on_state((0.001,))        # its input never comes ...
    s.pairing.on_state((0.001,))        # ... a repeat while it waits changes nothing
    assert s.computed == [(0.0, 0.0)] and s.repeated == 1
    s.pairing.on_state((0.002,))        # ... the next state: step 0.001 late, latest input
    assert s.computed[-1] == (0.001, 0.0) and s.pairing.late == 1
    s.pairing.on_input((0.002,))
    assert s.computed[-1] == (0.002, 0.002)


def test_step_pairing_lockstep_holds_an_input_published_ahead_of_its_state():
    # the reference generator's look-ahead: r(t_k+1) goes out with state_k, and may be
    # taken before state_k itself
    s = _Steps()
    s.pairing.on_input((0.0,))
    s.pairing.on_input((0.001,))        # ahead, before state_0 came
    s.pairing.on_state((0.0,))
    assert s.computed == [(0.0, 0.0)]
    s.pairing.on_input((0.002,))        # ahead again, before state_1
    s.pairing.on_state((0.001,))
    s.pairing.on_state((0.002,))
    assert s.computed == [(0.0, 0.0), (0.001, 0.001), (0.002, 0.002)]
    assert s.pairing.late == 0 and list(s.pairing.inputs) == [0.002]
    # a starved step is served late with the newest input at or before its stamp,
    # never with one ahead of it
    s.pairing.on_state((0.003,))
    s.pairing.on_input((0.004,))
    s.pairing.on_state((0.004,))        # state_3's input never came
    assert s.computed[-2:] == [(0.003, 0.002), (0.004, 0.004)] and s.pairing.late == 1
    # an input older than the latest but for the waiting step still serves it
    s.pairing.on_input((0.006,))
    s.pairing.on_state((0.005,))
    s.pairing.on_input((0.005,))
    assert s.computed[-1] == (0.005, 0.005)
    assert len(s.pairing.inputs) <= pairing.StepPairing.KEPT


def test_lockstep_stamps_foresee_the_plants_next_stamp():
    dt = 1.0 / 1000.0
    stamps = pairing.LockstepStamps()
    assert stamps.next(0.0) is None     # one stamp: the period is not known yet
    assert stamps.next(0.0) is None     # a repeat of it neither
    assert stamps.next(1 * dt) == 2 * dt
    for k in (2, 3, 999, 1000, 123456):
        assert stamps.next(k * dt) == (k + 1) * dt      # bit for bit: the plant's k * dt
    assert stamps.next(0.0015) is None  # off the grid: not foreseen
    late = pairing.LockstepStamps()     # a run this rule does not know (first stamp not 0)
    late.next(5.0)
    assert late.next(5.001) is None and late.next(5.002) is None
    late.reset()
    late.next(0.0)
    assert late.next(dt) == 2 * dt


def test_step_pairing_reset_forgets_the_run_for_a_new_time_base():
    s = _Steps()
    for t in (0.0, 0.001):
        s.pairing.on_state((t,))
        s.pairing.on_input((t,))
    s.pairing.reset()                   # the node's TimeBase adopted a new time base
    assert s.pairing.last_t(default=-1.0) == -1.0 and s.pairing.latest is None
    s.pairing.on_state((0.0,))
    s.pairing.on_input((0.0,))
    assert s.computed[-1] == (0.0, 0.0)


def test_time_base_one_stray_stamp_never_resets_a_run():
    tb = pairing.TimeBase(max_gap_s=1.0, confirm=3)
    assert tb.check(5.000) == 'first'
    assert tb.check(5.001) == 'next' and tb.check(5.001) == 'repeat'
    assert tb.check(1e8) == 'jump'          # far in the future: dropped
    assert tb.check(0.0) == 'back'          # back-dated: dropped
    assert tb.check(5.002) == 'next' and tb.last == 5.002
    assert tb.dropped == 2 and tb.new_bases == 0
    assert tb.ahead(6.5) and not tb.ahead(5.5)


def test_time_base_consecutive_stamps_make_a_new_base_interleaved_ones_never():
    tb = pairing.TimeBase(max_gap_s=1.0, confirm=3)
    tb.check(5.0)
    # a second plant publishing from t = 0, interleaved with the first: never adopted
    for k in range(1, 50):
        assert tb.check(5.0 + k * 1e-3) == 'next'
        assert tb.check(k * 1e-3) == 'back'
    assert tb.new_bases == 0
    # a restarted plant: three consecutive stamps of the new run
    assert [tb.check(t) for t in (0.0, 0.001, 0.002)] == ['back', 'back', 'new_base']
    assert tb.last == 0.002 and tb.check(0.003) == 'next'
    # copies of one back-dated stamp, however many, confirm nothing
    tb2 = pairing.TimeBase(max_gap_s=1.0, confirm=3)
    tb2.check(7.0)
    assert [tb2.check(0.0) for _ in range(50)] == ['back'] * 50 and tb2.new_bases == 0
    assert [tb2.check(0.001), tb2.check(0.002)] == ['back', 'new_base']


def test_step_pairing_refused_step_is_not_served():
    s = _Steps(refuse={0.0})
    s.pairing.on_state((0.0,))
    s.pairing.on_input((0.0,))
    assert s.pairing.last_t(default=-1.0) == -1.0
    s.pairing.on_state((0.0,))          # not a repeat of a served step: computed again
    assert s.repeated == 0 and s.computed == [(0.0, 0.0), (0.0, 0.0)]


def test_step_pairing_realtime_uses_the_latest_input_at_once():
    s = _Steps(realtime=True)
    s.pairing.on_state((0.0,))          # the first state waits for a first input
    s.pairing.on_input((0.0,))
    s.pairing.on_state((0.001,))        # then each state at once, input one sample old
    s.pairing.on_state((0.002,))
    assert s.computed == [(0.0, 0.0), (0.001, 0.0), (0.002, 0.0)]
    s.pairing.on_input((0.002,))        # an input with no state waiting computes nothing
    assert len(s.computed) == 3 and s.pairing.late == 0


# ----------------------------------------------------------------------------- run()

NODE_SCRIPT = '''\
import sys
from rclpy.node import Node
from std_msgs.msg import String
from pneumrac_ros.nodes import io, runtime, pairing, params as node_params

MARKER = sys.argv[1]
STOP_AFTER = int(sys.argv[2])


class Probe(Node):
    def __init__(self):
        super().__init__('mrac_controller')
        self.params = node_params.declare_from_schema(self, 'mrac_controller')
        self.pub = self.create_publisher(String, 'probe_status', io.STATE_QOS)
        self.ticks = 0
        self.create_timer(0.01, self.tick)

    def tick(self):
        self.ticks += 1
        self.pub.publish(String(data='running'))
        if self.ticks == 1:
            with open(MARKER, 'w') as f:
                f.write('spinning\\n')
        if STOP_AFTER and self.ticks >= STOP_AFTER:
            runtime.request_stop()

    def on_shutdown(self):
        self.pub.publish(String(data=f"safe kp={self.params['kp']:g}"))
        self.pub.wait_for_all_acked()
        with open(MARKER, 'a') as f:
            f.write('on_shutdown\\n')


sys.exit(runtime.run(Probe, executor=sys.argv[3]))
'''


def _start(tmp_path, stop_after=0, executor='events', extra=()):
    script = tmp_path / 'probe_node.py'
    script.write_text(NODE_SCRIPT, encoding='utf-8')
    marker = tmp_path / 'marker.txt'
    proc = subprocess.Popen(
        [sys.executable, str(script), str(marker), str(stop_after), executor, *extra],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=str(tmp_path))
    return proc, marker


def _wait_for(path, text, proc, timeout=TIMEOUT_S):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if path.exists() and text in path.read_text():
            return
        if proc.poll() is not None:
            pytest.fail(f'node exited early ({proc.returncode}):\n{proc.stdout.read()}')
        time.sleep(0.05)
    proc.kill()
    pytest.fail(f'node never wrote {text!r}:\n{proc.communicate()[0]}')


def _listen(context, executor):
    from std_msgs.msg import String
    got = []
    node = Node('probe_listener', context=context)
    node.create_subscription(String, 'probe_status', lambda m: got.append(m.data),
                             io.STATE_QOS)
    executor.add_node(node)
    return node, got


@pytest.mark.ros
@pytest.mark.parametrize('sig,executor', [
    (signal.SIGINT, 'events'), (signal.SIGTERM, 'events'), (signal.SIGINT, 'single')])
def test_run_exits_0_on_signal_after_on_shutdown(ros_context, tmp_path, sig, executor):
    ex = SingleThreadedExecutor(context=ros_context)
    listener, got = _listen(ros_context, ex)
    proc, marker = _start(tmp_path, executor=executor)
    try:
        _wait_for(marker, 'spinning', proc)
        spin_until(ex, lambda: got, TIMEOUT_S, 'the first message')   # matched both ways: messages flow
        proc.send_signal(sig)
        out, _ = proc.communicate(timeout=TIMEOUT_S)
        assert proc.returncode == 0, out
        assert 'Traceback' not in out, out
        assert 'on_shutdown' in marker.read_text()
        # The safe-state message of on_shutdown() really left the process.
        spin_until(ex, lambda: got[-1] != 'running', TIMEOUT_S, 'the end of the run')
        assert got[-1] == 'safe kp=4000' and set(got[:-1]) == {'running'}
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        ex.shutdown()
        listener.destroy_node()


@pytest.mark.ros
def test_run_request_stop_and_bad_parameters(ros_domain, tmp_path):
    proc, marker = _start(tmp_path, stop_after=20)
    out, _ = proc.communicate(timeout=TIMEOUT_S)
    assert proc.returncode == 0, out
    assert marker.read_text().splitlines() == ['spinning', 'on_shutdown']

    proc, marker = _start(tmp_path, extra=['--ros-args', '-p', 'eta:=500.0'])
    out, _ = proc.communicate(timeout=TIMEOUT_S)
    assert proc.returncode == 1, out
    assert 'eta: must satisfy 0 < eta < kv' in out and 'Traceback' not in out, out
