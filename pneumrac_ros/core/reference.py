"""Reference trajectories r(t): step, square, sine, ramp, chirp, constant and CSV samples.

Each returns (value, derivative); units are those of the target (m for
position, N for force). Before ``start_time`` every waveform holds its initial
level, so a run starts at rest.
"""

import csv
import math

import numpy as np

from .errors import TrajectoryError


def load_csv(path):
    """Two columns t, value (a header row is allowed); t strictly increasing, all finite."""
    try:
        with open(path, newline='', encoding='utf-8') as f:
            rows = [row for row in csv.reader(f) if row and not row[0].lstrip().startswith('#')]
    except OSError as exc:
        raise TrajectoryError(f'{path}: cannot read ({exc.strerror})') from None
    if rows and not _is_number(rows[0][0]):
        rows = rows[1:]
    if len(rows) < 2:
        raise TrajectoryError(f'{path}: need at least two rows of t,value')
    ts, vs = [], []
    for i, row in enumerate(rows, start=1):
        if len(row) < 2 or not _is_number(row[0]) or not _is_number(row[1]):
            raise TrajectoryError(f'{path}: data row {i}: expected two numbers t,value, got {row!r}')
        t, v = float(row[0]), float(row[1])
        if not (math.isfinite(t) and math.isfinite(v)):
            raise TrajectoryError(f'{path}: data row {i}: values must be finite')
        if ts and t <= ts[-1]:
            raise TrajectoryError(f'{path}: data row {i}: t must increase strictly ({t} after {ts[-1]})')
        ts.append(t)
        vs.append(v)
    return np.array(ts), np.array(vs)


def _is_number(text):
    try:
        float(text)
        return True
    except ValueError:
        return False


class Reference:
    """The reference_generator's trajectory, from its parameters."""

    def __init__(self, params):
        self.params = dict(params)
        self._table = None
        self._derive()

    def set_params(self, changes):
        self.params.update(changes)
        self._derive()

    def _derive(self):
        p = self.params
        if p['waveform'] == 'file':
            if not p['file']:
                raise TrajectoryError("waveform 'file' needs a CSV path in parameter 'file'")
            self._table = load_csv(p['file'])

    def __call__(self, t):
        p = self.params
        w = p['waveform']
        a, c, t0 = p['amplitude'], p['offset'], p['start_time']
        tau = t - t0
        if w == 'constant':
            return c, 0.0
        if w == 'file':
            ts, vs = self._table
            if t <= ts[0] or t >= ts[-1]:
                return float(vs[0] if t <= ts[0] else vs[-1]), 0.0
            i = int(np.searchsorted(ts, t, side='right'))
            slope = (vs[i] - vs[i - 1]) / (ts[i] - ts[i - 1])
            return float(vs[i - 1] + slope * (t - ts[i - 1])), float(slope)
        if w == 'step':
            return (c - a if tau < 0.0 else c + a), 0.0
        if w == 'square':
            if tau < 0.0 or p['frequency'] <= 0.0:
                return c - a, 0.0
            half = 0.5 / p['frequency']
            return (c + a if int(tau // half) % 2 == 0 else c - a), 0.0
        if w == 'sine':
            if tau < 0.0:
                return c, 0.0
            om = 2.0 * math.pi * p['frequency']
            return c + a * math.sin(om * tau), a * om * math.cos(om * tau)
        if w == 'ramp':
            rate = p['ramp_rate']
            if tau < 0.0 or rate == 0.0:
                return c, 0.0
            end = a / abs(rate)
            if tau >= end:
                return c + math.copysign(a, rate), 0.0
            return c + rate * tau, rate
        if w == 'chirp':
            if tau < 0.0:
                return c, 0.0
            f0, f1, T = p['chirp_f0'], p['chirp_f1'], p['chirp_duration']
            tau_c = min(tau, T)
            k = (f1 - f0) / T
            phase = 2.0 * math.pi * (f0 * tau_c + 0.5 * k * tau_c * tau_c)
            f = f0 + k * tau_c
            if tau > T:
                phase += 2.0 * math.pi * f1 * (tau - T)
                f = f1
            return c + a * math.sin(phase), a * 2.0 * math.pi * f * math.cos(phase)
        raise TrajectoryError(f'unknown waveform {w!r}')
