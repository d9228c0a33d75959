"""Valve-command gaps: does the closed loop come back to sub-millimetre rest, or limit-cycle?

    .venv/bin/python benchmarks/command_gaps.py [--scenario step_60mm] [--kv 100 200]
        [--gaps-ms 5 10 15 20 30 40 60] [--starts 0.52 0.55 ...] [--delay-ms 0]
        [--duration 8.5] [--set mrac_controller.NAME=VALUE ...] [--jobs 1] [--rows]

What it measures: the offline closed loop of a step scenario (core objects only, no
ROS; sensor noise as the scenario file sets it) with one gap injected in the valve
commands: from sample time T on, for G ms, the plant keeps the last voltage it
got, as the valve does on hardware (or plant_sim) when commands stop coming (a
GC pause, a descheduled process). The controllers keep running on the measured
state during the gap; only their commands are lost. For every (T, G), and for
each kv of ``--kv``, it looks at the rest windows (the last 0.5 s of each step)
that start after the gap and reports

- ``ok``: the mean |xm - x| of every such window is below ``--ok-mm`` (0.05 mm):
  the loop recovered;
- ``LC a/f``: it did not, and in some later rest window x oscillates: a = half
  its peak-to-peak (mm, the largest over the windows), f = its frequency (Hz,
  upward crossings of the window's mean, with hysteresis): a limit cycle;
- ``off e``: it did not, and no window oscillates: the piston is stuck e mm (the
  largest mean |xm - x|) off target;
- a trailing ``*``: still off in the last rest window of the run.

The default start times are offsets of 20 ms to 1 s after the steps at 0.5 s and
2.5 s: inside the transient (the piston moving), at the end of it, and at rest.
``--delay-ms N`` adds a constant sample-to-command delay of N samples (the plant
gets the command computed N samples earlier), as a loop of separate processes on
hardware has 1-2 ms of. Prints one matrix per kv (rows: T, columns: G), then a
summary line; ``--rows`` also prints one line per run. Exit status 0.
"""

import argparse
import sys
import time
from collections import deque
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import yaml

from pneumrac_ros import contract as c
from pneumrac_ros.analysis.metrics import find_steps
from pneumrac_ros.core import params as P
from pneumrac_ros.core import runner
from pneumrac_ros.core.valve import NULL_VOLTAGE

REST_WINDOW_S = 0.5
LIMIT_CYCLE_MM = 0.25     # half peak-to-peak of x in a rest window: an oscillation, not noise
DEFAULT_STARTS = tuple(round(s + d, 3) for s in (0.5, 2.5)
                       for d in (0.02, 0.05, 0.08, 0.12, 0.2, 0.5, 1.0))


class CommandPath:
    """The valve-command path from the force controller to the plant, for runner.run's
    ``valve_hook``: a constant delay of ``delay`` samples, and one gap during which the
    plant holds the last voltage it got (sample times T <= t < T + G)."""

    def __init__(self, gap_start=None, gap_s=0.0, delay=0):
        self.gap_start, self.gap_s = gap_start, gap_s
        self.queue = deque([NULL_VOLTAGE] * delay)
        self.applied = NULL_VOLTAGE

    def __call__(self, loop, k, t, voltage):
        self.queue.append(voltage)
        v = self.queue.popleft()
        if (self.gap_start is not None and self.gap_s > 0.0
                and self.gap_start - 1e-9 <= t < self.gap_start + self.gap_s - 1e-9):
            return self.applied
        self.applied = v
        return v


def rest_windows(t, r, after):
    """(t0, t1) of the last REST_WINDOW_S of every step starting after ``after``."""
    starts = [s[0] for s in find_steps(t, r)]
    ends = starts[1:] + [float(t[-1])]
    out = []
    for ts, t1 in zip(starts, ends):
        t0 = t1 - REST_WINDOW_S
        if t1 - ts >= 1.0 and t0 >= after:
            out.append((t0, t1))
    return out


def _cycles(xs, hyst):
    """Upward crossings of the mean with hysteresis +-hyst (noise does not count)."""
    n, low = 0, False
    for v in xs:
        if v < -hyst:
            low = True
        elif v > hyst and low:
            n, low = n + 1, False
    return n


def classify(arrays, after, ok_mm, cycle_mm=LIMIT_CYCLE_MM):
    """Recovered or not, from the rest windows after ``after`` (s).

    Per window: the mean |xm - x| (the metric's steady-state error) and half the
    peak-to-peak of x. A window whose x swings by more than ``cycle_mm`` (half
    peak-to-peak) holds a limit cycle; one with a large error but a still piston
    is stuck off target.
    """
    st = arrays[c.STATE]
    ms = arrays[c.MRAC_STATE]
    rf = arrays[c.REFERENCE]
    t, x = st[:, 0], st[:, 1]
    e = ms[:, 4]
    wins = rest_windows(rf[:, 0], rf[:, 1], after)
    errs, amps, freqs = [], [], []
    for t0, t1 in wins:
        sel = (t >= t0) & (t < t1)
        errs.append(float(np.mean(np.abs(e[sel]))) * 1e3)
        xs = x[sel] - np.mean(x[sel])
        amps.append(0.5 * float(np.ptp(xs)) * 1e3)
        freqs.append(_cycles(xs, 0.25 * float(np.ptp(xs))) / (t1 - t0))
    nan = float('nan')
    res = dict(windows=len(wins), sse_mm=max(errs) if errs else nan,
               sse_last_mm=errs[-1] if errs else nan,
               bad=sum(1 for v in errs if v >= ok_mm), amp_mm=0.0, freq_hz=0.0,
               cycle=False, persists=bool(errs) and errs[-1] >= ok_mm)
    if errs:
        i = int(np.argmax(amps))
        if amps[i] > cycle_mm:
            res.update(cycle=True, amp_mm=amps[i], freq_hz=freqs[i])
    res['ok'] = bool(errs) and res['bad'] == 0
    return res


def run_case(values, gap_start, gap_ms, delay, duration, ok_mm):
    path = CommandPath(gap_start, gap_ms * 1e-3, delay)
    arrays = runner.run(values, duration=duration,
                        topics=(c.STATE, c.REFERENCE, c.MRAC_STATE), valve_hook=path)
    after = (gap_start or 0.0) + gap_ms * 1e-3
    return classify(arrays, after, ok_mm)


def _job(args):
    values, kv, gap_start, gap_ms, delay, duration, ok_mm = args
    t0 = time.perf_counter()
    res = run_case(values, gap_start, gap_ms, delay, duration, ok_mm)
    res.update(kv=kv, start=gap_start, gap_ms=gap_ms, wall=time.perf_counter() - t0)
    return res


def _parse_set(items):
    out = {}
    for item in items:
        key, sep, val = item.partition('=')
        node, _, name = key.partition('.')
        if not name or not sep:
            raise SystemExit(f'--set {item}: expected NODE.NAME=VALUE')
        try:
            v = yaml.safe_load(val)
        except yaml.YAMLError:
            raise SystemExit(f'--set {item}: cannot parse the value')
        out.setdefault(node, {})[name] = v
    return out


def cell(res):
    if res['ok']:
        return 'ok'
    mark = '*' if res['persists'] else ''
    if res['cycle']:
        return f"LC {res['amp_mm']:.1f}/{res['freq_hz']:.0f}{mark}"
    return f"off {res['sse_mm']:.2f}{mark}"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--scenario', default='step_60mm')
    ap.add_argument('--kv', type=float, nargs='+', default=None,
                    help='kv values to test (default: the scenario\'s)')
    ap.add_argument('--gaps-ms', type=float, nargs='+', default=[5, 10, 15, 20, 30, 40, 60])
    ap.add_argument('--starts', type=float, nargs='+', default=list(DEFAULT_STARTS),
                    help='gap start times T, s of sample time')
    ap.add_argument('--delay-ms', type=int, default=0,
                    help='constant sample-to-command delay, in samples of 1 ms')
    ap.add_argument('--duration', type=float, default=8.5,
                    help='simulated s per run (default 8.5: rest windows ending 2.5, 4.5, 6.5, 8.5 s)')
    ap.add_argument('--ok-mm', type=float, default=0.05)
    ap.add_argument('--set', action='append', default=[], metavar='NODE.NAME=VALUE',
                    help='override a parameter, e.g. mrac_controller.rest_integral_gain=0')
    ap.add_argument('--jobs', type=int, default=1)
    ap.add_argument('--rows', action='store_true', help='also print one line per run')
    args = ap.parse_args(argv)
    values, _ = P.scenario_params(args.scenario)
    for node, changes in _parse_set(args.set).items():
        if node not in values:
            raise SystemExit(f'--set: no node {node!r}')
        for name in changes:
            if name not in values[node]:
                raise SystemExit(f'--set: {node} has no parameter {name!r}')
        values[node].update(changes)
    kvs = args.kv or [values['mrac_controller']['kv']]
    jobs = []
    for kv in kvs:
        v = {k: dict(d) for k, d in values.items()}
        v['mrac_controller']['kv'] = kv
        jobs.append((v, kv, None, 0.0, args.delay_ms, args.duration, args.ok_mm))
        for s in args.starts:
            for g in args.gaps_ms:
                jobs.append((v, kv, s, g, args.delay_ms, args.duration, args.ok_mm))
    t0 = time.perf_counter()
    if args.jobs > 1:
        with ProcessPoolExecutor(args.jobs) as ex:
            results = list(ex.map(_job, jobs))
    else:
        results = [_job(j) for j in jobs]
    wall = time.perf_counter() - t0
    overrides = ', '.join(args.set) or 'none'
    print(f'{args.scenario}: one valve-command gap (plant holds its last voltage), '
          f'delay {args.delay_ms} ms, {args.duration:g} s per run, ok = rest error < {args.ok_mm:g} mm '
          f'in every later rest window; overrides: {overrides}')
    print('cells: ok | LC a/f: a limit cycle in a later rest window (a: half peak-to-peak of x, mm; '
          'f: Hz) | off e: no cycle, but stuck e mm (mean |xm - x|) off target; '
          '*: still off in the last rest window of the run')
    width = max(9, max(len(cell(r)) for r in results) + 1)
    summary = []
    for kv in kvs:
        rs = [r for r in results if r['kv'] == kv]
        base = rs[0]
        print(f'\nkv = {kv:g}: no gap: {cell(base)} (worst rest error {base["sse_mm"]:.3f} mm)')
        print('T [s] \\ G [ms]'.ljust(15) + ''.join(f'{g:g}'.rjust(width) for g in args.gaps_ms))
        for s in args.starts:
            line = f'{s:.3f}'.ljust(15)
            for g in args.gaps_ms:
                r = next(r for r in rs[1:] if r['start'] == s and r['gap_ms'] == g)
                line += cell(r).rjust(width)
            print(line)
        gaps = rs[1:]
        n_lc = sum(1 for r in gaps if not r['ok'])
        n_cycle = sum(1 for r in gaps if r['cycle'])
        n_persist = sum(1 for r in gaps if r['persists'])
        summary.append(f'kv={kv:g}: {n_lc}/{len(gaps)} gaps not recovered ({n_cycle} with a limit '
                       f'cycle), {n_persist} still off at the end of the run')
        if args.rows:
            print('  kv      T    G_ms  ok  windows  bad  sse_max_mm  sse_last_mm  amp_mm  freq_hz')
            for r in rs:
                print(f'  {kv:<5g} {r["start"] if r["start"] is not None else float("nan"):6.3f} '
                      f'{r["gap_ms"]:5g}  {int(r["ok"])}  {r["windows"]:7d}  {r["bad"]:3d}  '
                      f'{r["sse_mm"]:10.4f}  {r["sse_last_mm"]:11.4f}  {r["amp_mm"]:6.2f}  '
                      f'{r["freq_hz"]:7.1f}')
    print('\n' + '; '.join(summary) + f'. {len(results)} runs in {wall:.1f} s.')
    return 0


if __name__ == '__main__':
    sys.exit(main())
