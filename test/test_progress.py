"""The progress of ``pneumrac report`` / ``demo``: a line per finished run, or a bar on a terminal."""

import io
import re

import pytest

from pneumrac_ros import bags
from pneumrac_ros.core import params as P
from pneumrac_ros.core import runner
from pneumrac_ros.experiments import report as R
from pneumrac_ros.experiments.progress import Progress, format_seconds


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_format_seconds():
    assert [format_seconds(s) for s in (0.42, 9.96, 12.4, 400.0, 3900.0)] == [
        '0.4 s', '10.0 s', '12 s', '6 min 40 s', '1 h 5 min']


def test_one_line_per_finished_run_with_the_time_left():
    out, clock = io.StringIO(), Clock()
    progress = Progress(out, tty=False, clock=clock)
    progress.plan('offline', {'a': 4.0, 'b': 6.0}, rate=0.5)
    progress.plan('ROS', {'a': 4.0, 'b': 6.0}, rate=3.0)
    assert progress.left() == pytest.approx(0.5 * 10 + 3.0 * 10)     # the assumed rates
    progress.start('offline')
    clock.t += 2.0
    progress.done('offline', 'a', {'status': 'ok', 'wall_s': 1.9})
    # offline measured: 2 s for weight 4 -> 0.5 s per unit; 6 left -> 3 s; ROS still assumed
    assert progress.left() == pytest.approx(3.0 + 30.0)
    clock.t += 4.0
    progress.done('offline', 'b', {'status': 'failed', 'reason': 'ScenarioError: bad'})
    progress.start('ROS', 'a')
    clock.t += 8.0
    progress.done('ROS', 'a', {'status': 'ok', 'wall_s': 7.5})
    progress.start('ROS', 'b')
    clock.t += 5.0
    progress.done('ROS', 'b', {'status': 'failed', 'reason': 'RosRunError: timed out'})
    progress.close()
    assert out.getvalue().splitlines() == [
        '[1/4] a, offline: 1.9 s; about 33 s left',
        '[2/4] b, offline: failed (ScenarioError: bad); about 30 s left',
        # ROS measured: 8 s for weight 4 -> 2 s per unit, 6 left
        '[3/4] a, ROS: 7.5 s; about 12 s left',
        '[4/4] b, ROS: failed after 5.0 s (RosRunError: timed out)',
    ]
    assert '\r' not in out.getvalue()


def test_a_column_that_is_not_run_leaves_the_count():
    out = io.StringIO()
    progress = Progress(out, tty=False, clock=Clock())
    progress.plan('offline', ['a'])
    progress.plan('ROS', ['a'])
    progress.drop('ROS')
    progress.done('offline', 'a', {'status': 'ok', 'wall_s': 1.0})
    assert out.getvalue() == '[1/1] a, offline: 1.0 s\n'


def test_on_a_terminal_one_bar_redrawn_in_place():
    out, clock = io.StringIO(), Clock()
    progress = Progress(out, tty=True, clock=clock)
    log = progress.wrap(lambda text: out.write(f'LOG {text}\n'))
    progress.plan('offline', {'a': 1.0, 'b': 1.0}, rate=1.0)
    log('offline: 2 scenarios')
    progress.start('offline', 'a')
    clock.t += 1.0
    progress.done('offline', 'a', {'status': 'ok', 'wall_s': 1.0})
    progress.start('offline', 'b')
    clock.t += 2.0
    progress.done('offline', 'b', {'status': 'failed', 'reason': 'boom'})
    progress.close()
    text = out.getvalue()
    assert progress._ticker is None              # the redrawing thread has ended
    assert text.endswith('\n') and text.count('\n') == 3   # log line, failure line, the end
    # Every redraw starts at the line's beginning and clears what is left of it.
    bars = [b for b in re.split(r'\r', text) if b.startswith('[')]
    assert bars and all('\x1b[K' in b for b in bars)
    assert any(b.startswith('[............') and '0/2' in b and 'a, offline' in b for b in bars)
    assert any('1/2' in b and 'b, offline' in b and 'about 1.0 s left' in b for b in bars)
    # the log line and the failed run's line stand on lines of their own, the bar cleared first
    assert '\r\x1b[KLOG offline: 2 scenarios\n' in text
    assert '\r\x1b[K[2/2] b, offline: failed after 2.0 s (boom)\n' in text
    last = text.rstrip('\n').rsplit('\r', 1)[-1]
    assert last.startswith('[' + '#' * 24 + '] 2/2') and 'left' not in last


def _fake_ros(monkeypatch):
    """The ROS hook replaced by the same loop offline, written as its bag."""
    import sys
    import types

    import pneumrac_ros.experiments  # noqa: F401 - the package of the stand-in module

    def run_scenario_to_bag(scenario, bag_dir, duration):
        values, _ = P.scenario_params(scenario)
        return bags.write_arrays(bag_dir, runner.run(values, duration=duration))
    module = types.ModuleType('pneumrac_ros.experiments.processes')
    module.run_scenario_to_bag = run_scenario_to_bag
    monkeypatch.setitem(sys.modules, 'pneumrac_ros.experiments.processes', module)


def test_the_report_tells_every_run(tmp_path, monkeypatch):
    _fake_ros(monkeypatch)
    out = io.StringIO()
    logged = []
    R.make_report(out=tmp_path / 'rep', scenarios=['force_1hz', 'step_60mm'], ros=True,
                  duration=1.0, jobs=1, log=logged.append, progress=Progress(out, tty=False))
    lines = out.getvalue().splitlines()
    assert [re.sub(r': .*', '', line) for line in lines] == [
        '[1/5] force_1hz, offline', '[2/5] step_60mm, offline', '[3/5] step_60mm, bench',
        '[4/5] force_1hz, ROS', '[5/5] step_60mm, ROS']
    assert all(re.search(r': \d+\.\d s; about .+ left$', line) for line in lines[:4]), lines
    assert re.search(r': \d+\.\d s$', lines[4]), lines
    assert logged[0] == 'offline: 2 scenarios and 1 on the bench plant, 1 worker process'
    assert not any('force_1hz' in line for line in logged)    # the runs are the reporter's
