"""The closed loop through the real nodes in lockstep: equal to the offline core run.

- Four separate OS processes (the console scripts, ``--ros-args --params-file
  config/paper.yaml --params-file config/scenarios/step_60mm.yaml``) run step_60mm
  for RUN_S of sample time; a collector node in the test process records the
  topics. What it received must equal ``core.runner.run`` of the same scenario
  (x to within 1e-9 m; in fact bit for bit), and meet the paper's steady-state
  error. A second run, started in another order, gives the same data.
- The same in one process: ``pneumrac bringup`` (``nodes.bringup.main``) with
  ``--bag``, read back with ``pneumrac_ros.bags``.

The helpers at the top (how to start a node, stop it, spin until) are shared by
test_nodes_params.py and test_nodes_robustness.py.
"""

import gc
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from pneumrac_ros import contract as c
from pneumrac_ros.core import params as core_params
from pneumrac_ros.core import runner

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NODES = ('plant_sim', 'force_controller', 'mrac_controller', 'reference_generator')
MODULES = {name: f'pneumrac_ros.nodes.{name}' for name in NODES}
RUN_S = 6.5                      # >= 6 s of sample time; three 2 s levels of step_60mm
PAPER = os.path.join(REPO, 'config', 'paper.yaml')
TOL_M = 1e-9


# ----------------------------------------------------------------------------- shared helpers

def node_command(name):
    """The console script of node ``name`` if installed (next to this Python or on PATH),
    else ``python -m pneumrac_ros.nodes.<name>``."""
    here = os.path.join(os.path.dirname(sys.executable), name)
    script = here if os.access(here, os.X_OK) else shutil.which(name)
    return [script] if script else [sys.executable, '-m', MODULES[name]]


def node_env():
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONPATH'] = REPO + os.pathsep + env.get('PYTHONPATH', '')
    env['PYTHONUNBUFFERED'] = '1'
    assert 'ROS_DOMAIN_ID' in env and 'ROS_LOG_DIR' in env, 'use the ros_domain fixture'
    return env


def start_node(name, params_files, extra_args=(), log_dir=None):
    """Start one node as its own OS process with ``--ros-args --params-file ...``."""
    args = node_command(name) + ['--ros-args']
    for f in params_files:
        args += ['--params-file', str(f)]
    args += list(extra_args)
    out = open(os.path.join(log_dir, f'{name}.log'), 'w+') if log_dir else subprocess.DEVNULL
    proc = subprocess.Popen(args, env=node_env(), cwd=REPO, stdout=out, stderr=subprocess.STDOUT)
    proc.log = out
    proc.node_name = name
    return proc


def stop_nodes(procs, timeout=10.0):
    """SIGINT every process, as Ctrl-C does; return {name: (returncode, output)}."""
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    result = {}
    for p in procs:
        try:
            p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            # a hung node: SIGABRT makes faulthandler (enabled by the EventsExecutor) print
            # every thread's Python stack into its log before it dies
            p.send_signal(signal.SIGABRT)
            try:
                p.wait(timeout=3.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        text = ''
        if hasattr(p.log, 'seek'):
            p.log.seek(0)
            text = p.log.read()
            p.log.close()
        result[p.node_name] = (p.returncode, text)
    return result


def assert_clean_exit(result):
    for name, (code, text) in result.items():
        assert code == 0, f'{name} exited with {code}:\n{text[-3000:]}'
        assert 'Traceback' not in text, f'{name} printed a traceback:\n{text[-3000:]}'


def spin_until(executor, done, timeout, what='condition'):
    end = time.monotonic() + timeout
    while not done():
        if time.monotonic() > end:
            pytest.fail(f'timed out after {timeout:g} s waiting for {what}')
        executor.spin_once(timeout_sec=0.02)


def answered(executor, send, timeout, what='a service reply', attempts=3):
    """The answer to a repeatable request, made by ``send()`` (which returns its future),
    sent again (``attempts`` in all, ``timeout`` each) when no answer comes.

    A client that sees the server (``services_are_ready``) has matched the server's request
    reader, not that the server has matched the client's response reader; until it has,
    Fast DDS drops the response (ros2/rmw_fastrtps#390) and only a new request is answered.
    Seen in CI: a set_parameters to a process busy starting five nodes, unanswered for 30 s.
    """
    for attempt in range(attempts):
        future = send()
        end = time.monotonic() + timeout
        while not future.done() and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.02)
        if future.done():
            return future.result()
        future.cancel()
    pytest.fail(f'no answer to {attempts} requests of {timeout:g} s each: {what}')


def retire_node(executor, node):
    """Take ``node`` out of a running executor and destroy it.

    rclpy's EventsExecutor runs a timer event queued before ``remove_node`` even after
    it (its timers thread posts events to the queue; seen on a loaded machine: a
    destroyed node's watchdog timer fired and raised InvalidHandle in the next
    spin). So the queue is drained while the node's entities are still valid."""
    executor.remove_node(node)
    end = time.monotonic() + 0.05
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.01)
    node.destroy_node()


def offline(files, duration):
    params = core_params.load_params(files)
    return runner.run(params, duration=duration)


def upto(arrays, t_end):
    return {k: a[a[:, 0] <= t_end + 1e-9] for k, a in arrays.items()}


def scenario_files():
    return [PAPER, core_params.scenario_path('step_60mm')]


# ----------------------------------------------------------------------------- four processes

COLLECT = (c.STATE, c.REFERENCE, c.FORCE_CMD, c.VALVE_CMD, c.MRAC_STATE)
OUTPUTS = {'plant_sim': (c.STATE,), 'force_controller': (c.VALVE_CMD,),
           'mrac_controller': (c.FORCE_CMD, c.MRAC_STATE), 'reference_generator': (c.REFERENCE,)}


def run_four_processes(tmp_path, order):
    """Run step_60mm as four processes started in ``order``; return
    (received arrays up to RUN_S, topics complete by construction, exits, wall s).

    A new participant can take a second or more to be discovered on a busy 2-core
    machine. So after starting each node but the last, the test waits until its
    collector hears that node's topics; the loop cannot start before the last node is
    up (the plant steps only once the valve command for state_0 has come back through
    the whole loop), so those topics are received from t = 0. The plant counts the
    collector among its state subscribers (``state_subscribers`` 4, as the README says
    for an observer that must not miss t = 0), so its state is complete too when it
    starts last; the last node's other topics may miss their first samples (that is
    the observer's start-up, not the loop's: the collector hears a new participant a
    second or more late on a busy machine, and a lockstep run of 2000 steps/s is a
    third through RUN_S by then).
    """
    import rclpy
    from rclpy.context import Context
    from rclpy.experimental import EventsExecutor

    from pneumrac_ros.nodes.bringup import Collector

    observed = tmp_path / 'observed.yaml'
    observed.write_text('/**/plant_sim:\n  ros__parameters:\n    state_subscribers: 4\n')
    files = scenario_files() + [observed]
    context = Context()
    rclpy.init(context=context, domain_id=int(os.environ['ROS_DOMAIN_ID']))
    collector = Collector(COLLECT, context=context)
    executor = EventsExecutor(context=context)
    executor.add_node(collector)
    procs = []
    gc.disable()        # no collector pause while the samples stream in
    try:
        for name in order:
            procs.append(start_node(name, files, log_dir=str(tmp_path)))
            if name != order[-1]:
                spin_until(executor, lambda: set(OUTPUTS[name]) <= set(collector.matched()), 30.0,
                           f'the topics of {name}')
        spin_until(executor, lambda: min(collector.latest(t) for t in COLLECT) >= 0.0, 30.0,
                   'the first samples')
        t0 = time.monotonic()
        spin_until(executor, lambda: min(collector.latest(t) for t in COLLECT) >= RUN_S, 60.0,
                   f'{RUN_S} s of sample time on every topic')
        wall = time.monotonic() - t0
    finally:
        gc.enable()
        exits = stop_nodes(procs)
        executor.shutdown()
        collector.destroy_node()
        context.try_shutdown()
    complete = sorted({c.STATE, *(t for n in order[:-1] for t in OUTPUTS[n])})
    return upto(collector.arrays(), RUN_S), complete, exits, wall


def assert_complete(arrays, topics):
    n = int(round(RUN_S * 1000)) + 1
    for topic in topics:
        k = np.round(arrays[topic][:, 0] * 1000).astype(int)
        missing = sorted(set(range(n)) - set(k.tolist()))
        assert not missing, (f'{topic}: the collector missed {len(missing)} of {n} samples, '
                             f'at k = {missing[:20]}')


def assert_equal_where_received(arrays, ref, topics, atol):
    """Every received row equals the offline row of the same sample time."""
    for topic in topics:
        got = arrays[topic]
        k = np.round(got[:, 0] * 1000).astype(int)
        assert len(got) > 0.5 * len(ref[topic]) and k[-1] == len(ref[topic]) - 1, \
            f'{topic}: only {len(got)} samples up to t = {got[-1, 0]}'
        np.testing.assert_allclose(got, ref[topic][k], rtol=0.0, atol=atol, err_msg=topic)


@pytest.fixture(scope='module')
def four_process_runs(tmp_path_factory):
    """step_60mm in four processes, twice, in opposite start orders, each on its own domain."""
    from conftest import next_domain_id
    mp = pytest.MonkeyPatch()
    try:
        runs = []
        for order in (NODES, tuple(reversed(NODES))):
            mp.setenv('ROS_DOMAIN_ID', str(next_domain_id()))
            runs.append(run_four_processes(tmp_path_factory.mktemp('four'), order))
    finally:
        mp.undo()
    return runs, offline(scenario_files(), RUN_S)


@pytest.mark.ros
@pytest.mark.slow
def test_four_processes_equal_the_offline_run(four_process_runs):
    """plant_sim started first, reference_generator last."""
    (arrays, complete, exits, wall), _second = four_process_runs[0]
    ref = four_process_runs[1]
    assert_clean_exit(exits)
    assert c.STATE in complete
    assert_complete(arrays, complete)
    x_err = np.max(np.abs(arrays[c.STATE][:, 1] - ref[c.STATE][:, 1]))
    assert x_err < TOL_M, f'max |x_ros - x_offline| = {x_err:.3g} m over all steps'
    # and every field of every topic (Pa and N too) equal to rounding: in fact bit for bit
    assert_equal_where_received(arrays, ref, COLLECT, atol=0.0)
    print(f'four processes: {RUN_S * 1000 / wall:.0f} lockstep steps/s with the collector')


@pytest.mark.ros
@pytest.mark.slow
def test_four_processes_are_deterministic_in_any_start_order(four_process_runs):
    """reference_generator started first, plant_sim last: the same data."""
    (first, first_complete, _, _), (second, complete, exits, _) = four_process_runs[0]
    ref = four_process_runs[1]
    assert_clean_exit(exits)
    assert_complete(second, complete)
    assert_equal_where_received(second, ref, COLLECT, atol=0.0)
    # each run's last-started node may have been heard late by the collector (the
    # observer's start-up, not the loop's): compare the runs topic by topic on every
    # sample both received, and in full where both runs heard the topic from t = 0
    for topic in COLLECT:
        k1 = np.round(first[topic][:, 0] * 1000).astype(int)
        k2 = np.round(second[topic][:, 0] * 1000).astype(int)
        both, i1, i2 = np.intersect1d(k1, k2, return_indices=True)
        assert len(both) > 0.5 * (int(round(RUN_S * 1000)) + 1), f'{topic}: {len(both)} common samples'
        np.testing.assert_array_equal(second[topic][i2], first[topic][i1], err_msg=topic)
    for topic in set(complete) & set(first_complete):
        np.testing.assert_array_equal(second[topic], first[topic], err_msg=topic)


@pytest.mark.ros
@pytest.mark.slow
def test_four_processes_reach_the_steady_state_error(four_process_runs):
    from pneumrac_ros.analysis.metrics import compute_metrics
    (arrays, _, _, _), _ = four_process_runs[0]
    sse = compute_metrics(arrays)['steady_state_error_mm']
    assert sse is not None
    assert sse < 0.05, f'steady_state_error_mm = {sse:.4f} from the topics (paper: < 0.05)'


# ----------------------------------------------------------------------------- one process

@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize('scenario,duration', [('step_60mm', RUN_S), ('force_1hz', 1.0)])
def test_bringup_one_process_equals_the_offline_run(ros_domain, tmp_path, capfd, scenario, duration):
    """All nodes in one process (``pneumrac bringup``), recorded to a bag: bit for bit the
    offline run, every topic; force_1hz drives the force loop without the MRAC."""
    from pneumrac_ros import bags
    from pneumrac_ros.nodes import bringup
    bag = tmp_path / 'bag'
    code = bringup.main(['--params', PAPER, '--scenario', scenario, '--duration', str(duration),
                         '--bag', str(bag)])
    assert code == 0
    data = bags.read_bag(str(bag))
    arrays = bags.first_row_per_t(data.arrays)      # a re-offered step is in the bag twice
    ref = offline([PAPER, core_params.scenario_path(scenario)], duration)
    assert sorted(arrays) == sorted(ref)
    for topic in ref:
        np.testing.assert_array_equal(arrays[topic], ref[topic], err_msg=topic)
    assert (bag / 'metadata.yaml').is_file()
    err = capfd.readouterr().err
    assert 'bag written' in err and 'run over' in err
    # the bag is bag_recorder's, which also listens to /parameter_events (no change here)
    assert '[bag_recorder]: closed' in err and '"/parameter_events": 0' in err


@pytest.mark.ros
def test_bringup_realtime_mode_runs_on_the_wall_clock(ros_domain, tmp_path, capfd):
    """plant_sim in realtime mode: a 1 kHz steady timer; the run takes its duration in wall
    time and (nearly) every state gets its valve command within its cycle."""
    from pneumrac_ros import bags
    from pneumrac_ros.nodes import bringup
    bag = tmp_path / 'bag'
    t0 = time.monotonic()
    code = bringup.main(['--params', PAPER, '--realtime', '--duration', '1.0', '--bag', str(bag)])
    wall = time.monotonic() - t0
    assert code == 0
    assert wall >= 1.0
    arrays = bags.first_row_per_t(bags.read_bag(str(bag)).arrays)
    t_state = arrays[c.STATE][:, 0]
    assert len(t_state) == 1001 and t_state[-1] == pytest.approx(1.0)
    answered = np.isin(t_state, arrays[c.VALVE_CMD][:, 0]).mean()
    assert answered > 0.9, f'only {answered:.1%} of the states got a valve command'


@pytest.mark.ros
def test_bringup_refuses_a_bad_params_file(ros_domain, tmp_path, capfd):
    from pneumrac_ros.nodes import bringup
    bad = tmp_path / 'bad.yaml'
    bad.write_text('mrac_controller:\n  ros__parameters:\n    eta: 300.0\n')
    assert bringup.main(['--params', PAPER, '--scenario', str(bad)]) == 2
    assert 'eta' in capfd.readouterr().err
    assert bringup.main(['--params', PAPER, '--bag', str(tmp_path)]) == 2
    assert 'already exists' in capfd.readouterr().err
