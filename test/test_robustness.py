"""The robustness study's plumbing (benchmarks/robustness.py) and its tolerance table
(pneumrac_ros.experiments.tolerances): a few short draws, not the study itself."""

import json

import numpy as np
import pytest

from pneumrac_ros.core import params as P
from pneumrac_ros.experiments import tolerances as T
from pneumrac_ros.experiments.sweep import apply_overrides

from conftest import benchmark_module


def _study_module():
    return benchmark_module('robustness')


def test_draws_are_reproducible_valid_and_within_the_table():
    base = P.load_params([P.config_path('paper.yaml')])['plant_sim']
    a, b = T.draws(20, seed=7), T.draws(20, seed=7)
    assert a == b and a != T.draws(20, seed=8)
    values, _ = P.scenario_params('step_60mm')
    for d in a:
        apply_overrides(values, d)                        # every draw is a valid plant
        assert all(k.startswith('plant_sim.') for k in d)
        noise = d['plant_sim.position_noise_std'] / base['position_noise_std']
        assert 0.5 <= noise <= 2.0
        assert d['plant_sim.mains_noise_60hz'] == pytest.approx(base['mains_noise_60hz'] * noise)
        for row in T.TOLERANCES:
            v = d.get(f'plant_sim.{row.name}')
            if row.name in T.NOISE_PARAMS:
                v = v / noise                              # the noise factor on top
            if row.how == 'uniform':
                assert row.lo <= v <= row.hi, row.name
            elif row.how in ('scale', 'log') and row.name != 'noise':
                assert row.lo <= v / base[row.name] <= row.hi, row.name
            elif row.how == 'choice':
                assert v in row.choices
    # the table at least
    names = {r.name for r in T.TOLERANCES}
    assert {'valve_max_area', 'valve_null_offset', 'dead_volume_a', 'dead_volume_b',
            'polytropic_exponent', 'supply_pressure', 'coulomb_pos', 'coulomb_neg',
            'stribeck_force', 'viscous_friction', 'payload_mass', 'pressure_a_sensor_offset',
            'pressure_b_sensor_offset', 'noise', 'transport_delay_samples'} <= names


def test_classify_names_soft_limits_and_limit_cycles():
    ok = {'position_abs_max_mm': 30.0, 'hold_motion_mm': 0.01, 'oscillation_rms_mm': None}
    assert T.classify(ok) == 'ok'
    assert T.classify(dict(ok, position_abs_max_mm=45.0)) == 'soft limit'
    assert T.classify(dict(ok, hold_motion_mm=0.3)) == 'limit cycle'
    assert T.classify(dict(ok, oscillation_rms_mm=1.0)) == 'limit cycle'
    assert T.classify(None) == 'failed'


def test_measure_sees_a_hunting_hold_in_the_truth():
    from pneumrac_ros import contract as c
    t = np.arange(0.0, 3.0, 1e-3)
    r = np.where(t >= 0.5, 0.03, -0.03)
    x = r + np.where(t > 2.0, 2e-4 * np.sign(np.sin(2 * np.pi * 5 * t)), 0.0)
    arrays = {c.REFERENCE: np.column_stack([t, r]),
              c.PLANT_TRUTH: np.column_stack([t, x] + [np.zeros_like(t)] * 6)}
    m = T.measure(arrays)
    assert m['hold_motion_mm'] == pytest.approx(0.4, rel=1e-6)
    assert m['position_abs_max_mm'] == pytest.approx(30.2, rel=1e-6)
    assert T.classify(m) == 'limit cycle'


def test_a_short_study_writes_every_draw_and_the_fractions(tmp_path, monkeypatch):
    R = _study_module()
    out = tmp_path / 'rob'
    # started from another folder: the default controllers are the package's file
    monkeypatch.chdir(tmp_path)
    code = R.main(['--n', '2', '--seed', '3', '--jobs', '1', '--out', str(out),
                   '--duration-step', '3.0', '--duration-sine', '2.5'])
    assert code in (0, 1)
    doc = json.loads((out / 'robustness.json').read_text())
    assert doc['n'] == 2 and doc['seed'] == 3
    assert doc['controllers'] == [P.config_path('hardware.yaml')]
    assert [d['overrides'] for d in doc['draws']] == T.draws(2, 3)
    for d in doc['draws']:
        for s in R.SCENARIOS:
            run = d['runs'][s]
            assert run['status'] in ('ok', 'limit cycle', 'soft limit', 'failed')
            assert run['metrics']['duration_s'] == pytest.approx(3.0 if s == 'step_60mm' else 2.5)
    assert [(t['scenario'], t['metric']) for t in doc['targets']] == [
        (s, k) for s, k, _limit, _what in R.TARGETS]
    for t in doc['targets']:
        assert t['met'] + len(t['failing']) == 2 and t['fraction'] == t['met'] / 2
    assert sum(doc['statuses']['step_60mm'].values()) == 2
    assert (out / 'robustness.png').read_bytes()[:4] == b'\x89PNG'
    assert code == (0 if R.passed(doc) else 1)


def test_a_controllers_file_that_is_not_there_is_a_one_line_error(tmp_path, capsys):
    R = _study_module()
    with pytest.raises(SystemExit) as exc:
        R.main(['--n', '1', '--controllers', str(tmp_path / 'nope.yaml'), '--out', str(tmp_path)])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert 'no such file' in err and 'nope.yaml' in err and 'Traceback' not in err
