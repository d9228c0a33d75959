"""Monte Carlo robustness study: the controllers, unchanged, on N plants drawn from the tolerance table.

    .venv/bin/python benchmarks/robustness.py [--n 50] [--seed 1] [--jobs 2] [--out results/robustness]
        [--controllers config/hardware.yaml] [--duration-step S] [--duration-sine S]

Each plant is a draw of :func:`pneumrac_ros.experiments.tolerances.draws` (the table is
:data:`~pneumrac_ros.experiments.tolerances.TOLERANCES`, printed in the README): its
``plant_sim`` values differ from config/paper.yaml's, while the controllers keep the
configuration of config/paper.yaml with ``--controllers`` on top (default
config/hardware.yaml: how the README says to run them on a real axis; ``--controllers
none`` for paper.yaml alone). Every plant runs offline on step_60mm and on sine_1hz
(:func:`pneumrac_ros.experiments.sweep.sweep`, ``--jobs`` worker processes).

Writes ``DIR/robustness.json`` (every draw: its overrides, status and metrics per
scenario) and ``DIR/robustness.png`` (the distribution of each metric against its
target, the failing draws marked), and prints the fraction of draws that meets each
target. A draw that hunts or limit-cycles, or that reaches the soft limits, is reported
as such (:func:`~pneumrac_ros.experiments.tolerances.classify`).
"""

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..'))

#: (scenario, metric, target, what): a draw meets a target when the metric is below it.
TARGETS = (
    ('step_60mm', 'steady_state_error_mm', 0.05, 'steady-state error, mean within the hold'),
    ('step_60mm', 'steady_state_error_p95_mm', 0.08, 'steady-state error, p95 within the hold'),
    ('sine_1hz', 'tracking_error_max_mm', 0.6, '1 Hz sine, max tracking error'),
)
#: Of the draws, this fraction must meet each target; and none may limit-cycle.
REQUIRED_FRACTION = 0.95
SCENARIOS = ('step_60mm', 'sine_1hz')


def run_study(n=50, seed=1, jobs=None, controllers=None, durations=None, log=print):
    """The study as a dict: ``draws`` (one entry a plant: overrides, and per scenario its
    status and metrics), ``targets`` (the fraction that meets each), ``statuses``.
    ``controllers``: params files over paper.yaml and the scenario (default: the package's
    config/hardware.yaml, not one relative to the working folder; () for none)."""
    from pneumrac_ros.core import params as core_params
    from pneumrac_ros.experiments import tolerances as T
    from pneumrac_ros.experiments.sweep import sweep
    if controllers is None:
        controllers = (core_params.config_path('hardware.yaml'),)
    durations = durations or {}
    points = T.draws(n, seed)
    out = [{'index': i, 'overrides': p, 'runs': {}} for i, p in enumerate(points)]
    for scenario in SCENARIOS:
        t0 = time.perf_counter()
        results = sweep(scenario, points, jobs=jobs, overlays=list(controllers),
                        duration=durations.get(scenario), measure=T.measure)
        for entry, r in zip(out, results):
            entry['runs'][scenario] = {'status': T.classify(r.metrics), 'metrics': r.metrics,
                                       'error': r.error}
        log(f'{scenario}: {n} plants in {time.perf_counter() - t0:.1f} s')
    targets = []
    for scenario, key, limit, what in TARGETS:
        values = [e['runs'][scenario]['metrics'].get(key) if e['runs'][scenario]['metrics']
                  else None for e in out]
        met = [v is not None and v < limit for v in values]
        targets.append({'scenario': scenario, 'metric': key, 'target': limit, 'what': what,
                        'met': sum(met), 'fraction': sum(met) / n,
                        'failing': [i for i, ok in enumerate(met) if not ok]})
    statuses = {s: {} for s in SCENARIOS}
    for e in out:
        for s in SCENARIOS:
            st = e['runs'][s]['status']
            statuses[s][st] = statuses[s].get(st, 0) + 1
    return {'n': n, 'seed': seed, 'controllers': list(controllers), 'draws': out,
            'targets': targets, 'statuses': statuses}


def passed(study):
    """Whether the study meets every floor: each target on REQUIRED_FRACTION of the draws
    and no draw limit-cycling or at a soft limit."""
    bad = sum(c for s in study['statuses'].values() for st, c in s.items() if st != 'ok')
    return bad == 0 and all(t['fraction'] >= REQUIRED_FRACTION for t in study['targets'])


def plot_study(study, path):
    """One panel per target: the metric of every draw (sorted), the target, the failing and
    the limit-cycling draws marked."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, len(study['targets']), figsize=(5 * len(study['targets']), 4))
    for ax, t in zip(axes, study['targets']):
        s, key = t['scenario'], t['metric']
        rows = []
        for e in study['draws']:
            m = e['runs'][s]['metrics'] or {}
            rows.append((m.get(key), e['runs'][s]['status'], e['index']))
        finite = [r for r in rows if r[0] is not None]
        finite.sort(key=lambda r: r[0])
        xs = range(len(finite))
        colors = ['tab:red' if st != 'ok' else ('tab:orange' if v >= t['target'] else 'tab:blue')
                  for v, st, _ in finite]
        ax.scatter(xs, [v for v, _, _ in finite], c=colors, s=14)
        for x, (v, st, i) in zip(xs, finite):
            if st != 'ok' or v >= t['target']:
                ax.annotate(str(i), (x, v), fontsize=6, xytext=(2, 2), textcoords='offset points')
        ax.axhline(t['target'], color='k', ls='--', lw=0.8, label=f'target {t["target"]:g} mm')
        ax.set_yscale('log')
        ax.set_xlabel('draws, sorted')
        ax.set_ylabel(f'{key} (mm)')
        ax.set_title(f'{s}: {t["met"]}/{study["n"]} below target', fontsize=9)
        ax.scatter([], [], c='tab:orange', s=14, label='above target')
        ax.scatter([], [], c='tab:red', s=14, label='limit cycle / soft limit')
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.suptitle(f'robustness: {study["n"]} plants (seed {study["seed"]}), controllers '
                 f'{", ".join(os.path.basename(c) for c in study["controllers"]) or "paper.yaml"}', fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    from pneumrac_ros.argtypes import positive_float, positive_int
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--n', type=positive_int, default=50, help='number of plants (default 50)')
    ap.add_argument('--seed', type=int, default=1, help='seed of the draws (default 1)')
    ap.add_argument('--jobs', type=positive_int, help='worker processes (default: CPU count)')
    ap.add_argument('--out', default='results/robustness',
                    help='output folder (default results/robustness/)')
    ap.add_argument('--controllers', nargs='+', metavar='FILE',
                    help="params files over paper.yaml and the scenario ('none': paper.yaml "
                         "alone; default the package's config/hardware.yaml)")
    ap.add_argument('--duration-step', type=positive_float, metavar='S',
                    help='step_60mm duration (default: the scenario\'s, 20 s)')
    ap.add_argument('--duration-sine', type=positive_float, metavar='S',
                    help='sine_1hz duration (default: the scenario\'s, 10 s)')
    args = ap.parse_args(argv)
    controllers = [] if args.controllers == ['none'] else args.controllers
    missing = [f for f in controllers or () if not os.path.isfile(f)]
    if missing:
        ap.error(f'--controllers: no such file: {", ".join(missing)}')
    t0 = time.perf_counter()
    study = run_study(args.n, args.seed, args.jobs, controllers,
                      {'step_60mm': args.duration_step, 'sine_1hz': args.duration_sine})
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, 'robustness.json'), 'w', encoding='utf-8') as f:
        json.dump(study, f, indent=1)
    plot_study(study, os.path.join(args.out, 'robustness.png'))
    for s, counts in study['statuses'].items():
        print(f'{s}: ' + ', '.join(f'{c} {st}' for st, c in sorted(counts.items())))
    for t in study['targets']:
        print(f'{t["scenario"]} {t["metric"]} < {t["target"]:g} mm: {t["met"]}/{study["n"]} '
              f'({100 * t["fraction"]:.0f} %)' + (f'; failing draws {t["failing"]}'
                                                  if t['failing'] else ''))
    ok = passed(study)
    print(f'{"PASS" if ok else "FAIL"}: every target on >= {100 * REQUIRED_FRACTION:.0f} % of the '
          f'draws and no limit cycle; {time.perf_counter() - t0:.0f} s; '
          f'{os.path.join(args.out, "robustness.json")}, robustness.png')
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
