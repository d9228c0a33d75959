"""Plants drawn from a tolerance table: how far a real bench may differ from the controllers' model.

:data:`TOLERANCES` is the table (the README's "Robustness" section prints the same), one
row per ``plant_sim`` parameter: how it is drawn around its value in the base params file
(config/paper.yaml). :func:`draw` turns a random generator into one plant (a dict of
``plant_sim.name: value`` overrides for :func:`.sweep.sweep`); :func:`draws` gives N of
them from a seed, the same N plants for the same seed on any machine. The controllers'
parameters are never drawn: a study measures one configuration of the controllers on
many plants.

:func:`measure` is what a worker of the study computes from a run: the metrics of
:func:`pneumrac_ros.analysis.compute_metrics` plus what tells a limit cycle or a run
into the soft limits from a merely poor run (:func:`classify` names it).
"""

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

#: The soft limits of the travel, m (config/hardware.yaml's soft_position_min/max).
SOFT_LIMIT_M = 0.045
#: A hold whose true position moves more than this (peak to peak, mm) over its last 0.5 s,
#: or a run whose error above 10 Hz has more than this RMS (mm) over any 0.5 s after the
#: first second, is hunting or limit-cycling, not settling.
HOLD_MOTION_MM = 0.1
OSCILLATION_RMS_MM = 0.25


@dataclass(frozen=True)
class Tolerance:
    """One row: ``name`` (a plant_sim parameter), ``how`` ('scale': base x U(lo, hi), 'log':
    base x log-uniform(lo, hi), 'uniform': U(lo, hi), 'offset': base + U(lo, hi), 'choice':
    one of ``choices``), its bounds, and ``why`` (where the range comes from)."""

    name: str
    how: str
    lo: float = 0.0
    hi: float = 0.0
    why: str = ''
    choices: tuple = ()
    unit: str = ''


TOLERANCES = (
    Tolerance('valve_max_area', 'scale', 0.8, 1.2, 'MPYE-5 nominal flow +-10 %, and the C_f '
              'folded into it', unit='x'),
    Tolerance('valve_null_offset', 'uniform', -0.1, 0.1, 'valve electronics zero drift',
              unit='V'),
    Tolerance('valve_dead_band', 'uniform', 0.005, 0.02, 'spool overlap of a production valve',
              unit='of travel'),
    Tolerance('valve_area_exponent', 'uniform', 1.0, 1.3, 'round ports open progressively'),
    Tolerance('valve_leakage_area', 'uniform', 0.0, 1.0e-7, 'spool clearance, new to worn '
              '(0-4 l/min ANR per path at supply)', unit='m^2'),
    Tolerance('valve_flow_asymmetry', 'uniform', -0.1, 0.1, 'flow 1->2 vs 1->4 of one valve'),
    Tolerance('dead_volume_a', 'log', 0.5, 2.0, 'tube length and fittings', unit='x'),
    Tolerance('dead_volume_b', 'log', 0.5, 2.0, 'tube length and fittings', unit='x'),
    Tolerance('polytropic_exponent', 'uniform', 1.0, 1.4, 'isothermal to adiabatic'),
    Tolerance('supply_pressure', 'uniform', 550.0e3, 700.0e3, 'regulator setting and drift',
              unit='Pa'),
    Tolerance('supply_drop', 'uniform', 0.0, 40.0e3, 'supply line and filter-regulator at '
              'full flow', unit='Pa'),
    Tolerance('coulomb_pos', 'uniform', 2.0, 7.0, 'seals: new, run-in, dry', unit='N'),
    Tolerance('coulomb_neg', 'uniform', 2.0, 7.0, 'independently of coulomb_pos', unit='N'),
    Tolerance('stribeck_force', 'uniform', 0.5, 3.0, 'break-away excess', unit='N'),
    Tolerance('viscous_friction', 'uniform', 10.0, 50.0, 'seal lubrication', unit='N*s/m'),
    Tolerance('friction_model', 'choice', choices=('karnopp', 'lugre'),
              why='stiction with or without pre-sliding'),
    Tolerance('payload_mass', 'uniform', 0.0, 1.0, 'an unmodelled payload from t = 0',
              unit='kg'),
    Tolerance('pressure_a_sensor_offset', 'uniform', -10.0e3, 10.0e3, 'SDE-16 zero error, 1 % '
              'of span', unit='Pa'),
    Tolerance('pressure_b_sensor_offset', 'uniform', -10.0e3, 10.0e3, 'as chamber a',
              unit='Pa'),
    Tolerance('pressure_a_sensor_gain_error', 'uniform', -0.01, 0.01, 'SDE-16 span error'),
    Tolerance('pressure_b_sensor_gain_error', 'uniform', -0.01, 0.01, 'SDE-16 span error'),
    Tolerance('position_sensor_gain_error', 'uniform', -0.005, 0.005, 'potentiometer span'),
    Tolerance('noise', 'log', 0.5, 2.0, 'every noise source of the sensors together (position '
              'white and mains, pressure, velocity channel)', unit='x'),
    Tolerance('velocity_noise_std', 'uniform', 0.0, 1.0e-3, 'differentiator output noise, '
              'before the noise factor', unit='m/s'),
    Tolerance('transport_delay_samples', 'uniform', 0.0, 2.0, 'DAQ output latency and the '
              'loop of processes', unit='samples'),
    Tolerance('sensor_delay_samples', 'choice', choices=(0, 1), why='ADC pipeline',
              unit='samples'),
    Tolerance('noise_seed', 'seed', why='each plant its own noise sequence'),
)

#: What the 'noise' row scales.
NOISE_PARAMS = ('position_noise_std', 'mains_noise_60hz', 'mains_noise_180hz',
                'pressure_noise_std', 'velocity_noise_std')


def draw(rng: np.random.Generator, base: Mapping[str, object],
         table: tuple[Tolerance, ...] = TOLERANCES) -> dict:
    """One plant: ``{'plant_sim.name': value}`` overrides drawn by ``table`` from ``rng``
    around ``base`` (the plant_sim parameters of the base params file). Every row draws
    once, in table order, so adding a row at the end leaves the earlier draws as they were."""
    out = {}
    noise = 1.0
    for row in table:
        u = float(rng.random())
        if row.how == 'choice':
            value = row.choices[min(int(u * len(row.choices)), len(row.choices) - 1)]
        elif row.how == 'seed':
            value = int(u * 2 ** 31)
        elif row.how == 'uniform':
            value = row.lo + (row.hi - row.lo) * u
        elif row.how == 'offset':
            value = float(base[row.name]) + row.lo + (row.hi - row.lo) * u
        elif row.how == 'scale':
            value = float(base[row.name]) * (row.lo + (row.hi - row.lo) * u)
        elif row.how == 'log':
            factor = math.exp(math.log(row.lo) + (math.log(row.hi) - math.log(row.lo)) * u)
            if row.name == 'noise':
                noise = factor
                continue
            value = float(base[row.name]) * factor
        else:
            raise ValueError(f'tolerance {row.name}: unknown kind {row.how!r}')
        out[row.name] = value
    for name in NOISE_PARAMS:
        out[name] = float(out.get(name, base[name])) * noise
    if 'payload_mass' in out:
        out['payload_time'] = 0.0
    return {f'plant_sim.{k}': v for k, v in out.items()}


def draws(n: int, seed: int = 1, base: Mapping[str, object] | None = None,
          table: tuple[Tolerance, ...] = TOLERANCES) -> list[dict]:
    """``n`` plants from ``seed`` (:func:`draw` each), around ``base`` (default: the
    plant_sim section of config/paper.yaml)."""
    if base is None:
        from ..core import params as P
        base = P.load_params([P.config_path('paper.yaml')])['plant_sim']
    rng = np.random.default_rng(seed)
    return [draw(rng, base, table) for _ in range(n)]


# ----------------------------------------------------------------------------- measuring a run

def _highpass_rms_windows(t, v, fs, window_s=0.5, cutoff_hz=10.0, start_s=1.0):
    from ..analysis.metrics import highpass_butter2
    hp = highpass_butter2(v, fs, cutoff_hz)
    worst = 0.0
    lo = t[0] + start_s
    while lo + window_s <= t[-1] + 1e-9:
        sel = (t >= lo) & (t < lo + window_s)
        if np.any(sel):
            worst = max(worst, float(np.sqrt(np.mean(hp[sel] ** 2))))
        lo += window_s
    return worst


def measure(arrays: Mapping[str, np.ndarray]) -> dict:
    """The metrics of a run (:func:`~pneumrac_ros.analysis.compute_metrics`) plus, from the
    noise-free truth: ``hold_motion_mm`` (the largest peak-to-peak of x_true over the last
    0.5 s of a hold of 1 s or more; None without steps), ``oscillation_rms_mm`` (the largest
    RMS over 0.5 s windows, after the first second, of x_m - x_true above 10 Hz) and
    ``position_abs_max_mm`` (the largest |x_true|). Module-level, for the sweep's workers."""
    from .. import contract as c
    from ..analysis.metrics import compute_metrics, find_steps
    m = compute_metrics(arrays)
    truth, mrac, ref = arrays.get(c.PLANT_TRUTH), arrays.get(c.MRAC_STATE), arrays.get(c.REFERENCE)
    m.update(hold_motion_mm=None, oscillation_rms_mm=None, position_abs_max_mm=None)
    if truth is None or not len(truth):
        return m
    t, x = truth[:, 0], truth[:, 1]
    m['position_abs_max_mm'] = float(np.max(np.abs(x)) * 1e3)
    steps = find_steps(ref[:, 0], ref[:, 1]) if ref is not None and len(ref) else []
    if mrac is not None and len(mrac) == len(truth) and not steps:
        # a step's own transient has content above 10 Hz: holds are judged by their motion
        fs = 1.0 / float(np.median(np.diff(t)))
        m['oscillation_rms_mm'] = _highpass_rms_windows(t, (mrac[:, 1] - x) * 1e3, fs)
    if steps:
        motion = []
        for k, (ts, _r0, _r1) in enumerate(steps):
            stop = steps[k + 1][0] if k + 1 < len(steps) else float(t[-1])
            if stop - ts < 1.0:
                continue
            sel = (t >= stop - 0.5) & (t <= stop)
            if np.any(sel):
                motion.append(float(np.ptp(x[sel])) * 1e3)
        if motion:
            m['hold_motion_mm'] = max(motion)
    return m


def classify(metrics: Mapping[str, object] | None) -> str:
    """'soft limit' (the axis reached the soft limits), 'limit cycle' (a hold hunts, or the
    error oscillates above 10 Hz), 'failed' (no metrics) or 'ok' (stable: the metrics then
    say how well)."""
    if metrics is None:
        return 'failed'
    if (metrics.get('position_abs_max_mm') or 0.0) >= SOFT_LIMIT_M * 1e3:
        return 'soft limit'
    if ((metrics.get('hold_motion_mm') or 0.0) > HOLD_MOTION_MM
            or (metrics.get('oscillation_rms_mm') or 0.0) > OSCILLATION_RMS_MM):
        return 'limit cycle'
    return 'ok'


__all__ = ['HOLD_MOTION_MM', 'NOISE_PARAMS', 'OSCILLATION_RMS_MM', 'SOFT_LIMIT_M', 'TOLERANCES',
           'Tolerance', 'classify', 'draw', 'draws', 'measure']
