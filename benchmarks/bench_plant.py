"""The bench plant over several noise sequences: how much of its figure is the seed.

    .venv/bin/python benchmarks/bench_plant.py [--seeds 5] [--jobs 2]

``pneumrac report`` runs the bench plant (config/bench.yaml, the controllers of
config/hardware.yaml) with one noise sequence, ``plant_sim.noise_seed`` 1. Stick-slip
at a hold is sensitive to the noise, so one sequence can be lucky or unlucky: this runs
step_60mm, step_60mm_payload and sine_1hz offline with noise seeds 1..N (every sensor
noise of the plant draws from that seed) and prints, per scenario, each seed's
figure (the steady-state error of the worst step, or the sine's max tracking error)
with its status (:func:`pneumrac_ros.experiments.tolerances.classify`: a hold whose
true position moves more than 0.1 mm over its last 0.5 s is a limit cycle), and the
range over the seeds. Seed 1 is the report's run.
"""

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..'))

#: (scenario, metric) of each row: the figures of the README's bench column.
ROWS = (('step_60mm', 'steady_state_error_mm'),
        ('step_60mm_payload', 'steady_state_error_mm'),
        ('sine_1hz', 'tracking_error_max_mm'))


def run(seeds, jobs=None):
    """{scenario: [(seed, value mm, status)]} over noise seeds 1..seeds."""
    from pneumrac_ros.core import params as core_params
    from pneumrac_ros.experiments import tolerances as T
    from pneumrac_ros.experiments.report import BENCH_FILES
    from pneumrac_ros.experiments.sweep import sweep
    overlays = [core_params.config_path(f) for f in BENCH_FILES]
    points = [{'plant_sim.noise_seed': s} for s in range(1, seeds + 1)]
    out = {}
    for scenario, key in ROWS:
        results = sweep(scenario, points, jobs=jobs, overlays=overlays, measure=T.measure)
        out[scenario] = [(p['plant_sim.noise_seed'], (r.metrics or {}).get(key), T.classify(r.metrics))
                         for p, r in zip(points, results)]
    return out


def main(argv=None):
    from pneumrac_ros.argtypes import positive_int
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--seeds', type=positive_int, default=5, help='noise seeds 1..N (default 5)')
    ap.add_argument('--jobs', type=positive_int, help='worker processes (default: CPU count)')
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    table = run(args.seeds, args.jobs)
    print(f'bench plant (config/bench.yaml, controllers of config/hardware.yaml), noise seeds '
          f'1..{args.seeds}:')
    for (scenario, key), rows in zip(ROWS, table.values()):
        cells = [f'{s}: ' + (f'{v:.3f}' if v is not None else 'failed')
                 + ('' if st == 'ok' else f' ({st})') for s, v, st in rows]
        values = [v for _s, v, _st in rows if v is not None]
        hunts = sum(st != 'ok' for _s, _v, st in rows)
        span = f'{min(values):.3f}-{max(values):.3f} mm' if values else 'none'
        print(f'  {scenario} {key}: {span}; {hunts} of {len(rows)} not ok  [{"; ".join(cells)}]')
    print(f'({time.perf_counter() - t0:.0f} s)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
