"""Taking the axis over without a jump, and the valve at null when a controller dies.

- Realtime loop of separate processes (plant_sim, force_controller, mrac_controller,
  reference_generator): ``kill -9`` of the MRAC -> the force controller's watchdog on its
  force command puts the valve at null within ``watchdog_s`` and keeps it there; a new MRAC
  takes the axis over from where it stands (no jump). ``kill -9`` of the force controller
  -> the plant's own command watchdog puts the valve at null; the MRAC follows the axis
  while the loop is open, so the new force controller's first commands hold it.
- The emulated device streaming for 3 s with the axis at +10 mm, the composed hardware
  loop started late: the reference starts at the measured position and approaches the
  scenario's first level at the approach speed, the model-following error stays small,
  the first valve commands are near null, no fault.
- A realtime run recorded by a separately started recorder: the bag holds it from its
  first sample.
"""

import math
import os
import signal
import subprocess
import time

import numpy as np
import pytest
from rclpy.experimental import EventsExecutor

from conftest import only_stall_faults
from pneumrac_ros import bags
from pneumrac_ros import contract as c
from pneumrac_ros.core import params as P
from pneumrac_ros.experiments.processes import free_udp_ports
from test_nodes_lockstep import (PAPER, REPO, node_command, node_env, spin_until, start_node,
                                 stop_nodes)

STEP = os.path.join(REPO, 'config', 'scenarios', 'step_60mm.yaml')
REALTIME = os.path.join(REPO, 'config', 'realtime.yaml')
HARDWARE = os.path.join(REPO, 'config', 'hardware.yaml')
WATCHDOG_S = 0.1          # force_controller / mrac_controller watchdog_s, plant command_timeout_s


def _collector(context, topics):
    from pneumrac_ros.nodes.bringup import Collector
    collector = Collector(topics, context=context)
    executor = EventsExecutor(context=context)
    executor.add_node(collector)
    return collector, executor


def _rows(collector, topic):
    return np.array(collector.rows[topic], dtype=float).reshape(-1, len(c.FIELDS[topic]))


def _kill_time(collector, topic, t_heard):
    """The sample time at which the killed node died, as well as this collector can tell.

    ``t_heard`` is the newest state the collector had when the kill was sent; on a busy
    machine the collector (five topics at 1 kHz, in Python) can be a few hundred ms behind
    the plant, so the node lived on past it. Its own last output (``topic``, which only it
    publishes), heard from the backlog afterwards, is the better bound."""
    rows = collector.rows[topic]
    return max(t_heard, rows[-1][0]) if rows else t_heard


def _spin_for(executor, seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.01)


def _assert_no_jump(truth, x_before, who):
    """The first 0.2 s after ``who`` came back: the piston starts where it stood and moves at
    most as a take-over moves it (0.05 m/s, plus a break-away from stiction), never as a
    step would (0.5 m/s and more; the old behaviour)."""
    assert abs(truth[0, 1] - x_before) < 0.002, f'the piston moved while {who} was gone'
    assert np.abs(truth[:, 2]).max() < 0.25, f'the piston jumped when {who} came back'
    assert np.abs(truth[:, 1] - truth[0, 1]).max() < 0.012, f'the piston jumped when {who} came back'


# The reference of the kill -9 test: step_60mm slowed to 7.5 s a level (r steps at 0.5 + 7.5 k s),
# so that no window the test judges meets one of the scenario's own steps.
LEVEL_S = 7.5


@pytest.fixture
def udp_context(ros_domain, monkeypatch):
    """A context, and the nodes this test starts, on Fast DDS's UDP transport only. After a
    participant was SIGKILLed, the shared-memory transport can stall the publishers of its
    peers for a second or so (the loop pauses, and this collector missed force commands);
    the loop's rules hold on either transport, the test's view of them is steadier on UDP
    (README, "Safe under hostile input")."""
    from conftest import context_on
    monkeypatch.setenv('FASTDDS_BUILTIN_TRANSPORTS', 'UDPv4')
    yield from context_on(ros_domain)


@pytest.mark.ros
@pytest.mark.slow
def test_kill_9_of_a_controller_nulls_the_valve_and_a_restart_takes_over(udp_context, tmp_path):
    ros_context = udp_context
    collector, executor = _collector(ros_context, (c.STATE, c.FORCE_CMD, c.VALVE_CMD, c.MRAC_STATE,
                                                   c.PLANT_TRUTH))
    # (a file, not -p: the scenario file's /**/reference_generator section would win over -p)
    slow = tmp_path / 'slow_levels.yaml'
    slow.write_text(f'/**/reference_generator:\n  ros__parameters:\n    frequency: {0.5 / LEVEL_S!r}\n')
    # the controllers as on a real axis (config/hardware.yaml: kv = 100). Table 3's kv = 200
    # keeps about 0.3 ms of delay margin, below this loop of processes' ~1 ms: its slow
    # take-over approach rang, at up to 0.65 m/s with the at-rest rule of 2026-12-21 (4
    # runs; 0.12-0.15 m/s with the one before); with kv = 100 it moves at 0.053-0.055 m/s
    files = [PAPER, STEP, REALTIME, HARDWARE, str(slow)]
    endless = ['-p', 'duration:=0.0']
    procs = {}

    def sample_time_past(t, what):
        spin_until(executor, lambda: collector.latest(c.STATE) > t, 60.0, what)

    try:
        for name in ('force_controller', 'mrac_controller'):
            procs[name] = start_node(name, files, endless, log_dir=tmp_path)
        procs['reference_generator'] = start_node('reference_generator', files, endless,
                                                  log_dir=tmp_path)
        procs['plant_sim'] = start_node('plant_sim', files, endless + ['-p', 'state_subscribers:=4'],
                                        log_dir=tmp_path)
        sample_time_past(3.0, '3 s of the loop (the axis holding +30 mm)')

        # kill -9 the MRAC while the axis holds a level: the valve goes to null
        t_kill = collector.latest(c.STATE)
        procs['mrac_controller'].send_signal(signal.SIGKILL)
        procs['mrac_controller'].wait()
        # (Fast DDS can hold a publisher for a second or so after one of its subscribers was
        # SIGKILLed: the loop then pauses; the rule is in sample time)
        spin_until(executor, lambda: collector.latest(c.VALVE_CMD) > t_kill + 0.7, 30.0,
                   '0.7 s of sample time after the kill')
        t_kill = _kill_time(collector, c.FORCE_CMD, t_kill)
        # (this collector may miss the dead MRAC's last force commands, which the force
        # controller did get: judge by the valve commands alone)
        valve = _rows(collector, c.VALVE_CMD)
        at_null = (valve[:, 2] == 5.0) & (valve[:, 1] == 0.0)
        assert not np.all(at_null), 'the valve never left null'
        last_open = np.flatnonzero(~at_null)[-1]
        t_null = valve[last_open + 1, 0] if last_open + 1 < len(valve) else math.inf
        assert t_null - t_kill < 0.1 + WATCHDOG_S + 0.02, \
            f'the valve was not at null {0.1 + WATCHDOG_S:g} s after the kill (t_kill = {t_kill:.3f} s, ' \
            f'last open command at {valve[last_open, 0]:.3f} s)'
        assert len(valve) - last_open > 300, 'the force controller stopped commanding'

        # the scenario steps to -30 mm while the MRAC is gone; a new MRAC takes the axis over
        # from +30 mm: no jump, and the model approaches r at the take-over speed
        sample_time_past(LEVEL_S + 0.6, 'the step of r while the MRAC is gone')
        x_before = _rows(collector, c.PLANT_TRUTH)[-1, 1]
        n_fd = len(collector.rows[c.FORCE_CMD])
        procs['mrac_controller'] = start_node('mrac_controller', files, endless, log_dir=tmp_path)
        # (120 s: in two runs of the whole suite, one of them beside a CPU hog, this waited
        # more than 60 s; the killed MRAC's ghost, a publisher of the same topic, stays in
        # the graph until its lease ends, and the loop pauses for seconds meanwhile)
        spin_until(executor, lambda: len(collector.rows[c.FORCE_CMD]) > n_fd + 1000, 120.0,
                   '1 s of the new MRAC')
        truth = _rows(collector, c.PLANT_TRUTH)
        # when the valve left null (the new MRAC's first commands may reach the force
        # controller before this collector has matched the new publisher)
        valve = _rows(collector, c.VALVE_CMD)
        t_resume = valve[(valve[:, 0] > t_null) & (valve[:, 2] != 5.0), 0][0]
        assert t_resume + 2.0 < 2 * LEVEL_S + 0.5, \
            f'the new MRAC took until t = {t_resume:.3f} s to start: the next step of r is in its window'
        first = truth[(truth[:, 0] >= t_resume) & (truth[:, 0] < t_resume + 0.2)]
        _assert_no_jump(first, x_before, 'the MRAC')
        # the axis closes the 60 mm gap to the reference at the take-over speed (peaks of
        # 2-3 times that as it slips from stiction at this low speed; a step moves at 1 m/s) and
        # arrives: 1.2 s at 0.05 m/s, 0.1 s of ramps, time to settle
        p = P.defaults('mrac_controller')
        spin_until(executor, lambda: collector.latest(c.PLANT_TRUTH) > t_resume + 2.0, 30.0,
                   '2 s of the take-over')
        truth = _rows(collector, c.PLANT_TRUTH)
        approach = truth[(truth[:, 0] >= t_resume) & (truth[:, 0] < t_resume + 2.0)]
        assert np.abs(approach[:, 2]).max() < 5.0 * p['takeover_velocity'], \
            f'the take-over moved the axis at {np.abs(approach[:, 2]).max():.3f} m/s'
        assert abs(approach[-1, 1] + 0.03) < 5e-4, f'the take-over ended at {approach[-1, 1] * 1e3:.2f} mm'
        # and the MRAC's model-following error as this collector heard it (it may match the
        # new MRAC's publisher seconds late): the force loop, at null for seconds, needs a
        # moment to build up force and the fresh estimates start from zero: a few mm at worst
        mstate = _rows(collector, c.MRAC_STATE)
        resumed = mstate[(mstate[:, 0] >= t_resume) & (mstate[:, 0] < t_resume + 2.0)]
        assert np.abs(resumed[:, 4]).max(initial=0.0) < 0.005, \
            f'model-following error after the take-over: {np.abs(resumed[:, 4]).max() * 1e3:.2f} mm'

        # kill -9 the force controller while the axis holds +30 mm (the step of r at 15.5 s
        # settled): the plant's own watchdog puts the valve at null
        sample_time_past(2 * LEVEL_S + 1.5, 'the axis holding +30 mm again')
        procs['force_controller'].send_signal(signal.SIGKILL)
        procs['force_controller'].wait()
        t_kill = collector.latest(c.STATE)
        spin_until(executor, lambda: collector.latest(c.PLANT_TRUTH) > t_kill + 0.7, 30.0,
                   '0.7 s of sample time after the kill')
        t_kill = _kill_time(collector, c.VALVE_CMD, t_kill)
        truth = _rows(collector, c.PLANT_TRUTH)
        later = truth[truth[:, 0] > t_kill + WATCHDOG_S + 0.1]
        assert len(later) > 200 and np.abs(later[:, 7]).max() < 0.02, 'the spool is not at null'
        x_before = truth[-1, 1]
        n_valve = len(collector.rows[c.VALVE_CMD])
        procs['force_controller'] = start_node('force_controller', files, endless, log_dir=tmp_path)
        spin_until(executor, lambda: len(collector.rows[c.VALVE_CMD]) > n_valve + 1000, 60.0,
                   '1 s of the new force controller')
        truth = _rows(collector, c.PLANT_TRUTH)
        # when the new force controller took over: its first command this collector heard,
        # or, if the collector matched its publisher late, the spool leaving null (the plant's
        # truth; at rest on r its commands may well stay near null)
        valve = _rows(collector, c.VALVE_CMD)
        t_resume = min(valve[valve[:, 0] > t_kill + 0.7, 0].min(initial=math.inf),
                       truth[(truth[:, 0] > t_kill + 0.7) & (np.abs(truth[:, 7]) > 0.02), 0].min(initial=math.inf))
        assert t_resume + 0.2 < 3 * LEVEL_S + 0.5, \
            f'the new force controller took until t = {t_resume:.3f} s to start: the next step of r is in its window'
        first = truth[(truth[:, 0] >= t_resume) & (truth[:, 0] < t_resume + 0.2)]
        _assert_no_jump(first, x_before, 'the force loop')
    finally:
        result = stop_nodes(list(procs.values()))
        executor.shutdown()
        collector.destroy_node()
    for name in ('plant_sim', 'reference_generator'):
        assert 'Traceback' not in result[name][1], result[name][1][-2000:]


@pytest.mark.ros
@pytest.mark.slow
def test_composed_loop_takes_over_a_streaming_device_without_a_jump(ros_domain, tmp_path):
    bridge_port, device_port = free_udp_ports(2)
    start_at = tmp_path / 'start_at_plus_10mm.yaml'
    start_at.write_text('/**/plant_sim:\n  ros__parameters:\n    initial_position: 0.01\n')
    env = node_env()
    emu = subprocess.Popen(node_command('pneumrac') + [
        'emulate-device', '--params', PAPER, '--params', str(start_at), '--quiet',
        '--bind', f'127.0.0.1:{device_port}', '--bridge', f'127.0.0.1:{bridge_port}'],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    bag = tmp_path / 'bag'
    try:
        time.sleep(3.0)                      # the device has been streaming for a while
        loop = subprocess.run(node_command('pneumrac') + [
            'bringup', '--hardware', '--scenario', 'step_60mm', '--duration', '4.0', '--bag', str(bag),
            '--ros-args', '-p', f'hardware_bridge:bind_port:={bridge_port}',
            '-p', f'hardware_bridge:device_port:={device_port}'],
            env=env, capture_output=True, text=True, timeout=90)
    finally:
        emu.send_signal(signal.SIGINT)
        emu.communicate(timeout=10)
    assert loop.returncode == 0, loop.stderr[-3000:]
    if only_stall_faults(loop.stderr):
        pytest.skip('the machine stalled (a watchdog fault), the take-over could not be judged: '
                    + loop.stderr[-1500:])
    assert 'FAULT' not in loop.stderr, loop.stderr[-3000:]
    data = bags.first_row_per_t(bags.read_bag(str(bag)).arrays)
    state, ref = data[c.STATE], data[c.REFERENCE]
    mstate, valve = data[c.MRAC_STATE], data[c.VALVE_CMD]
    x0 = state[state[:, 0] == ref[0, 0], 1][0]
    assert abs(x0 - 0.01) < 0.001, 'the axis did not stand at +10 mm'
    assert ref[0, 1] == x0, 'the reference did not start at the measured position'
    p = P.defaults('reference_generator')
    speed = np.abs(np.diff(ref[:, 1]) / np.diff(ref[:, 0]))
    approach = ref[:, 0] < ref[0, 0] + 0.9         # 40 mm at 0.05 m/s, 0.1 s of ramps
    assert speed[approach[1:]].max() <= p['approach_velocity'] * 1.01
    # a 40 mm move from rest at 0.05 m/s: the piston breaks away from stiction (about 1 mm
    # behind the model at worst); the step it replaces gave 13 mm
    assert np.abs(mstate[mstate[:, 0] < ref[0, 0] + 1.0, 4]).max() < 0.002, \
        'the model-following error of the take-over'
    # the new controllers' first commands hold the axis where it stands: those of the first
    # 20 ms of the device's time (a start-up stall of the process, 20-140 ms here, may leave
    # only the first: the commands after it answer the approach, already under way)
    first = valve[valve[:, 0] < valve[0, 0] + 0.02, 2]
    assert np.abs(first - 5.0).max() < 0.5, f'the first valve commands are not near null: {first}'
    assert np.abs(ref[(ref[:, 0] > ref[0, 0] + 0.95) & (ref[:, 0] < ref[0, 0] + 1.3), 1] + 0.03).max() < 1e-9


@pytest.mark.ros
@pytest.mark.slow
def test_a_realtime_run_is_recorded_from_its_first_sample(ros_domain, tmp_path):
    bag = tmp_path / 'bag'
    env = node_env()
    recorder = subprocess.Popen(node_command('bag_recorder') + [
        '--ros-args', '-p', f'path:={bag}', '-p', 'mode:=realtime'],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        loop = subprocess.run(node_command('pneumrac') + [
            'bringup', '--realtime', '--no-bag', '--duration', '2.0', '--ros-args',
            '-p', 'axis:observers:=1'], env=env, capture_output=True, text=True, timeout=90)
        assert loop.returncode == 0, loop.stderr[-3000:]
    finally:
        recorder.send_signal(signal.SIGINT)
        recorder.communicate(timeout=20)
    data = bags.read_bag(str(bag)).arrays
    for topic in (c.STATE, c.VALVE_CMD, c.REFERENCE, c.FORCE_CMD):
        assert data[topic][0, 0] == 0.0, f'{topic} recorded from t = {data[topic][0, 0]}'
    assert len(bags.first_row_per_t(data)[c.STATE]) == 2001
