"""Parameters of the real nodes: live changes through the standard parameter services.

- mrac_controller runs as its own OS process; the test drives it with state and
  reference messages, sets gains through /mrac_controller/set_parameters (what
  ``ros2 param set`` calls, an integer for a double included), and checks the new
  value acts on the next step exactly as the core controller says it should;
  invalid values are refused with a reason naming the parameter and the rule;
  ``~/reset_estimates`` puts the estimates back.
- The other nodes (in-process): their own refusals, read-only structure.
- Every params file of config/ loads into the real nodes with the values the
  offline loader gives (that is what makes the lockstep run equal the offline run).
"""

import copy
import glob
import os
import time

import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter, parameter_dict_from_yaml_file, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

from pneumrac_ros import contract as c
from pneumrac_ros.core import params as core_params
from pneumrac_ros.core.mrac import MracController
from pneumrac_ros.nodes import io
from test_nodes_lockstep import (PAPER, REPO, answered, assert_clean_exit, retire_node, spin_until, start_node,
                                 stop_nodes)

TIMEOUT_S = 20.0
REOFFER_S = 0.25         # the driver re-offers a step it got no answer for (as the plant does)


class Driver(Node):
    """Publishes state and reference like the plant and reference generator; records outputs."""

    def __init__(self, context):
        super().__init__('param_test_driver', context=context)
        self.pub_state = self.create_publisher(Float64MultiArray, c.relative(c.STATE), io.STATE_QOS)
        self.pub_ref = self.create_publisher(Float64MultiArray, c.relative(c.REFERENCE),
                                             io.STATE_QOS)
        self.msg_state = io.make_msg(c.STATE)
        self.msg_ref = io.make_msg(c.REFERENCE)
        self.cmds = {}
        self.mstates = {}
        self.create_subscription(Float64MultiArray, c.relative(c.FORCE_CMD),
                                 lambda m: self.cmds.setdefault(m.data[0], tuple(m.data)),
                                 io.COMMAND_QOS)
        self.create_subscription(Float64MultiArray, c.relative(c.MRAC_STATE),
                                 lambda m: self.mstates.setdefault(m.data[0], tuple(m.data)),
                                 io.STATE_QOS)

    def step(self, executor, t, x, xdot, r, want_state=False):
        """One step through the node in its own process: (force command, MRAC state or None).

        Like the lockstep plant, the driver re-offers the step while it waits (the node
        answers a repeated stamp with its cached force command, so this changes nothing):
        the first sample can be published before the node's writer has matched the
        driver's reader (matching is per side, and a loaded machine can take a moment),
        and a volatile writer does not resend it then. The node does not re-publish its
        MRAC state for a repeat (a recorder would hold it twice), so that one is waited
        for only where the caller needs it (``want_state``): a full run once waited in
        vain for the state of t = 0."""
        self.msg_state.data = [t, x, xdot, 0.0, 3.0e5, 3.0e5]
        self.msg_ref.data = [t, r] + [0.0] * (len(c.FIELDS[c.REFERENCE]) - 2)
        end = time.monotonic() + TIMEOUT_S

        def done():
            return t in self.cmds and (t in self.mstates or not want_state)
        while not done():
            assert time.monotonic() < end, f'timed out after {TIMEOUT_S:g} s waiting for the MRAC ' \
                                           f'output of t = {t}'
            self.pub_ref.publish(self.msg_ref)
            self.pub_state.publish(self.msg_state)
            resend = time.monotonic() + REOFFER_S
            while time.monotonic() < resend and not done():
                executor.spin_once(timeout_sec=0.02)
        return self.cmds[t], self.mstates.get(t)


def call(executor, send):
    """The answer to the repeatable request ``send()`` makes (sent again if none comes)."""
    return answered(executor, send, TIMEOUT_S)


def set_param(executor, client, name, value, type_=None):
    prm = Parameter(name, type_, value) if type_ is not None else Parameter(name, value=value)
    (result,) = call(executor, lambda: client.set_parameters([prm])).results
    return result


def get_param(executor, client, name):
    (value,) = call(executor, lambda: client.get_parameters([name])).values
    return parameter_value_to_python(value), value.type


@pytest.fixture
def graph(ros_context):
    from rclpy.experimental import EventsExecutor
    executor = EventsExecutor(context=ros_context)
    yield ros_context, executor
    executor.shutdown()


@pytest.mark.ros
def test_mrac_gains_set_live_act_on_the_next_step(graph, tmp_path):
    context, executor = graph
    driver = Driver(context)
    executor.add_node(driver)
    proc = start_node('mrac_controller', [PAPER], log_dir=str(tmp_path))
    try:
        client = AsyncParameterClient(driver, 'mrac_controller')
        spin_until(executor, lambda: client.services_are_ready(), TIMEOUT_S, 'the parameter services')
        spin_until(executor, lambda: (driver.pub_state.get_subscription_count() > 0
                                      and driver.pub_ref.get_subscription_count() > 0
                                      and all(s.get_publisher_count() > 0
                                              for s in driver.subscriptions)),
                   TIMEOUT_S, 'the MRAC topics')
        # the core controller with the node's start-up values, stepped alongside
        model = MracController(core_params.load_params([PAPER])['mrac_controller'])
        dt = 0.001
        # 1 mm below a fixed target, moving (the extended variant does not adapt at rest)
        steps = [(k * dt, -0.001, 0.01, 0.0) for k in range(8)]

        def step(k, want_state=False):
            t, x, xdot, r = steps[k]
            cmd, mstate = driver.step(executor, t, x, xdot, r, want_state)
            expect = model.step(0.0 if k == 0 else dt, x, xdot, 0.0, r, 0.0)
            return cmd, mstate, expect

        for k in range(3):
            cmd, _, expect = step(k)
            assert cmd[1] == pytest.approx(expect.fd, rel=1e-12, abs=1e-12)

        # `ros2 param set /mrac_controller kp 8000`: an INTEGER for a double
        r = set_param(executor, client, 'kp', 8000, Parameter.Type.INTEGER)
        assert r.successful, r.reason
        assert get_param(executor, client, 'kp') == (8000.0, 3)      # PARAMETER_DOUBLE
        unchanged = copy.deepcopy(model)                # what the old kp would have given
        model.set_params({'kp': 8000.0})
        cmd, _, expect = step(3)
        assert cmd[1] == pytest.approx(expect.fd, rel=1e-12, abs=1e-12)
        old = unchanged.step(dt, *steps[3][1:3], 0.0, steps[3][3], 0.0)
        # fd = M (... + kp e): 4000 rad/s^2 more stiffness on e = xm - x
        assert cmd[1] - old.fd == pytest.approx(model.params['mass'] * 4000.0 * expect.e, rel=1e-6)

        # refused, with the parameter and the rule in the reason; nothing changes
        for name, value, words in (('eta', 250.0, ('eta', 'kv')),
                                   ('gamma2', -1.0, ('gamma2', 'range')),
                                   ('kp', 1e300, ('kp', 'range')),
                                   ('mass', 0.0, ('mass', '> 0')),
                                   ('mass', -1.05, ('mass', 'range'))):
            r = set_param(executor, client, name, value)
            assert not r.successful, f'{name} = {value} was accepted'
            for w in words:
                assert w in r.reason, f'{name}: reason {r.reason!r} lacks {w!r}'
        assert get_param(executor, client, 'eta')[0] == 30.0
        cmd, _, expect = step(4)
        assert cmd[1] == pytest.approx(expect.fd, rel=1e-12, abs=1e-12)

        # reset_estimates: the estimates go back to fv_hat0, fcpos_hat0, fcneg_hat0 (0 here)
        _, mstate, expect = step(5, want_state=True)
        fields = c.FIELDS[c.MRAC_STATE]
        before = [mstate[fields.index(n)] for n in ('fv_hat', 'fcpos_hat', 'fcneg_hat')]
        assert any(v != 0.0 for v in before), 'the estimates did not adapt: no test of the reset'
        trigger = driver.create_client(Trigger, '/mrac_controller/reset_estimates')
        assert trigger.wait_for_service(timeout_sec=TIMEOUT_S)
        reply = call(executor, lambda: trigger.call_async(Trigger.Request()))
        assert reply.success and 'fv_hat0' in reply.message
        _, mstate, _ = step(6, want_state=True)
        after = [mstate[fields.index(n)] for n in ('fv_hat', 'fcpos_hat', 'fcneg_hat')]
        assert after == [0.0, 0.0, 0.0]
    finally:
        assert_clean_exit(stop_nodes([proc]))
        retire_node(executor, driver)


def _classes():
    from pneumrac_ros.nodes.force_controller import ForceControllerNode
    from pneumrac_ros.nodes.mrac_controller import MracControllerNode
    from pneumrac_ros.nodes.plant_sim import PlantSim
    from pneumrac_ros.nodes.reference_generator import ReferenceGeneratorNode
    return {'plant_sim': PlantSim, 'force_controller': ForceControllerNode,
            'mrac_controller': MracControllerNode, 'reference_generator': ReferenceGeneratorNode}


def _in_process(context, executor, cls, files=(PAPER,)):
    args = ['--ros-args'] + [a for f in files for a in ('--params-file', str(f))]
    node = cls(context=context, cli_args=args, use_global_arguments=False)
    executor.add_node(node)
    return node


@pytest.mark.ros
def test_other_nodes_refuse_invalid_and_read_only_changes(graph):
    context, executor = graph
    classes = _classes()
    PlantSim, ForceControllerNode = classes['plant_sim'], classes['force_controller']
    ReferenceGeneratorNode = classes['reference_generator']
    client_node = Node('param_test_client', context=context)
    executor.add_node(client_node)
    nodes = [_in_process(context, executor, cls)
             for cls in (PlantSim, ForceControllerNode, ReferenceGeneratorNode)]
    try:
        cases = {
            'reference_generator': [('waveform', 'triangle', False, 'waveform'),
                                    ('amplitude', -0.01, False, 'amplitude'),
                                    ('target', 'force', False, 'target'),        # read-only
                                    ('waveform', 'file', False, 'file'),          # needs a CSV
                                    ('amplitude', 0.02, True, '')],
            'force_controller': [('kappa', -1.0e-6, False, 'kappa'),
                                 ('phi', 0.0, False, 'phi'),
                                 ('area_b', 5.0e-4, False, 'area_b'),             # >= area_a
                                 ('phi', 30, True, '')],                          # integer ok
            'plant_sim': [('mode', 'realtime', False, 'mode'),                    # read-only
                          ('rate_hz', 500.0, False, 'rate_hz'),
                          ('moving_mass', 0.0, False, 'moving_mass'),
                          ('payload_mass', 0.73, True, '')],
        }
        for name, checks in cases.items():
            client = AsyncParameterClient(client_node, name)
            spin_until(executor, client.services_are_ready, TIMEOUT_S, f'{name} parameter services')
            for pname, value, ok, word in checks:
                r = set_param(executor, client, pname, value)
                assert r.successful == ok, f'{name}.{pname} = {value!r}: {r.reason}'
                if not ok:
                    assert word in r.reason, f'{name}.{pname}: reason {r.reason!r}'
        assert nodes[1].params['phi'] == 30.0 and isinstance(nodes[1].params['phi'], float)
        assert nodes[0].params['mode'] == 'lockstep'
    finally:
        for node in nodes + [client_node]:
            retire_node(executor, node)


@pytest.mark.ros
def test_every_params_file_loads_into_the_nodes_as_offline(graph):
    """Each config/*.yaml (and paper.yaml + each scenario) gives the nodes the values the
    offline loader gives, so the lockstep and offline runs start from the same numbers."""
    context, executor = graph
    classes = _classes()
    scenarios = sorted(glob.glob(os.path.join(REPO, 'config', 'scenarios', '*.yaml')))
    combos = [[PAPER]] + [[PAPER, s] for s in scenarios]
    assert len(combos) > 1
    for files in combos:
        expected = core_params.load_params(files)
        for name, cls in classes.items():
            node = _in_process(context, executor, cls, files)
            try:
                assert node.params == expected[name], f'{name} from {files}'
            finally:
                retire_node(executor, node)


@pytest.mark.ros
def test_param_dump_of_each_node_is_a_file_it_accepts_back(graph, tmp_path):
    """What `ros2 param dump /<node>` writes (list_parameters + get_parameters, as YAML)
    starts the same node again with the same values."""
    import yaml
    context, executor = graph
    client_node = Node('param_dump_client', context=context)
    executor.add_node(client_node)
    scenario = core_params.scenario_path('step_60mm_payload')
    try:
        for name, cls in _classes().items():
            node = _in_process(context, executor, cls, (PAPER, scenario))
            values = dict(node.params)
            client = AsyncParameterClient(client_node, name)
            spin_until(executor, client.services_are_ready, TIMEOUT_S, f'{name} parameter services')
            names = sorted(call(executor, lambda: client.list_parameters()).result.names)
            got = call(executor, lambda: client.get_parameters(names)).values
            dump = {name: {'ros__parameters': {n: parameter_value_to_python(v)
                                               for n, v in zip(names, got)}}}
            path = tmp_path / f'{name}.yaml'
            path.write_text(yaml.safe_dump(dump), encoding='utf-8')
            # `ros2 param load` of that file on the running node, read as it reads it (rclpy's
            # parameter_dict_from_yaml_file, which hands a double such as 5e-06 on as a
            # string): every one of the project's own parameters is accepted (structural
            # ones at their running value; rclpy's start_type_description_service is
            # rclpy's, read-only by design)
            loaded = parameter_dict_from_yaml_file(str(path), target_nodes=[name])
            own = [Parameter.from_parameter_msg(msg) for n, msg in loaded.items()
                   if n in core_params.SCHEMA[name]]
            assert any(p.type_ == Parameter.Type.STRING and core_params.SCHEMA[name][p.name].kind
                       == 'double' for p in own) or name not in ('plant_sim', 'force_controller'), \
                'the file no longer has a double that the loader reads as a string: the case is gone'
            results = call(executor, lambda: client.set_parameters(own)).results
            refused = [(p.name, r.reason) for p, r in zip(own, results) if not r.successful]
            assert not refused, f'{name}: {refused}'
            assert node.params == values, name
            retire_node(executor, node)
            again = _in_process(context, executor, cls, (path,))
            try:
                assert again.params == values, name
            finally:
                retire_node(executor, again)
    finally:
        retire_node(executor, client_node)


@pytest.mark.ros
def test_params_files_apply_under_a_namespace(graph):
    """`ros2 run ... --ros-args -r __ns:=/axis1 --params-file config/paper.yaml --params-file
    SCENARIO` (the README's commands): every parameter of every node equals the file's value
    (the files key each node as /**/name, which rcl matches in any namespace)."""
    context, executor = graph
    files = (PAPER, core_params.scenario_path('step_60mm'))
    expected = core_params.load_params(files, namespace='/axis1')
    assert expected['mrac_controller']['gamma2'] == 2000.0
    for name, cls in _classes().items():
        args = ['--ros-args', '-r', '__ns:=/axis1']
        for f in files:
            args += ['--params-file', str(f)]
        node = cls(context=context, cli_args=args, use_global_arguments=False)
        executor.add_node(node)
        try:
            assert node.get_fully_qualified_name() == f'/axis1/{name}'
            assert node.params == expected[name], name
        finally:
            retire_node(executor, node)
