"""``pneumrac report``: the side-by-side page and results.json from short runs."""

import json
import sys
import types

import pytest

from pneumrac_ros import bags
from pneumrac_ros.analysis import METRIC_KEYS
from pneumrac_ros.analysis import report as A
from pneumrac_ros.cli import main
from pneumrac_ros.core import params as P
from pneumrac_ros.core import runner
from pneumrac_ros.experiments import report as R

EXPERIMENTS = ('force tracking', '60 mm step', '0.5 Hz sine', '1 Hz sine', 'step with payload',
               'sine with payload', 'symmetric Coulomb model')


def _table(md):
    """The side-by-side table: {experiment prefix: [cells]}."""
    section = md.split('## Side by side', 1)[1].split('\n\n', 2)[1]
    rows = [line for line in section.splitlines() if line.startswith('| ')]
    header = [c.strip() for c in rows[0].strip('|').split(' | ')]
    body = {}
    for line in rows[1:]:
        cells = [c.strip() for c in line.strip().strip('|').split(' | ')]
        body[cells[0]] = cells
    return header, body


def test_report_no_ros_two_short_scenarios(tmp_path, capsys):
    out = tmp_path / 'rep'
    argv = ['report', '--out', str(out), '--scenarios', 'step_60mm', 'force_1hz', '--no-ros',
            '--duration', '3', '--jobs', '1']
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert printed.rstrip().splitlines()[-1] == f'report: {out / "report.md"}'

    md = (out / 'report.md').read_text()
    header, body = _table(md)
    assert header == ['experiment', 'paper', 'offline paper variant', 'offline extended',
                      'offline, bench plant', 'ROS (lockstep, separate processes)']
    assert len(body) == len(EXPERIMENTS)
    rows = {e: next(v for k, v in body.items() if k.startswith(e)) for e in EXPERIMENTS}
    step = rows['60 mm step']
    assert 'steady-state error < 0.05 mm' in step[1]
    assert step[2] == 'step_60mm_paper: not selected'
    assert step[3].startswith('steady-state error ') and 'rise time' in step[3]
    # the bench plant's column: step_60mm on config/bench.yaml, measured the same way
    assert step[4].startswith('steady-state error ') and '(p95 ' in step[4] and 'true ' in step[4]
    assert step[5] == 'not run (--no-ros)'
    assert (out / 'bags' / 'bench' / 'step_60mm').is_dir()
    assert rows['force tracking'][3].startswith('1 Hz: force error RMS ')
    assert 'force_20hz: not selected' in rows['force tracking'][3]
    assert rows['0.5 Hz sine'][3] == 'sine_0p5hz: not selected'
    # Figures of the selected figure scenarios, embedded, and the files exist.
    assert '![' in md and '(figures/step_60mm/fig5_step.png)' in md
    assert (out / 'figures' / 'step_60mm' / 'fig5_step.png').read_bytes()[:4] == b'\x89PNG'
    assert (out / 'figures' / 'force_1hz' / 'fig4a_force_1hz.png').exists()
    # Plant values and the command that makes this page again.
    assert '## Plant values' in md and '| `supply_pressure` | 652200.0 | Pa |' in md
    assert '`plant_sim.clamp_rod=True`' in md
    assert (f'pneumrac report --out {out} --scenarios step_60mm force_1hz --no-ros '
            '--duration 3') in md

    doc = json.loads((out / 'results.json').read_text())
    assert [r['experiment'].split(',')[0] for r in doc['rows']][1] == '60 mm step (-30 <-> +30 mm)'
    assert len(doc['rows']) == len(EXPERIMENTS)
    assert doc['columns'] == list(A.COLUMNS)
    assert set(doc['scenarios']) == {'step_60mm', 'force_1hz'}
    step_run = doc['scenarios']['step_60mm']
    assert step_run['offline']['status'] == 'ok'
    assert set(step_run['offline']['metrics']) == set(METRIC_KEYS) | {'missing'}
    assert step_run['offline']['metrics']['duration_s'] == pytest.approx(3.0)
    assert step_run['ros'] == {'status': 'not run', 'reason': '--no-ros'}
    assert step_run['bench']['status'] == 'ok'
    assert doc['scenarios']['force_1hz']['bench']['status'] == 'not run'
    assert doc['plant_sim']['moving_mass'] == 1.05
    # The numbers are the recorded bag's: analysing it again gives the same.
    bag = out / step_run['offline']['bag']
    again, _ = A.analyse_bag(bag)
    assert again == step_run['offline']['metrics']

    # A second report into the same folder does not overwrite its bags...
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and 'already exists' in err and '--overwrite' in err
    # ... unless asked to.
    assert main(argv + ['--overwrite']) == 0


def _fake_bringup(monkeypatch, func):
    module = types.ModuleType('pneumrac_ros.experiments.processes')
    if func is not None:
        module.run_scenario_to_bag = func
    import pneumrac_ros.experiments   # the package must exist for the relative import
    monkeypatch.setitem(sys.modules, 'pneumrac_ros.experiments.processes', module)


def test_report_ros_column_through_the_hook(tmp_path, monkeypatch):
    calls = []

    def run_scenario_to_bag(scenario, bag_dir, duration):
        # Stands in for the ROS bring-up: the same lockstep loop, recorded.
        calls.append((scenario, bag_dir, duration))
        values, _ = P.scenario_params(scenario)
        return bags.write_arrays(bag_dir, runner.run(values, duration=duration))

    _fake_bringup(monkeypatch, run_scenario_to_bag)
    out = tmp_path / 'rep'
    R.make_report(out=out, scenarios=['sine_0p5hz'], ros=True, duration=2.5, jobs=1,
                  log=lambda *a: None)
    assert calls == [('sine_0p5hz', str(out / 'bags' / 'ros' / 'sine_0p5hz'), 2.5)]
    doc = json.loads((out / 'results.json').read_text())
    ros = doc['scenarios']['sine_0p5hz']['ros']
    assert ros['status'] == 'ok' and ros['bag'] == 'bags/ros/sine_0p5hz'
    assert ros['metrics'] == doc['scenarios']['sine_0p5hz']['offline']['metrics']
    assert ros['x_max_diff_vs_offline_mm'] == 0.0
    row = next(r for r in doc['rows'] if r['experiment'].startswith('0.5 Hz sine'))
    assert row[A.ROS_COLUMN] == row['offline extended']


def test_report_ros_hook_missing_says_not_run(tmp_path, monkeypatch):
    _fake_bringup(monkeypatch, None)            # module without run_scenario_to_bag
    out = tmp_path / 'rep'
    R.make_report(out=out, scenarios=['force_20hz'], ros=True, duration=1.0, jobs=1,
                  log=lambda *a: None)
    doc = json.loads((out / 'results.json').read_text())
    ros = doc['scenarios']['force_20hz']['ros']
    assert ros['status'] == 'not run' and 'run_scenario_to_bag' in ros['reason']
    md = (out / 'report.md').read_text()
    assert 'Not run: ROS bring-up not available' in md
    row = next(r for r in doc['rows'] if r['experiment'].startswith('force tracking'))
    assert row[A.ROS_COLUMN].startswith('not run')


def test_report_bad_input(tmp_path, capsys):
    assert main(['report', '--out', str(tmp_path / 'a'), '--scenarios', 'nope', '--no-ros']) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and "unknown scenario 'nope'" in err and 'Traceback' not in err
    # a number argparse refuses: its usage, then one line naming the option (exit 2)
    with pytest.raises(SystemExit) as stop:
        main(['report', '--out', str(tmp_path / 'b'), '--duration', '-1', '--no-ros'])
    err = capsys.readouterr().err
    assert stop.value.code == 2 and 'Traceback' not in err
    assert err.splitlines()[-1].endswith('argument --duration: -1 must be > 0')


def test_default_scenarios_are_all_of_config_scenarios():
    assert R.all_scenarios() == sorted(
        f[:-5] for f in __import__('os').listdir(P.config_path('scenarios'))
        if f.endswith('.yaml') and f != 'goals.yaml')   # goals: endless, waiting for an application
    # Every scenario of design.md section 6 has a row.
    named = {n for row in A._rows() for n in row['variant'] + row['extended']}
    assert named == set(R.all_scenarios())
