"""The paper's metrics (design.md section 6) from recorded arrays.

``compute_metrics(arrays)`` takes ``{topic: ndarray (n, nfields)}`` laid out as
:data:`pneumrac_ros.contract.FIELDS` (what :func:`pneumrac_ros.bags.read_bag`
returns; a ``BagData`` is accepted too) and returns a JSON-ready dict. Inputs
are SI (m, s, N, V); results are in mm, s, N and V. Whatever cannot be computed
from the topics present is None, and ``result['missing']`` has one line per
None metric, ``'<key>: <why>'``. No NaN is ever returned.

Definitions (every choice the paper leaves open is made here, once):

- Steps: a *reference change* is a jump of ``r`` on /pneumrac/reference, a
  one-sample change larger than 5 % of the range of ``r`` and larger than ten
  times the median one-sample change (a sine, ramp or chirp sampled at the loop
  rate has none). Step k starts at its jump and ends at the next jump, or at
  the end of the run for the last one.
- ``steady_state_error_mm``: for each step, the mean of ``|xm - x|`` over the last
  0.5 s of the step; the largest over the steps. Steps shorter than 1 s are left
  out, the last included (their 0.5 s window would hold the transient, not a
  steady state). None when ``r`` has no jumps (a sine).
- ``steady_state_error_p95_mm``: the same windows, the 95th percentile of ``|xm - x|``
  in each (linear interpolation between order statistics, numpy's default); the largest
  over the steps. A mean hides a hold that hunts or sits off half the time; this does not.
- ``position_error_true_mm``: the same windows, the mean of ``|r - x_true|`` with x_true
  from /pneumrac/plant/truth (a simulator's noise-free position: what the axis really
  did, sensor offsets and noise included in the error); the largest over the steps.
  None where the truth topic is absent (a real axis, a bag recorded without it).
- ``rise_time_s``: for each step, the 10-90 % rise time of ``x`` between the
  step's start level (``r`` before the jump) and its target (``r`` after): the
  time from the first crossing of 10 % to the first crossing of 90 % after it,
  crossings interpolated linearly between samples. Median over the steps that
  reach 90 %.
- ``overshoot_mm``: for each step, the largest excursion of ``x`` past the
  target, in the step's direction (0 if none); the largest over the steps.
- ``tracking_error_max_mm``, ``tracking_error_rms_mm``: max and RMS of
  ``|xm - x|`` from the end of the first period on. With steps the start is
  the first step instant; otherwise the period of ``r`` is estimated from its
  upward crossings of mid-range and the start is one period after the first
  sample of the run (the earliest of the state and the reference: an observer
  that heard the reference late does not move the window).
- ``force_tracking_rms_n``: RMS of ``f_act - fd`` (/pneumrac/force/state) over the
  whole run except its first 0.1 s, where the force loop starts from rest
  before its first command (longer transients, steps, count: they are what the
  loop has to track).
- ``valve_chatter``: RMS, in V, of the valve ``voltage`` (/pneumrac/valve_cmd)
  after a 2nd-order Butterworth high-pass at 50 Hz (bilinear transform with
  pre-warping, at the sample rate 1/median(dt), filter started in its steady
  state for the first sample so a constant start adds nothing).
- ``fv_hat``, ``fcpos_hat``, ``fcneg_hat``: mean over the last 0.1 s of
  /pneumrac/mrac/state (N s/m, N, N).
- ``duration_s``: from the earliest to the latest sample time t of all topics.
  ``samples``: the number of /pneumrac/state samples (of the longest topic if
  there is no state), an int.

``x`` (/pneumrac/state) and ``xm`` (/pneumrac/mrac/state) are paired by equal
sample times t (rounded to 1 us); if they share none (different clocks), x is
interpolated linearly at the times of xm inside the overlap.
"""

from dataclasses import dataclass

import numpy as np

from .. import contract
from ..core.errors import PneumracError

MM = 1e3                    # m -> mm
STEADY_WINDOW_S = 0.5
MIN_STEP_S = 1.0
FORCE_SKIP_S = 0.1
CHATTER_CUTOFF_HZ = 50.0
ESTIMATE_WINDOW_S = 0.1
JUMP_RANGE_FRACTION = 0.05
JUMP_MEDIAN_FACTOR = 10.0

METRIC_KEYS = (
    'steady_state_error_mm', 'steady_state_error_p95_mm', 'position_error_true_mm', 'rise_time_s', 'overshoot_mm',
    'tracking_error_max_mm', 'tracking_error_rms_mm', 'force_tracking_rms_n',
    'valve_chatter', 'fv_hat', 'fcpos_hat', 'fcneg_hat', 'duration_s', 'samples',
)


class MetricsError(PneumracError):
    """Arrays that cannot be analysed (wrong shape for a contract topic)."""


@dataclass(frozen=True)
class MetricsNote:
    """Why ``metric`` is None: ``str(note)`` is the line stored in ``result['missing']``."""
    metric: str
    reason: str

    def __str__(self):
        return f'{self.metric}: {self.reason}'


def _columns(arrays, topic, *names):
    """Rows of ``topic`` with finite t, sorted by t, as one 1-D array per name (t first)."""
    a = arrays[topic]
    fields = contract.FIELDS[topic]
    t = a[:, 0]
    keep = np.isfinite(t)
    order = np.argsort(t[keep], kind='stable')
    rows = a[keep][order]
    return [rows[:, 0]] + [rows[:, fields.index(n)] for n in names]


def _validated(arrays):
    arrays = getattr(arrays, 'arrays', arrays)     # a bags.BagData works too
    out = {}
    for topic, a in arrays.items():
        if topic not in contract.FIELDS:
            continue
        a = np.asarray(a, dtype=float)
        n = len(contract.FIELDS[topic])
        if a.ndim != 2 or a.shape[1] != n:
            raise MetricsError(f'{topic}: array of shape {a.shape}, expected (rows, {n}) '
                               f'for fields {contract.label(topic)}')
        if a.shape[0]:
            out[topic] = a
    return out


def _float(v):
    """A finite Python float, or None."""
    if v is None:
        return None
    v = float(v)
    return v if np.isfinite(v) else None


def _rms(v):
    v = v[np.isfinite(v)]
    return float(np.sqrt(np.mean(v * v))) if v.size else None


def find_steps(t, r):
    """Reference changes of ``r(t)``: a list of (t_step, r_before, r_after), in time order.

    A jump is a one-sample change larger than 5 % of the range of r and larger
    than ten times the median one-sample change.
    """
    ok = np.isfinite(t) & np.isfinite(r)
    t, r = t[ok], r[ok]
    if r.size < 2:
        return []
    d = np.diff(r)
    span = float(np.max(r) - np.min(r))
    if span <= 0.0:
        return []
    threshold = max(JUMP_RANGE_FRACTION * span, JUMP_MEDIAN_FACTOR * float(np.median(np.abs(d))))
    idx = np.flatnonzero(np.abs(d) > threshold)
    return [(float(t[i + 1]), float(r[i]), float(r[i + 1])) for i in idx]


def estimate_period(t, r):
    """Period of a periodic ``r(t)`` from its upward crossings of mid-range, or None.

    Needs at least two upward crossings (the median of their spacing is the
    period), that is about two periods of data.
    """
    ok = np.isfinite(t) & np.isfinite(r)
    t, r = t[ok], r[ok]
    if r.size < 4:
        return None
    lo, hi = float(np.min(r)), float(np.max(r))
    if hi <= lo:
        return None
    d = r - 0.5 * (lo + hi)
    up = np.flatnonzero((d[:-1] < 0) & (d[1:] >= 0))
    if up.size < 2:
        return None
    # Crossing times interpolated between the two samples.
    tc = t[up] + (t[up + 1] - t[up]) * (-d[up]) / (d[up + 1] - d[up])
    period = float(np.median(np.diff(tc)))
    return period if period > 0 else None


def highpass_butter2(v, fs, fc):
    """``v`` through a 2nd-order Butterworth high-pass at ``fc`` Hz, sampled at ``fs`` Hz.

    Bilinear transform with the cut-off pre-warped; transposed direct form II
    with its state set so that a constant equal to v[0] passes as zero.
    """
    if not 0 < fc < fs / 2:
        raise MetricsError(f'high-pass cut-off {fc} Hz must lie in (0, fs/2 = {fs / 2} Hz)')
    k = np.tan(np.pi * fc / fs)
    norm = 1.0 + np.sqrt(2.0) * k + k * k
    b0 = 1.0 / norm
    b1, b2 = -2.0 * b0, b0
    a1 = 2.0 * (k * k - 1.0) / norm
    a2 = (1.0 - np.sqrt(2.0) * k + k * k) / norm
    x = np.asarray(v, dtype=float).tolist()
    y = [0.0] * len(x)
    if not x:
        return np.zeros(0)
    x0 = x[0]
    z2 = b2 * x0            # steady state: output 0 for a constant input x0
    z1 = -b0 * x0
    for i, xi in enumerate(x):
        yi = b0 * xi + z1
        z1 = b1 * xi - a1 * yi + z2
        z2 = b2 * xi - a2 * yi
        y[i] = yi
    return np.asarray(y)


def _pair(tx, x, tm, xm):
    """(t, x, xm) at common sample times, or x interpolated at xm's times."""
    kx = np.round(tx * 1e6).astype(np.int64)
    km = np.round(tm * 1e6).astype(np.int64)
    _, ix, im = np.intersect1d(kx, km, assume_unique=False, return_indices=True)
    if ix.size:
        return tm[im], x[ix], xm[im]
    inside = (tm >= tx[0]) & (tm <= tx[-1])
    if tx.size < 2 or not np.any(inside):
        return np.zeros(0), np.zeros(0), np.zeros(0)
    return tm[inside], np.interp(tm[inside], tx, x), xm[inside]


def _step_windows(steps, t_end):
    """(t_start, t_stop, r_before, r_after, is_last) of each step."""
    out = []
    for k, (ts, r0, r1) in enumerate(steps):
        last = k + 1 == len(steps)
        stop = t_end if last else steps[k + 1][0]
        out.append((ts, stop, r0, r1, last))
    return out


def _hold_windows(steps, t, e):
    """The finite values of ``e(t)`` in the last STEADY_WINDOW_S of each step that lasts
    MIN_STEP_S or more (the last step ending at the last sample): one array a step."""
    out = []
    for ts, stop, _r0, _r1, last in _step_windows(steps, float(t[-1])):
        if stop - ts < MIN_STEP_S:
            continue
        sel = (t >= stop - STEADY_WINDOW_S) & ((t <= stop) if last else (t < stop))
        v = e[sel]
        v = v[np.isfinite(v)]
        if v.size:
            out.append(v)
    return out


def _first_crossing(t, p, level):
    """First time p(t) reaches ``level`` (interpolated), or None."""
    idx = np.flatnonzero(p >= level)
    if not idx.size:
        return None
    i = idx[0]
    if i == 0 or not np.isfinite(p[i - 1]) or p[i] == p[i - 1]:
        return float(t[i])
    return float(t[i - 1] + (t[i] - t[i - 1]) * (level - p[i - 1]) / (p[i] - p[i - 1]))


def _rise_time(t, x, r0, r1):
    p = (x - r0) / (r1 - r0)
    p = np.where(np.isfinite(p), p, -np.inf)
    t10 = _first_crossing(t, p, 0.1)
    if t10 is None:
        return None
    after = t >= t10
    # From the 10 % crossing on (keep the sample before it for interpolation).
    i0 = max(int(np.argmax(after)) - 1, 0)
    t90 = _first_crossing(t[i0:], p[i0:], 0.9)
    if t90 is None or t90 < t10:
        return None
    return t90 - t10


def compute_metrics(arrays):
    """The paper's metrics from ``{topic: ndarray (n, nfields)}``; see the module docstring."""
    arrays = _validated(arrays)
    result = dict.fromkeys(METRIC_KEYS)
    notes = []

    def note(keys, reason):
        for key in keys:
            notes.append(MetricsNote(key, reason))

    def absent(topic):
        return f'needs {topic}, which has no data'

    state = _columns(arrays, contract.STATE, 'x') if contract.STATE in arrays else None
    ref = _columns(arrays, contract.REFERENCE, 'r') if contract.REFERENCE in arrays else None
    mrac = (_columns(arrays, contract.MRAC_STATE, 'xm', 'fv_hat', 'fcpos_hat', 'fcneg_hat')
            if contract.MRAC_STATE in arrays else None)

    # -- run size ----------------------------------------------------------------
    if arrays:
        starts = [np.nanmin(a[:, 0]) for a in arrays.values() if np.any(np.isfinite(a[:, 0]))]
        ends = [np.nanmax(a[:, 0]) for a in arrays.values() if np.any(np.isfinite(a[:, 0]))]
        result['duration_s'] = _float(max(ends) - min(starts)) if starts else None
        result['samples'] = int(arrays[contract.STATE].shape[0] if state is not None
                                else max(a.shape[0] for a in arrays.values()))
    else:
        note(('duration_s', 'samples'), 'no contract topic has data')

    # -- reference structure ---------------------------------------------------------
    steps = find_steps(ref[0], ref[1]) if ref is not None else []
    step_keys = ('steady_state_error_mm', 'steady_state_error_p95_mm', 'position_error_true_mm',
                 'rise_time_s', 'overshoot_mm')
    tracking_keys = ('tracking_error_max_mm', 'tracking_error_rms_mm')

    # e = |xm - x| at paired times; pair_why says why there is none.
    paired, pair_why = None, None
    if state is None or mrac is None:
        pair_why = absent(contract.STATE if state is None else contract.MRAC_STATE)
    else:
        te, xe, xme = _pair(state[0], state[1], mrac[0], mrac[1])
        if te.size:
            paired = (te, np.abs(xme - xe))
        else:
            pair_why = 'state and mrac/state do not overlap in time'

    # -- step metrics -------------------------------------------------------------------
    if ref is None:
        note(step_keys, absent(contract.REFERENCE))
    elif not steps:
        note(step_keys, 'the reference has no jumps (not a step/square run)')
    else:
        if state is None:
            note(('rise_time_s', 'overshoot_mm'), absent(contract.STATE))
        else:
            tx, x = state
            rises, overs = [], []
            for ts, stop, r0, r1, last in _step_windows(steps, float(tx[-1])):
                sel = (tx >= ts) & ((tx <= stop) if last else (tx < stop))
                if not np.any(sel):
                    continue
                rise = _rise_time(tx[sel], x[sel], r0, r1)
                if rise is not None:
                    rises.append(rise)
                past = np.sign(r1 - r0) * (x[sel] - r1)
                past = past[np.isfinite(past)]
                if past.size:
                    overs.append(max(float(np.max(past)), 0.0) * MM)
            if rises:
                result['rise_time_s'] = _float(np.median(rises))
            else:
                note(('rise_time_s',), 'x reaches 90 % of no step')
            if overs:
                result['overshoot_mm'] = _float(max(overs))
            else:
                note(('overshoot_mm',), 'no state samples during any step')
        hold_keys = ('steady_state_error_mm', 'steady_state_error_p95_mm')
        if paired is None:
            note(hold_keys, pair_why)
        else:
            te, e = paired
            windows = _hold_windows(steps, te, e)
            if windows:
                result['steady_state_error_mm'] = _float(max(np.mean(v) for v in windows) * MM)
                result['steady_state_error_p95_mm'] = _float(
                    max(np.percentile(v, 95.0) for v in windows) * MM)
            else:
                note(hold_keys, f'no step lasted {MIN_STEP_S:g} s (too short to settle)')
        if contract.PLANT_TRUTH not in arrays:
            note(('position_error_true_mm',), absent(contract.PLANT_TRUTH)
                 + ' (a simulator\'s noise-free position)')
        else:
            tt, xt = _columns(arrays, contract.PLANT_TRUTH, 'x')
            tr, rr, xtrue = _pair(ref[0], ref[1], tt, xt)
            windows = _hold_windows(steps, tr, np.abs(rr - xtrue)) if tr.size else []
            if windows:
                result['position_error_true_mm'] = _float(max(np.mean(v) for v in windows) * MM)
            else:
                note(('position_error_true_mm',), 'the truth and the reference do not overlap in '
                     f'a step of {MIN_STEP_S:g} s or more')

    # -- tracking error -------------------------------------------------------------------
    if paired is None:
        note(tracking_keys, pair_why)
    elif ref is None:
        note(tracking_keys, absent(contract.REFERENCE) + ' (to find the end of the first period)')
    else:
        start = steps[0][0] if steps else None
        if start is None:
            period = estimate_period(ref[0], ref[1])
            if period is not None:
                first = float(ref[0][0]) if state is None else min(float(ref[0][0]), float(state[0][0]))
                start = first + period
        if start is None:
            note(tracking_keys, 'the reference has neither jumps nor a period '
                 '(fewer than two periods recorded?)')
        else:
            te, e = paired
            v = e[te >= start]
            v = v[np.isfinite(v)]
            if v.size:
                result['tracking_error_max_mm'] = _float(np.max(v) * MM)
                result['tracking_error_rms_mm'] = _float(_rms(v) * MM)
            else:
                note(tracking_keys, f'no samples after the first period (t >= {start:g} s)')

    # -- force loop ---------------------------------------------------------------------------
    if contract.FORCE_STATE in arrays:
        tf, fa, fd = _columns(arrays, contract.FORCE_STATE, 'f_act', 'fd')
        sel = tf >= tf[0] + FORCE_SKIP_S
        rms = _rms(fa[sel] - fd[sel]) if np.any(sel) else None
        if rms is None:
            note(('force_tracking_rms_n',), f'no force samples after the first {FORCE_SKIP_S} s')
        result['force_tracking_rms_n'] = _float(rms)
    else:
        note(('force_tracking_rms_n',), absent(contract.FORCE_STATE))

    # -- valve chatter -------------------------------------------------------------------------
    if contract.VALVE_CMD in arrays:
        tv, volt = _columns(arrays, contract.VALVE_CMD, 'voltage')
        ok = np.isfinite(volt)
        tv, volt = tv[ok], volt[ok]
        dt = np.diff(tv)
        dt = dt[dt > 0]
        fs = 1.0 / float(np.median(dt)) if dt.size else 0.0
        if volt.size < 3 or fs <= 2 * CHATTER_CUTOFF_HZ:
            note(('valve_chatter',), f'valve_cmd sampled at {fs:.4g} Hz, needs more than '
                 f'{2 * CHATTER_CUTOFF_HZ:g} Hz for the {CHATTER_CUTOFF_HZ:g} Hz high-pass')
        else:
            result['valve_chatter'] = _float(_rms(highpass_butter2(volt, fs, CHATTER_CUTOFF_HZ)))
    else:
        note(('valve_chatter',), absent(contract.VALVE_CMD))

    # -- final friction estimates -----------------------------------------------------------------
    estimate_keys = ('fv_hat', 'fcpos_hat', 'fcneg_hat')
    if mrac is None:
        note(estimate_keys, absent(contract.MRAC_STATE))
    else:
        tm = mrac[0]
        sel = tm >= tm[-1] - ESTIMATE_WINDOW_S
        for key, col in zip(estimate_keys, mrac[2:]):
            v = col[sel]
            v = v[np.isfinite(v)]
            result[key] = _float(np.mean(v)) if v.size else None
            if not v.size:
                note((key,), f'no finite value in the last {ESTIMATE_WINDOW_S} s')

    result['missing'] = [str(n) for n in notes]
    return result


__all__ = ['METRIC_KEYS', 'MetricsError', 'MetricsNote', 'compute_metrics', 'estimate_period',
           'find_steps', 'highpass_butter2']
