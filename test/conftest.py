"""Test isolation for everything that touches ROS.

- The whole session: DDS discovery stays on this machine
  (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``), and ROS logs and state go under a
  temporary folder (``ROS_LOG_DIR``, ``ROS_HOME``), never ``~/.ros``.
- ``ros_domain``: a ``ROS_DOMAIN_ID`` of the test's own (10..200, from the process
  id and a counter, so two test runs side by side rarely share one), exported in
  ``os.environ`` for the subprocesses that the test starts.
- ``ros_context``: an initialised ``rclpy.context.Context`` on that domain, shut
  down after the test; create nodes with ``Node(..., context=ros_context)``.
"""

import importlib.util
import itertools
import os
import shutil
import tempfile

import pytest

_DOMAIN_LO, _DOMAIN_HI = 10, 200
_domain_counter = itertools.count()
_session_tmp = None


def pytest_configure(config):
    # Set before any test module imports rclpy (logging reads these at rclpy.init).
    global _session_tmp
    _session_tmp = tempfile.mkdtemp(prefix='pneumrac-pytest-')
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.pop('ROS_STATIC_PEERS', None)
    os.environ.pop('ROS_LOCALHOST_ONLY', None)
    os.environ['ROS_LOG_DIR'] = os.path.join(_session_tmp, 'ros_log')
    os.environ['ROS_HOME'] = os.path.join(_session_tmp, 'ros_home')
    os.environ.setdefault('MPLBACKEND', 'Agg')
    config.addinivalue_line('markers', 'slow: takes more than a few seconds (colcon build, '
                            'long closed-loop runs)')
    config.addinivalue_line('markers', 'ros: starts a ROS graph (nodes, DDS)')
    # lark (imported by the ROS wheels' rosidl parser) uses modules Python 3.11 deprecates.
    config.addinivalue_line('filterwarnings', 'ignore::DeprecationWarning:lark.*')


def pytest_unconfigure(config):
    if _session_tmp:
        shutil.rmtree(_session_tmp, ignore_errors=True)


def next_domain_id(lo=_DOMAIN_LO, hi=_DOMAIN_HI):
    """A domain id in lo..hi (default 10..200) that differs for each call in this
    process and (usually) from those of another test process running at the same time."""
    return lo + (os.getpid() * 37 + next(_domain_counter)) % (hi - lo + 1)


def use_domain(monkeypatch, domain):
    """Export ``domain`` as ROS_DOMAIN_ID for this test (and the processes it starts)."""
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain))
    return domain


def context_on(domain):
    """An initialised rclpy Context on ``domain``, shut down when the generator ends
    (``yield from context_on(d)`` in a fixture)."""
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context, domain_id=domain)
    try:
        yield context
    finally:
        context.try_shutdown()


@pytest.fixture
def ros_domain(monkeypatch):
    """This test's ROS_DOMAIN_ID (an int), also set in os.environ for subprocesses."""
    return use_domain(monkeypatch, next_domain_id())


@pytest.fixture
def ros_context(ros_domain):
    """An isolated, initialised rclpy Context on this test's domain."""
    yield from context_on(ros_domain)


def benchmark_module(name):
    """benchmarks/NAME.py imported as a module (the scripts are not a package)."""
    path = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'benchmarks', name + '.py')
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


#: The bridge's faults that a stall of the whole machine raises (no sensor frame, its own
#: safety thread not run, the bridge process not run while its monitor stood in, no valve
#: command, for longer than their watchdogs): on a virtual machine that stalls 50-160 ms
#: now and then (README, "On a real axis"), a realtime test's run can then not be judged. Its watchdogs have tests of their own.
STALL_FAULTS = ('sensor_timeout', 'command_timeout', 'the safety loop stalled for',
                'the bridge process stalled for')


def only_stall_faults(text):
    """True when ``text`` (a log or a diagnostic message) names bridge faults, and each of
    them is one a stall of the machine raises."""
    faults = [line for line in text.splitlines() if 'FAULT' in line]
    return (bool(faults) and all(any(f in line for f in STALL_FAULTS) for line in faults)
            and not any(f in line for line in faults for f in OTHER_FAULTS))


#: The bridge's other faults: never a stall's.
OTHER_FAULTS = ('position_limit', 'pressure_limit', 'sensor_range', 'second_source',
                'device_restart')
