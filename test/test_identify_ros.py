"""``pneumrac identify --ros``: the axis_identifier node against the plant sides, as processes.

- Lockstep: a separately started ``plant_sim`` (a plant drawn at random, which the
  identifier is not told about: it gets config/paper.yaml) and the ``axis_identifier``
  executable give the same params file, value for value, as the offline identification
  of that plant.
- The controllers accept every value: the real force_controller and mrac_controller nodes
  start with paper.yaml, the scenario and the written file, and hold its values.
- A stale state: the plant frozen mid-run (SIGSTOP) -> the node stops the experiment at
  the null with the reason, writes nothing and exits 1.
- The hardware side: ``hardware_bridge`` + ``pneumrac emulate-device``, realtime, under
  SCHED_RR where permitted: the run completes and writes a file the controllers accept
  (when other work kept the CPUs busy and the realtime loop was starved, a stop is
  reported as a skip with its numbers, as test_hw_bridge.py does).
"""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

from pneumrac_ros.core import params as P
from pneumrac_ros.experiments import identification as X
from pneumrac_ros.experiments.processes import free_udp_ports
from test_hw_bridge import BRIDGE_RT_PRIORITY, BUSY_LIMIT, HARDWARE, RT, Contention, Processes
from test_nodes_lockstep import PAPER, REPO, node_env, retire_node


pytestmark = pytest.mark.ros

STEP = os.path.join(REPO, 'config', 'scenarios', 'step_60mm.yaml')
RUN_TIMEOUT_S = 150.0


def _plant_file(path, plant, **extra):
    """A params file holding this plant for plant_sim (and the loop-wide keys in ``extra``)."""
    body = {name: plant[name] for name in X.TOLERANCES}
    body.update(noise_seed=plant['noise_seed'], duration=0.0, state_subscribers=1, **extra)
    path.write_text(yaml.safe_dump({'/**/plant_sim': {'ros__parameters': body}}))
    return str(path)


@pytest.fixture(scope='module')
def drawn(tmp_path_factory):
    """A plant drawn at random, its params file, and its offline identification's file."""
    folder = tmp_path_factory.mktemp('identify')
    base = P.load_params([PAPER])['plant_sim']
    plant = X.draw_plant(np.random.default_rng(11), base)
    plant_file = _plant_file(folder / 'plant.yaml', plant)
    offline = folder / 'offline.yaml'
    from pneumrac_ros import cli
    assert cli.main(['identify', '--params', PAPER, '--params', plant_file, '--out', str(offline)]) == 0
    return plant, plant_file, offline


def _data(path):
    """The params file without its comments: what the nodes read."""
    return [line.split('#')[0].rstrip() for line in path.read_text().splitlines()
            if not line.startswith('#')]


def _start(name, args, log_path, prefix=()):
    here = os.path.join(os.path.dirname(sys.executable), name)
    exe = [here] if os.access(here, os.X_OK) else [sys.executable, '-m', f'pneumrac_ros.nodes.{name}']
    log = open(log_path, 'w+')
    proc = subprocess.Popen([*prefix, *exe, '--ros-args', *args], env=node_env(), cwd=REPO,
                            stdout=log, stderr=subprocess.STDOUT)
    proc.log = log
    return proc


def _text(proc):
    proc.log.seek(0)
    return proc.log.read()


def _stop(*procs):
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGCONT)
            p.send_signal(signal.SIGINT)
    for p in procs:
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def _lockstep(plant_file, out, folder):
    """plant_sim with the plant of ``plant_file`` and the identifier told only paper.yaml,
    each its own process: (plant_sim, axis_identifier)."""
    sim = _start('plant_sim', ['--params-file', PAPER, '--params-file', plant_file],
                 folder / 'plant_sim.log')
    ident = _start('axis_identifier', ['--params-file', PAPER, '-p', f'out:={out}'],
                   folder / 'axis_identifier.log')
    return sim, ident


def test_lockstep_against_a_separate_plant_sim_equals_the_offline_run(drawn, ros_domain, tmp_path):
    plant, plant_file, offline = drawn
    out = tmp_path / 'ros.yaml'
    sim, ident = _lockstep(plant_file, out, tmp_path)
    try:
        code = ident.wait(timeout=RUN_TIMEOUT_S)
    finally:
        _stop(ident, sim)
    text = _text(ident)
    assert code == 0, text[-3000:]
    assert 'Traceback' not in text and 'experiment done' in text
    assert _data(out) == _data(offline)
    assert yaml.safe_load(out.read_text()) == yaml.safe_load(offline.read_text())


def test_the_controllers_accept_every_value_written(drawn, ros_context):
    """The real nodes, with paper.yaml, a scenario and the file last, hold its values."""
    from rclpy.experimental import EventsExecutor

    from pneumrac_ros.nodes.force_controller import ForceControllerNode
    from pneumrac_ros.nodes.mrac_controller import MracControllerNode
    _, _, offline = drawn
    written = yaml.safe_load(offline.read_text())
    executor = EventsExecutor(context=ros_context)
    files = (PAPER, STEP, str(offline))
    args = ['--ros-args'] + [a for f in files for a in ('--params-file', f)]
    try:
        for cls, key in ((ForceControllerNode, 'force_controller'), (MracControllerNode, 'mrac_controller')):
            node = cls(context=ros_context, cli_args=args, use_global_arguments=False)
            executor.add_node(node)
            try:
                section = written[f'/**/{key}']['ros__parameters']
                assert section and all(node.params[k] == v for k, v in section.items()), key
                assert node.get_parameter('mode').value == 'lockstep'
            finally:
                retire_node(executor, node)
    finally:
        executor.shutdown()


def test_a_stale_state_stops_the_node_at_the_null(drawn, ros_domain, tmp_path):
    _, plant_file, _ = drawn
    out = tmp_path / 'never.yaml'
    sim, ident = _lockstep(plant_file, out, tmp_path)
    try:
        end = time.monotonic() + 60.0
        while 'the experiment begins' not in _text(ident):
            assert time.monotonic() < end and ident.poll() is None, _text(ident)[-2000:]
            time.sleep(0.1)
        time.sleep(1.0)
        sim.send_signal(signal.SIGSTOP)
        code = ident.wait(timeout=30.0)
    finally:
        _stop(ident, sim)
    text = _text(ident)
    assert code == 1, text[-3000:]
    assert 'stale state: no new state for' in text and 'nothing written' in text
    assert not out.exists()


def _identify_on_the_emulator(folder, domain):
    """One identification run through the bridge on the emulated device: (exit code, the
    identifier's log, the bridge's log, the share of the CPUs other work used, tails)."""
    procs = Processes(str(folder), domain)
    ports = free_udp_ports(2)
    out = folder / 'hw.yaml'
    busy = Contention(procs)
    other = 0.0
    try:
        procs.node('bridge', 'hardware_bridge', '--params-file', HARDWARE, '-p', f'bind_port:={ports[0]}',
                   '-p', f'device_port:={ports[1]}', rt=BRIDGE_RT_PRIORITY)
        ident = procs.node('axis_identifier', 'axis_identifier', '--params-file', PAPER,
                           '--params-file', HARDWARE, '-p', f'out:={out}', rt=True)
        end = time.monotonic() + 60.0
        while 'waiting for' not in procs.log('axis_identifier') or 'waiting' not in procs.log('bridge'):
            assert time.monotonic() < end, procs.tails()
            time.sleep(0.2)
        time.sleep(2.0)                     # the last endpoint matches settle
        busy.start()
        procs.emulator('emulator', '--bind', f'127.0.0.1:{ports[1]}', '--bridge', f'127.0.0.1:{ports[0]}',
                       '--params', PAPER, '--scenario', 'step_60mm', '--quiet', rt=True)
        code = ident.wait(timeout=RUN_TIMEOUT_S)
        other = busy.fraction()
    finally:
        procs.stop_all()
    return code, procs.log('axis_identifier'), procs.log('bridge'), other, procs.tails()


def test_hardware_bridge_with_the_emulated_device_writes_a_usable_file(tmp_path, ros_domain):
    # The machine not running a process for ~0.1 s is no fault of the identification: the
    # state stopped coming, the identifier's commands did (the bridge's command_timeout_s
    # fault, which the identifier then meets as no motion), or the bridge's own safety
    # loop was not run for longer than sensor_timeout_s (it says so: "stalled"; seen in
    # full runs on this 2-core VM even under SCHED_RR). Such a run is tried once more.
    for attempt in (1, 2):
        folder = tmp_path / f'attempt{attempt}'
        folder.mkdir()
        code, text, bridge_log, other, tails = _identify_on_the_emulator(folder, ros_domain)
        stalled = 'stalled' in bridge_log
        starved = stalled or 'stale state' in text or 'command_timeout' in bridge_log
        if code == 0 or not starved:
            break
    if code != 0 and starved and (stalled or other > BUSY_LIMIT):
        pytest.skip(f'machine busy twice (other work used {other:.0%} of the CPUs; SCHED_RR: {RT}): the '
                    f'realtime run was starved: {text.splitlines()[-1]}')
    assert code == 0, tails
    out = folder / 'hw.yaml'
    values = P.load_params([PAPER, STEP, HARDWARE, str(out)])
    assert values['mrac_controller']['mass'] == pytest.approx(1.05, rel=0.05)
    assert values['force_controller']['valve_max_area'] == pytest.approx(5.66e-6, rel=0.1)
    assert values['force_controller']['valve_null_offset'] == pytest.approx(0.0, abs=0.02)
    assert values['mrac_controller']['kv'] == 100.0       # hardware.yaml's, kept
