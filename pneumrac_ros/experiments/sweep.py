"""Many offline runs of one scenario with parameters changed, on every core, with metrics.

For studies that need hundreds of runs (robustness, identification): each run is the
offline core loop (:func:`pneumrac_ros.core.runner.run`) of a scenario with some
parameters overridden, measured by :func:`pneumrac_ros.analysis.compute_metrics`; no
bag is written. Runs go to a pool of worker processes, one per core by default.

Python (the workers are spawned, fresh interpreters that import the calling script as a
module: a script keeps its work under ``if __name__ == '__main__':``)::

    from pneumrac_ros.experiments.sweep import grid, sweep

    if __name__ == '__main__':
        points = grid({'plant_sim.payload_mass': [0.0, 0.73], 'mrac_controller.kv': [100.0, 200.0]})
        for r in sweep('step_60mm', points, duration=5.0):
            print(r.overrides, r.metrics['steady_state_error_mm'])

Command line (``pneumrac sweep GRID.yaml [--jobs N] [--out results.json|.csv]``), with
a grid file such as::

    scenario: step_60mm          # a name from config/scenarios/ or a params file
    duration: 5.0                # s, optional (default: the scenario's)
    grid:                        # every combination (the last name varies fastest)
      plant_sim.payload_mass: [0.0, 0.73]
      mrac_controller.kv: [100.0, 200.0]
    runs:                        # optional: more points, each a set of overrides
      - {plant_sim.coulomb_pos: 5.0, plant_sim.coulomb_neg: 2.0}

An override is ``node.name: value`` for a parameter of that node's schema; every point
is checked (range, type, the rules between parameters) before anything runs, and a bad
one raises :class:`SweepError` naming it. A run that fails while running is reported in
its result (``error``), the others go on.
"""

import itertools
import multiprocessing
import os
import time
from collections.abc import Iterable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

from ..core.errors import PneumracError


class SweepError(PneumracError):
    """A grid file, override or point that cannot be run."""


@dataclass(frozen=True)
class RunResult:
    """One point of a sweep: its overrides, the run's metrics (None if it failed), the
    failure (empty if none) and the wall time of the run and its metrics, s."""

    overrides: dict
    metrics: dict | None
    error: str = ''
    wall_s: float = 0.0


def grid(axes: Mapping[str, Sequence[object]]) -> list[dict]:
    """Every combination of the values of ``axes`` (``{'node.name': [values]}``) as a list
    of override dicts, the last name varying fastest."""
    names = list(axes)
    return [dict(zip(names, combo)) for combo in itertools.product(*(axes[n] for n in names))]


def apply_overrides(values: Mapping[str, Mapping[str, object]],
                    overrides: Mapping[str, object]) -> dict:
    """A copy of ``values`` (``{node: {name: value}}``) with ``overrides`` (``{'node.name':
    value}``) applied and checked by the schema; raises SweepError naming the override."""
    from ..core import params as P
    out = {node: dict(v) for node, v in values.items()}
    for key, value in overrides.items():
        node, _, name = str(key).partition('.')
        if node not in P.SCHEMA or name not in P.SCHEMA[node]:
            raise SweepError(f"override '{key}': not a parameter (expected node.name, e.g. "
                             "mrac_controller.kv)")
        try:
            out[node][name] = P.SCHEMA[node][name].coerce(value)
        except PneumracError as err:
            raise SweepError(f"override '{key}': {err}") from None
    for node in {str(k).partition('.')[0] for k in overrides}:
        try:
            P.cross_check(node, out[node])
        except PneumracError as err:
            raise SweepError(f'overrides {dict(overrides)}: {node}: {err}') from None
    return out


def _run_point(task):
    """One run in a worker: (values, overrides, duration, measure) -> RunResult."""
    from ..analysis import compute_metrics
    from ..core import runner
    values, overrides, duration, measure = task
    t0 = time.perf_counter()
    try:
        metrics = (measure or compute_metrics)(runner.run(values, duration=duration))
    except (PneumracError, ArithmeticError) as err:
        return RunResult(overrides, None, f'{type(err).__name__}: {err}', time.perf_counter() - t0)
    return RunResult(overrides, metrics, '', time.perf_counter() - t0)


def sweep(scenario: str, points: Iterable[Mapping[str, object]], *, duration: float | None = None,
          params_file: str | None = None, jobs: int | None = None,
          overlays: Sequence[str] = (), measure=None) -> list[RunResult]:
    """Run ``scenario`` (overlaid on ``params_file``, default config/paper.yaml) once per
    point of ``points`` (override dicts), ``duration`` s each (default: the scenario's), in
    ``jobs`` worker processes (default: the CPU count; 1: in this process). Returns one
    :class:`RunResult` per point, in order. ``overlays``: params files applied after the
    scenario (config/hardware.yaml, say). ``measure``: a module-level function of the run's
    arrays that returns its metrics (default: :func:`~pneumrac_ros.analysis.compute_metrics`)."""
    from ..core import params as P
    if overlays:
        files = [params_file or P.config_path('paper.yaml'), P.scenario_path(scenario), *overlays]
        base = P.load_params(files)
    else:
        base, _ = P.scenario_params(scenario, params_file)
    points = [dict(p) for p in points]
    if duration is not None and not duration > 0:
        raise SweepError(f'duration must be > 0 s, got {duration!r}')
    tasks = [(apply_overrides(base, p), p, duration, measure) for p in points]   # all checked first
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(tasks)))
    if jobs == 1:
        return [_run_point(t) for t in tasks]
    # spawn: a fresh interpreter per worker, safe from a process that holds threads (rclpy)
    with ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context('spawn')) as pool:
        return list(pool.map(_run_point, tasks, chunksize=max(1, len(tasks) // (4 * jobs))))


def read_grid(path: str) -> dict:
    """A grid file (see the module docstring) as keyword arguments of :func:`sweep`."""
    import yaml
    try:
        with open(path, encoding='utf-8') as f:
            doc = yaml.safe_load(f)
    except OSError as err:
        raise SweepError(f'{path}: cannot read ({err.strerror})') from None
    except yaml.YAMLError:
        raise SweepError(f'{path}: not valid YAML') from None
    if not isinstance(doc, dict) or 'scenario' not in doc:
        raise SweepError(f"{path}: expected a mapping with 'scenario' (and 'grid' or 'runs')")
    unknown = set(doc) - {'scenario', 'params', 'duration', 'grid', 'runs'}
    if unknown:
        raise SweepError(f'{path}: unknown key {sorted(unknown)[0]!r} (known: scenario, params, '
                         'duration, grid, runs)')
    axes, runs = doc.get('grid') or {}, doc.get('runs') or []
    if not isinstance(axes, dict) or not all(isinstance(v, list) and v for v in axes.values()):
        raise SweepError(f"{path}: 'grid' maps node.name to a non-empty list of values")
    if not isinstance(runs, list) or not all(isinstance(r, dict) for r in runs):
        raise SweepError(f"{path}: 'runs' is a list of node.name: value mappings")
    points = (grid(axes) if axes else []) + runs
    if not points:
        raise SweepError(f"{path}: no points: give 'grid' or 'runs'")
    return {'scenario': str(doc['scenario']), 'points': points, 'duration': doc.get('duration'),
            'params_file': doc.get('params')}


def write_results(path: str, results: Sequence[RunResult]) -> None:
    """``results`` as JSON (a list of {overrides, metrics, error, wall_s}) or, for a path
    ending in .csv, one row a run: the override columns, then the metrics."""
    import csv
    import json
    from ..analysis import METRIC_KEYS
    with open(path, 'w', encoding='utf-8', newline='') as f:
        if str(path).endswith('.csv'):
            names = list(dict.fromkeys(k for r in results for k in r.overrides))
            w = csv.writer(f)
            w.writerow([*names, *METRIC_KEYS, 'error'])
            for r in results:
                m = r.metrics or {}
                w.writerow([*(r.overrides.get(n, '') for n in names),
                            *('' if m.get(k) is None else m[k] for k in METRIC_KEYS), r.error])
        else:
            json.dump([{'overrides': r.overrides, 'metrics': r.metrics, 'error': r.error,
                        'wall_s': r.wall_s} for r in results], f, indent=1)


# ----------------------------------------------------------------------------- the command

#: The metrics ``pneumrac sweep`` prints (all of them go to --out).
COLUMNS = ('steady_state_error_mm', 'tracking_error_max_mm', 'rise_time_s', 'fcpos_hat',
           'fcneg_hat')
_HELP = 'run a scenario over a grid of parameters offline, on every core'


def cmd_sweep(args) -> int:
    """``pneumrac sweep``: every point of a grid file; a table, and --out for all metrics."""
    spec = read_grid(args.grid)
    t0 = time.perf_counter()
    results = sweep(jobs=args.jobs, **spec)
    names = list(dict.fromkeys(k for r in results for k in r.overrides))
    print('  '.join([*names, *COLUMNS]))
    for r in results:
        cells = [str(r.overrides.get(n, '-')) for n in names]
        if r.metrics is None:
            cells.append(f'failed: {r.error}')
        else:
            cells += ['-' if r.metrics.get(k) is None else f'{r.metrics[k]:.4g}' for k in COLUMNS]
        print('  '.join(cells))
    print(f'{len(results)} runs of {spec["scenario"]} in {time.perf_counter() - t0:.1f} s')
    if args.out:
        write_results(args.out, results)
        print(f'results: {args.out}')
    return 0 if all(r.metrics is not None for r in results) else 1


def register(subparsers, jobs_option: dict) -> None:
    """Add ``pneumrac sweep`` to the ``pneumrac`` parser (``jobs_option``: the --jobs
    definition the other experiment commands use)."""
    p = subparsers.add_parser('sweep', help=_HELP, description=f'{_HELP}: once per point of a '
                              'grid file (this module says what it holds), in worker processes; '
                              'prints the main metrics of each run, --out writes all of them')
    p.add_argument('grid', help='grid file (YAML: scenario, duration, grid, runs)')
    p.add_argument('--jobs', **jobs_option)
    p.add_argument('--out', metavar='FILE', help='write every metric of every run (.json or .csv)')
    p.set_defaults(func=cmd_sweep)
