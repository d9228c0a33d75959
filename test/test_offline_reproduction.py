"""The offline reproduction of the paper's experiments reaches its figures.

Sensor noise on at the paper's level, default ``extended`` variant, metrics by
the project's own analysis of the recorded bag (written and read back here).
The ``paper`` variants are only required to be stable: their numbers are
reported in the README as measured.
"""

import numpy as np
import pytest

from pneumrac_ros import bags, contract
from pneumrac_ros.analysis import compute_metrics
from pneumrac_ros.core import params as P
from pneumrac_ros.core import runner

_cache = {}


def metrics(name, tmp_path_factory):
    if name not in _cache:
        values, _ = P.scenario_params(name)
        arrays = runner.run(values)
        path = tmp_path_factory.mktemp('bags') / name
        bags.write_arrays(path, arrays)
        data = bags.read_bag(path)
        for topic, arr in arrays.items():
            assert np.array_equal(data.arrays[topic], arr)
        _cache[name] = (compute_metrics(data.arrays), data.arrays)
    return _cache[name]


def test_step_60mm(tmp_path_factory):
    m, _ = metrics('step_60mm', tmp_path_factory)
    assert m['steady_state_error_mm'] < 0.05
    assert m['rise_time_s'] <= 0.2
    assert m['overshoot_mm'] <= 1.0


def test_sines(tmp_path_factory):
    assert metrics('sine_0p5hz', tmp_path_factory)[0]['tracking_error_max_mm'] < 0.7
    assert metrics('sine_1hz', tmp_path_factory)[0]['tracking_error_max_mm'] < 1.2


def test_step_60mm_payload_and_the_estimate_shift(tmp_path_factory):
    nominal, _ = metrics('step_60mm', tmp_path_factory)
    payload, _ = metrics('step_60mm_payload', tmp_path_factory)
    assert payload['steady_state_error_mm'] < 0.1
    d_pos = payload['fcpos_hat'] - nominal['fcpos_hat']
    d_neg = payload['fcneg_hat'] - nominal['fcneg_hat']
    # 7.15 N of unmodelled gravity along +x: F_cpos^ falls, F_cneg^ rises (section 5.3)
    assert -8.7 <= d_pos <= -5.7
    assert 5.7 <= d_neg <= 8.7


def test_force_tracking(tmp_path_factory):
    m1, a1 = metrics('force_1hz', tmp_path_factory)
    m20, a20 = metrics('force_20hz', tmp_path_factory)
    assert m1['force_tracking_rms_n'] < 1.0   # of a 40 N amplitude
    assert m20['force_tracking_rms_n'] < 10.0
    # the rod really stayed clamped
    assert np.all(a1[contract.PLANT_TRUTH][:, 1] == 0.0)


def test_symmetric_ablation_fails_with_an_offset(tmp_path_factory):
    asym, _ = metrics('step_60mm_payload', tmp_path_factory)
    sym, arrays = metrics('step_60mm_payload_symmetric', tmp_path_factory)
    # (with the adaptation at rest the one estimate is also learnt in the holds, which takes
    # the held error down to about 3x the two-parameter model's; in motion it still cannot
    # carry the offset: it roams, and the steps overshoot about 4x as far)
    assert sym['steady_state_error_mm'] > 2 * asym['steady_state_error_mm']
    assert sym['overshoot_mm'] > 3 * asym['overshoot_mm']
    fc = arrays[contract.MRAC_STATE][:, 8]
    assert np.ptp(fc[len(fc) // 2:]) > 5.0  # the single estimate roams


@pytest.mark.parametrize('name', ['step_60mm_paper', 'sine_1hz_paper', 'step_60mm_payload_paper'])
def test_paper_variants_are_stable(tmp_path_factory, name):
    m, arrays = metrics(name, tmp_path_factory)
    x = arrays[contract.STATE][:, 1]
    assert np.all(np.isfinite(x)) and np.max(np.abs(x)) < 0.045
    assert m['tracking_error_max_mm'] < 25.0
