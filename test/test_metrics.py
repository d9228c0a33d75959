"""The paper's metrics against synthetic signals with known answers."""

import json
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from pneumrac_ros import contract
from pneumrac_ros.analysis import METRIC_KEYS, MetricsError, MetricsNote, compute_metrics
from pneumrac_ros.analysis.metrics import estimate_period, find_steps, highpass_butter2
from pneumrac_ros.bags import read_bag, write_arrays
from pneumrac_ros.core.errors import PneumracError

FS = 1000.0
MM = 1e-3


def _topic(topic, t, **cols):
    """An (n, nfields) array of ``topic``: t plus the named columns, zeros elsewhere."""
    fields = contract.FIELDS[topic]
    a = np.zeros((len(t), len(fields)))
    a[:, 0] = t
    for name, v in cols.items():
        a[:, fields.index(name)] = v
    return a


def _square(t, t_steps, levels):
    """Piecewise-constant r: levels[0] before t_steps[0], levels[k+1] from t_steps[k] on."""
    return np.asarray(levels)[np.searchsorted(t_steps, t, side='right')]


def _first_order(t, t_steps, levels, tau):
    """Exact first-order response to the square reference, starting settled at levels[0]."""
    x = np.full_like(t, levels[0], dtype=float)
    for k, ts in enumerate(t_steps):
        sel = t >= ts
        start = x[sel][0] if np.any(sel) else levels[k]
        x[sel] = levels[k + 1] + (start - levels[k + 1]) * np.exp(-(t[sel] - ts) / tau)
    return x


def _assert_clean(result):
    """JSON-ready, no NaN, every None metric explained by exactly one note."""
    text = json.dumps(result, allow_nan=False)
    assert json.loads(text) == result
    assert set(result) == set(METRIC_KEYS) | {'missing'}
    for key in METRIC_KEYS:
        v = result[key]
        assert v is None or (type(v) in (float, int) and math.isfinite(v)), (key, v)
        notes = [m for m in result['missing'] if m.startswith(key + ':')]
        assert len(notes) == (1 if v is None else 0), (key, result['missing'])


def _step_run(tau=0.05, offsets=(0.1, 0.25, 0.15), t_end=7.0):
    """Square -30 -> +30 -> -30 -> +30 mm at 1, 3, 5 s; x first order; xm = x + offset."""
    t = np.arange(0.0, t_end, 1 / FS)
    t_steps = [1.0, 3.0, 5.0]
    levels = [-30 * MM, 30 * MM, -30 * MM, 30 * MM]
    r = _square(t, t_steps, levels)
    x = _first_order(t, t_steps, levels, tau)
    # The model-following error settles to a different offset in each step.
    off = np.asarray((0.0,) + tuple(offsets))[np.searchsorted(t_steps, t, side='right')] * MM
    xm = x + off
    return t, {
        contract.REFERENCE: _topic(contract.REFERENCE, t, r=r),
        contract.STATE: _topic(contract.STATE, t, x=x),
        contract.MRAC_STATE: _topic(contract.MRAC_STATE, t, xm=xm),
    }


# -- steps ---------------------------------------------------------------------------------

def test_first_order_step_rise_time_and_steady_offset():
    tau = 0.05
    _, arrays = _step_run(tau=tau)
    m = compute_metrics(arrays)
    _assert_clean(m)
    # 10-90 % of a first-order response: tau * ln 9 = 2.197 tau (the "2.2 tau" rule).
    assert_allclose(m['rise_time_s'], tau * math.log(9.0), rtol=2e-3)
    assert_allclose(m['rise_time_s'], 2.2 * tau, rtol=2e-3 + 0.002)
    # Largest of the per-step steady offsets.
    assert_allclose(m['steady_state_error_mm'], 0.25, rtol=1e-9)
    # A first-order response never passes its target.
    assert_allclose(m['overshoot_mm'], 0.0, atol=1e-12)
    # Tracking error from the first step on: the offsets, largest 0.25 mm.
    assert_allclose(m['tracking_error_max_mm'], 0.25, rtol=1e-9)
    assert_allclose(m['duration_s'], 7.0 - 1 / FS, rtol=1e-12)
    assert m['samples'] == 7000


def test_steady_state_window_is_the_last_half_second():
    # The offset is 1 mm except in (a little more than) the last 0.5 s of each step: 0.2 mm.
    t, arrays = _step_run(offsets=(0.0, 0.0, 0.0))
    phase = t % 2.0                    # steps at 1, 3, 5 s; each ends at phase 1.0
    off = np.where((phase >= 0.45) & (phase < 1.0), 0.2, 1.0) * MM
    off[t < 1.0] = 5.0 * MM            # before the first step: not a step, ignored
    arrays[contract.MRAC_STATE][:, 1] = arrays[contract.STATE][:, 1] + off
    m = compute_metrics(arrays)
    assert_allclose(m['steady_state_error_mm'], 0.2, rtol=1e-9)
    assert_allclose(m['tracking_error_max_mm'], 1.0, rtol=1e-9)


def test_last_step_shorter_than_one_second_is_ignored():
    t, arrays = _step_run(offsets=(0.1, 0.2, 0.9), t_end=5.6)
    m = compute_metrics(arrays)
    assert_allclose(m['steady_state_error_mm'], 0.2, rtol=1e-9)
    t, arrays = _step_run(offsets=(0.1, 0.2, 0.9), t_end=6.2)
    assert_allclose(compute_metrics(arrays)['steady_state_error_mm'], 0.9, rtol=1e-9)


def test_known_overshoot_of_a_second_order_step():
    zeta, wn = 0.5, 40.0
    t = np.arange(0.0, 4.0, 1 / FS)
    r = np.where(t >= 1.0, 30 * MM, -30 * MM)
    tau = np.clip(t - 1.0, 0.0, None)
    wd = wn * math.sqrt(1 - zeta ** 2)
    phi = math.acos(zeta)
    unit = 1 - np.exp(-zeta * wn * tau) * np.sin(wd * tau + phi) / math.sqrt(1 - zeta ** 2)
    x = -30 * MM + 60 * MM * unit
    arrays = {contract.REFERENCE: _topic(contract.REFERENCE, t, r=r),
              contract.STATE: _topic(contract.STATE, t, x=x)}
    m = compute_metrics(arrays)
    peak = math.exp(-math.pi * zeta / math.sqrt(1 - zeta ** 2))      # 16.3 %
    assert_allclose(m['overshoot_mm'], 60 * peak, rtol=1e-3)
    assert m['rise_time_s'] is not None and 0.02 < m['rise_time_s'] < 0.06
    _assert_clean(m)


def test_downward_step_overshoot_sign():
    t = np.arange(0.0, 3.0, 1 / FS)
    r = np.where(t >= 1.0, -30 * MM, 30 * MM)
    x = _first_order(t, [1.0], [30 * MM, -30 * MM], 0.05)
    x[(t > 1.5) & (t < 1.6)] = -32 * MM       # 2 mm below the (lower) target
    arrays = {contract.REFERENCE: _topic(contract.REFERENCE, t, r=r),
              contract.STATE: _topic(contract.STATE, t, x=x)}
    assert_allclose(compute_metrics(arrays)['overshoot_mm'], 2.0, rtol=1e-9)


def test_find_steps():
    t = np.arange(0.0, 3.0, 1 / FS)
    r = _square(t, [1.0, 2.0], [0.0, 0.06, 0.01])
    steps = find_steps(t, r)
    assert len(steps) == 2
    assert_allclose([s[0] for s in steps], [1.0, 2.0], atol=1e-9)
    assert_allclose([s[1:] for s in steps], [(0.0, 0.06), (0.06, 0.01)])
    assert find_steps(t, 0.03 * np.sin(2 * np.pi * 1.0 * t)) == []
    assert find_steps(t, np.full_like(t, 0.01)) == []


# -- periodic reference ---------------------------------------------------------------------

def test_sine_tracking_error_amplitude():
    f, amp = 0.5, 0.4 * MM
    t = np.arange(0.0, 10.0, 1 / FS)
    r = 30 * MM * np.sin(2 * np.pi * f * t)
    xm = r
    x = xm - amp * np.sin(2 * np.pi * 3 * f * t + 0.3)
    x[t < 1.9] -= 5 * MM              # start-up transient inside the first period: excluded
    arrays = {contract.REFERENCE: _topic(contract.REFERENCE, t, r=r),
              contract.STATE: _topic(contract.STATE, t, x=x),
              contract.MRAC_STATE: _topic(contract.MRAC_STATE, t, xm=xm)}
    m = compute_metrics(arrays)
    _assert_clean(m)
    assert_allclose(m['tracking_error_max_mm'], amp / MM, rtol=1e-4)
    assert_allclose(m['tracking_error_rms_mm'], amp / MM / math.sqrt(2), rtol=2e-3)
    for key in ('steady_state_error_mm', 'rise_time_s', 'overshoot_mm'):
        assert m[key] is None
        assert any(n.startswith(key + ':') and 'no jumps' in n for n in m['missing'])


def test_first_period_is_timed_from_the_run_not_from_a_late_reference():
    """An observer that heard the reference only from t = 0.4 s (it matched late) must not
    move the end of the first period: the window starts one period after the first state."""
    f = 1.0
    t = np.arange(0.0, 6.0, 1 / FS)
    r = 30 * MM * np.sin(2 * np.pi * f * t)
    x = r - 0.2 * MM * np.sin(2 * np.pi * 3 * f * t)
    x[(t >= 1.0) & (t < 1.3)] += 1.0 * MM     # a 1 mm error just after the first period
    arrays = {contract.REFERENCE: _topic(contract.REFERENCE, t, r=r),
              contract.STATE: _topic(contract.STATE, t, x=x),
              contract.MRAC_STATE: _topic(contract.MRAC_STATE, t, xm=r)}
    full = compute_metrics(arrays)
    late = dict(arrays)
    late[contract.REFERENCE] = arrays[contract.REFERENCE][t >= 0.4]
    assert compute_metrics(late)['tracking_error_max_mm'] == full['tracking_error_max_mm']
    assert full['tracking_error_max_mm'] > 1.0


def test_estimate_period():
    t = np.arange(0.0, 10.0, 1 / FS)
    for f in (0.5, 1.0, 3.7):
        assert_allclose(estimate_period(t, 0.03 * np.sin(2 * np.pi * f * t + 1.0) + 0.01),
                        1 / f, rtol=1e-4)
    assert estimate_period(t[:1500], 0.03 * np.sin(2 * np.pi * 0.5 * t[:1500])) is None
    assert estimate_period(t, np.zeros_like(t)) is None


# -- force loop and valve -------------------------------------------------------------------

def test_force_tracking_rms_skips_first_100_ms():
    t = np.arange(0.0, 2.0, 1 / FS)
    fd = 20 * np.sin(2 * np.pi * 1.0 * t)
    fa = fd + 3.0 * np.sin(2 * np.pi * 20.0 * t)
    fa[t < 0.1] += 500.0
    arrays = {contract.FORCE_STATE: _topic(contract.FORCE_STATE, t, f_act=fa, fd=fd)}
    m = compute_metrics(arrays)
    assert_allclose(m['force_tracking_rms_n'], 3.0 / math.sqrt(2), rtol=2e-3)


def _chatter(f, amp, fs=FS, seconds=2.0):
    t = np.arange(0.0, seconds, 1 / fs)
    v = 5.0 + amp * np.sin(2 * np.pi * f * t)
    return compute_metrics({contract.VALVE_CMD: _topic(contract.VALVE_CMD, t, voltage=v)})


def test_valve_chatter_passes_200_hz_and_blocks_1_hz():
    amp = 0.3
    high = _chatter(200.0, amp)['valve_chatter']
    low = _chatter(1.0, amp)['valve_chatter']
    assert_allclose(high, amp / math.sqrt(2), rtol=0.02)
    assert low < 1e-3 * amp                     # |H(1 Hz)| = (1/50)^2 = 4e-4
    assert _chatter(200.0, 0.0)['valve_chatter'] == 0.0   # a constant 5 V is no chatter


def test_highpass_is_a_butterworth_at_50_hz():
    t = np.arange(0.0, 4.0, 1 / FS)
    gains = []
    for f in (50.0, 200.0, 5.0):
        y = highpass_butter2(np.sin(2 * np.pi * f * t), FS, 50.0)
        y = y[t >= 1.0]                          # past the filter's own transient
        gains.append(np.sqrt(2 * np.mean(y * y)))
    assert_allclose(gains[0], 1 / math.sqrt(2), rtol=5e-3)            # -3 dB at the cut-off
    assert_allclose(gains[1], 1 / math.sqrt(1 + (50 / 200) ** 4), rtol=5e-3)
    assert_allclose(gains[2], (5 / 50) ** 2, rtol=0.05)               # 40 dB/decade
    with pytest.raises(MetricsError, match='fs/2'):
        highpass_butter2(np.zeros(5), 80.0, 50.0)


def test_chatter_needs_a_sample_rate_above_100_hz():
    m = _chatter(20.0, 0.3, fs=80.0)
    assert m['valve_chatter'] is None
    assert any(n.startswith('valve_chatter:') and '80 Hz' in n for n in m['missing'])


# -- estimates, missing topics, bad input ------------------------------------------------------

def test_final_estimates_are_means_of_the_last_100_ms():
    t = np.arange(0.0, 3.0, 1 / FS)
    fv = np.where(t < 2.85, 10.0, 40.0)
    fcp = np.linspace(0.0, 3.0, t.size)
    arrays = {contract.MRAC_STATE: _topic(contract.MRAC_STATE, t, fv_hat=fv, fcpos_hat=fcp,
                                          fcneg_hat=np.full_like(t, -4.2))}
    m = compute_metrics(arrays)
    assert_allclose(m['fv_hat'], 40.0, rtol=1e-12)
    assert_allclose(m['fcpos_hat'], np.mean(fcp[t >= t[-1] - 0.1]), rtol=1e-12)
    assert_allclose(m['fcpos_hat'], 2.95, atol=2e-3)
    assert_allclose(m['fcneg_hat'], -4.2, rtol=1e-12)


def test_missing_topics_give_partial_metrics_and_notes():
    _, arrays = _step_run()
    del arrays[contract.MRAC_STATE]
    m = compute_metrics(arrays)
    _assert_clean(m)
    assert m['rise_time_s'] is not None and m['overshoot_mm'] is not None
    for key in ('steady_state_error_mm', 'tracking_error_max_mm', 'tracking_error_rms_mm',
                'fv_hat', 'fcpos_hat', 'fcneg_hat'):
        assert m[key] is None
        (line,) = [n for n in m['missing'] if n.startswith(key + ':')]
        assert contract.MRAC_STATE in line
    for key, topic in (('force_tracking_rms_n', contract.FORCE_STATE),
                       ('valve_chatter', contract.VALVE_CMD)):
        (line,) = [n for n in m['missing'] if n.startswith(key + ':')]
        assert topic in line
    assert str(MetricsNote('valve_chatter', 'why')) == 'valve_chatter: why'


def test_no_topics_at_all():
    m = compute_metrics({})
    _assert_clean(m)
    assert all(m[k] is None for k in METRIC_KEYS)


def test_no_reference_no_step_or_tracking_metrics():
    _, arrays = _step_run()
    del arrays[contract.REFERENCE]
    m = compute_metrics(arrays)
    _assert_clean(m)
    assert m['tracking_error_max_mm'] is None and m['steady_state_error_mm'] is None
    assert m['fv_hat'] is not None


def test_nan_never_returned():
    _, arrays = _step_run()
    for a in arrays.values():
        a[::7, 1:] = np.nan
    arrays[contract.VALVE_CMD] = _topic(contract.VALVE_CMD, np.arange(0, 1, 1e-3),
                                        voltage=np.full(1000, np.nan))
    arrays[contract.FORCE_STATE] = _topic(contract.FORCE_STATE, np.arange(0, 1, 1e-3),
                                          f_act=np.nan)
    m = compute_metrics(arrays)
    _assert_clean(m)
    assert_allclose(m['steady_state_error_mm'], 0.25, rtol=1e-9)


def test_x_interpolated_when_sample_times_differ():
    t, arrays = _step_run()
    shifted = arrays[contract.STATE].copy()
    shifted[:, 0] += 0.4e-3                  # another clock: no common sample time
    shifted[:, 1] = np.interp(shifted[:, 0], t, arrays[contract.STATE][:, 1])
    arrays[contract.STATE] = shifted
    m = compute_metrics(arrays)
    assert_allclose(m['steady_state_error_mm'], 0.25, rtol=1e-3)


def test_wrong_shape_is_refused():
    with pytest.raises(MetricsError, match=r'/pneumrac/state: array of shape \(4, 3\)') as err:
        compute_metrics({contract.STATE: np.zeros((4, 3))})
    assert isinstance(err.value, PneumracError)


def test_metrics_of_a_bag_equal_metrics_of_its_arrays(tmp_path):
    _, arrays = _step_run()
    bag = write_arrays(tmp_path / 'run', arrays)
    assert compute_metrics(read_bag(bag)) == compute_metrics(arrays)


# -- the stricter hold metrics (p95 and true error) ---------------------------------------------

def test_p95_of_a_hold_that_hunts_half_of_its_window():
    """In each hold's last 0.5 s the error is 0.02 mm for 60 % of the samples and 0.3 mm for
    40 %: the mean (0.132 mm) hides the hunting, the 95th percentile (0.3 mm) does not."""
    t, arrays = _step_run(offsets=(0.0, 0.0, 0.0))
    phase = (t - 1.0) % 2.0
    tail = phase >= 1.5
    hunting = tail & (((phase - 1.5) * FS).astype(int) % 10 >= 6)
    off = np.where(hunting, 0.3, 0.02) * MM
    arrays[contract.MRAC_STATE][:, 1] = arrays[contract.STATE][:, 1] + off
    m = compute_metrics(arrays)
    assert_allclose(m['steady_state_error_mm'], 0.02 * 0.6 + 0.3 * 0.4, rtol=5e-3)
    assert_allclose(m['steady_state_error_p95_mm'], 0.3, rtol=1e-9)
    assert m['position_error_true_mm'] is None
    assert any(n.startswith('position_error_true_mm: needs /pneumrac/plant/truth')
               for n in m['missing'])


def test_p95_is_numpys_percentile_of_the_worst_hold():
    t, arrays = _step_run(offsets=(0.0, 0.0, 0.0))
    rng = np.random.default_rng(2)
    e = np.abs(rng.normal(0.0, 0.01, t.size)) * MM
    e[(t >= 4.5) & (t < 5.0)] *= 3.0                  # the second hold is the worst
    arrays[contract.MRAC_STATE][:, 1] = arrays[contract.STATE][:, 1] + e
    m = compute_metrics(arrays)
    sel = (t >= 4.5) & (t < 5.0)
    assert_allclose(m['steady_state_error_p95_mm'], np.percentile(e[sel], 95.0) / MM, rtol=1e-12)


def test_true_position_error_from_the_truth_topic():
    """A sensor that reads 0.1 mm short: the measured error says the axis is on target, the
    true position says it is 0.1 mm off (the mean |r - x_true| in the same windows)."""
    t, arrays = _step_run(offsets=(0.0, 0.0, 0.0), tau=0.01)
    r = arrays[contract.REFERENCE][:, 1]
    arrays[contract.MRAC_STATE][:, 1] = r            # on target as measured, x = r settled
    arrays[contract.STATE][:, 1] = r
    arrays[contract.PLANT_TRUTH] = _topic(contract.PLANT_TRUTH, t, x=r + 0.1 * MM)
    m = compute_metrics(arrays)
    _assert_clean(m)
    assert_allclose(m['steady_state_error_mm'], 0.0, atol=1e-12)
    assert_allclose(m['position_error_true_mm'], 0.1, rtol=1e-9)
