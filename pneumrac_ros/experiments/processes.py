"""Run a scenario on the nodes as separate OS processes and record what they publish.

This is the ROS column of ``pneumrac report`` / ``pneumrac demo``: plant_sim,
force_controller, mrac_controller (not for a force scenario) and
reference_generator each start as their own process, exactly as a user starts
them (``<executable> --ros-args --params-file paper.yaml --params-file SCENARIO``),
in lockstep mode; a collector node in this process subscribes to every contract
topic and the result is written as a rosbag2 bag.

Start order matters only to the observer: the collector must have matched a
node's publishers before that node's first message. So the controllers and the
reference generator start first, each once the collector hears the previous
one's topics, and plant_sim last, waiting for the collector as one more state
subscriber (``state_subscribers``): the loop cannot step before that, so every
topic is recorded from t = 0. The run ends when plant_sim reaches the scenario
duration and exits.
"""

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time

from .. import bags
from .. import contract as c
from ..core import params as core_params
from ..core.errors import PneumracError
from ..core.runner import published_topics

ORDER = ('force_controller', 'mrac_controller', 'reference_generator', 'plant_sim')
OUTPUTS = {'force_controller': (c.VALVE_CMD, c.FORCE_STATE),
           'mrac_controller': (c.FORCE_CMD, c.MRAC_STATE),
           'reference_generator': (c.REFERENCE, c.FORCE_CMD)}  # r, or fd in a force scenario


class RosRunError(PneumracError):
    """A ROS run that could not be made (a node failed, nothing was received)."""


def node_command(name):
    """The installed console script next to this Python (or on PATH), else ``python -m``."""
    here = os.path.join(os.path.dirname(sys.executable), name)
    script = here if os.access(here, os.X_OK) else shutil.which(name)
    return [script] if script else [sys.executable, '-m', f'pneumrac_ros.nodes.{name}']


def free_udp_ports(n):
    """``n`` distinct UDP ports on 127.0.0.1 free right now (bound together, then released),
    for a bridge and its emulator in a test or benchmark run."""
    socks = []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(('127.0.0.1', 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def _env():
    env = dict(os.environ)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env.setdefault('ROS_LOG_DIR', os.path.join(tempfile.gettempdir(), 'pneumrac_ros_logs'))
    env['PYTHONUNBUFFERED'] = '1'
    pkg_root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env['PYTHONPATH'] = pkg_root + os.pathsep + env.get('PYTHONPATH', '')
    return env


def stop_processes(procs, timeout=10.0):
    """SIGINT every running process, as Ctrl-C does; kill what has not exited after ``timeout``."""
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    for p in procs:
        try:
            p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def run_scenario_to_bag(scenario, bag_dir, duration=None, params_file=None, timeout_s=None):
    """Run ``scenario`` on separately started nodes; write the topics to ``bag_dir``; return it.

    ``duration`` (s of sample time) overrides the scenario's.
    """
    import rclpy
    from rclpy.context import Context
    from rclpy.experimental import EventsExecutor

    from ..nodes.bringup import Collector

    values, files = core_params.scenario_params(scenario, params_file)
    if duration is None:
        duration = values['reference_generator']['duration']
    if not duration > 0:
        raise RosRunError(f'{scenario}: a ROS run needs a finite duration')
    force_target = values['reference_generator']['target'] == 'force'
    names = [n for n in ORDER if not (force_target and n == 'mrac_controller')]
    extra = ['-p', f'duration:={float(duration)!r}']
    env = _env()
    log_dir = tempfile.mkdtemp(prefix='pneumrac_ros_run_')
    timeout_s = timeout_s or 60.0 + 5.0 * duration

    context = Context()
    rclpy.init(context=context, domain_id=int(env.get('ROS_DOMAIN_ID', '0')))
    topics = published_topics(values)
    collector = Collector(topics, context=context)
    executor = EventsExecutor(context=context)
    executor.add_node(collector)
    procs = []

    def spin_until(done, limit, what):
        end = time.monotonic() + limit
        while not done():
            for p in procs:
                if p.poll() is not None and p.returncode != 0:
                    raise RosRunError(f'{scenario}: {p.node_name} exited with {p.returncode} '
                                      f'(log: {p.log.name})')
            if time.monotonic() > end:
                raise RosRunError(f'{scenario}: timed out after {limit:g} s waiting for {what}')
            executor.spin_once(timeout_sec=0.02)

    try:
        for name in names:
            args = node_command(name) + ['--ros-args']
            for f in files:
                args += ['--params-file', f]
            if name in ('plant_sim', 'reference_generator'):
                args += extra
            if name == 'plant_sim':
                # its state subscribers: the other nodes (2 without the MRAC) and the collector
                args += ['-p', f'state_subscribers:={len(names)}']
            log = open(os.path.join(log_dir, f'{name}.log'), 'w+')
            proc = subprocess.Popen(args, env=env, stdout=log, stderr=subprocess.STDOUT)
            proc.node_name, proc.log = name, log
            procs.append(proc)
            wanted = set(OUTPUTS.get(name, ())) & set(topics)
            if wanted:
                spin_until(lambda: wanted <= set(collector.matched()), 30.0, f'the topics of {name}')
        plant = procs[-1]
        spin_until(lambda: plant.poll() is not None, timeout_s, 'the end of the run')
        end = time.monotonic() + 0.5   # the last messages in flight
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.02)
    finally:
        stop_processes(procs)
        for p in procs:
            p.log.close()
        arrays = collector.arrays()
        # the node before the executor: destroy_node() wakes the executor it still names
        # (the shutdown order of nodes/runtime.py, and why)
        executor.remove_node(collector)
        collector.destroy_node()
        executor.shutdown()
        context.try_shutdown()
    if c.STATE not in arrays:
        raise RosRunError(f'{scenario}: nothing received on {c.STATE} (logs in {log_dir})')
    arrays = {k: a[a[:, 0] <= duration + 1e-9] for k, a in arrays.items()}
    bags.write_arrays(bag_dir, arrays)
    return bag_dir
