"""Late controller cycles, offline: what the bridge's command_hold_s rule does for a held piston.

    .venv/bin/python benchmarks/late_cycles.py [--seeds 40] [--scenario step_60mm]
        [--hold-ms 2.5] [--hold-velocity 0.02] [--from-bags BAG ...] [--scale 1]
        [--delay-samples 1] [--params FILE ...] [--jobs 2]

A loop without real-time priority answers most sensor frames within a millisecond, but
now and then a cycle comes late: the process was descheduled, and for those samples the
device keeps applying the last command it got. This benchmark replays such late cycles
into the offline closed loop (core objects, no ROS; config/paper.yaml, the scenario, then
config/hardware.yaml, as on a real axis, and any ``--params`` files after it, e.g.
config/stiction.yaml; the plant gets ``--delay-samples`` of transport
delay and a noise seed per run) and runs every seed twice over the same late cycles:

- ``kept``: the plant keeps the last voltage through a late cycle (a device on its own);
- ``null at rest``: the bridge's rule (hardware_bridge ``command_hold_s``,
  ``command_hold_velocity``; docs/hardware.md): at sample k, if no command has answered
  a sample of the last ``--hold-ms`` and the measured |x'| is below ``--hold-velocity``,
  the valve is at null until the next command.

The late cycles: at each sample a late cycle of g samples starts with the probability
of the table (g - 1 samples get no new command). The default table was measured from
the bags of two HIL runs of this machine (``benchmarks/hil_loop.py --keep``, composed,
normal scheduling; per 20000 samples: 155 of 2, 25 of 3, 9 of 4, 5 of 5, 3 of 6, 1 of 7,
2 of 8, 1 of 29); ``--from-bags`` takes it from recorded bags instead (the gaps between
the sample times the valve commands answer), ``--scale`` multiplies every probability.

Prints, for each variant, the seeds whose holds stay below 0.05 mm (mean |x_m - x| of
the last 0.5 s of every step, the worst step) and p95 below 0.08 mm, the seeds that hunt
(:func:`pneumrac_ros.experiments.tolerances.classify`), the median and worst; for a
scenario without steps, the max tracking error. Exit status 0.
"""

import argparse
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..'))

from pneumrac_ros.core.valve import NULL_VOLTAGE  # noqa: E402

#: (g, probability per sample) of a late cycle of g samples, from two HIL runs (see above).
MEASURED = ((2, 155 / 20000), (3, 25 / 20000), (4, 9 / 20000), (5, 5 / 20000),
            (6, 3 / 20000), (7, 1 / 20000), (8, 2 / 20000), (29, 1 / 20000))


def table_from_bags(paths):
    """The late-cycle table of recorded runs: per sample, the probability of each gap g
    (>= 2 sample periods, the period the bag's state stamps show) between consecutive
    sample times that valve commands answered."""
    from pneumrac_ros import bags
    from pneumrac_ros import contract as c
    counts, samples = {}, 0
    for path in paths:
        try:
            arrays = bags.read_bag(path).arrays
        except bags.BagError as exc:
            raise SystemExit(f'--from-bags: {exc}') from None
        state = arrays.get(c.STATE)
        if state is None or len(state) < 2 or c.VALVE_CMD not in arrays:
            continue
        period = float(np.median(np.diff(state[:, 0])))
        ticks = np.unique(np.round(arrays[c.VALVE_CMD][:, 0] / period).astype(np.int64))
        samples += len(state)
        for g in np.diff(ticks):
            if g >= 2:
                counts[int(g)] = counts.get(int(g), 0) + 1
    if not samples:
        raise SystemExit('--from-bags: no state and valve commands in those bags')
    return tuple((g, n / samples) for g, n in sorted(counts.items()))


class LateCycles:
    """runner.run's ``valve_hook``: late cycles drawn from ``table`` with ``seed``; with
    ``hold_s`` > 0 the bridge's rule puts the valve at null in a late cycle at rest."""

    def __init__(self, table, seed, hold_s=0.0, hold_velocity=0.02):
        self.rng = np.random.default_rng(seed)
        self.gs = [g for g, _ in table]
        self.cum = np.cumsum([p for _, p in table])
        self.hold_s, self.hold_velocity = hold_s, hold_velocity
        self.left = 0              # samples of the current late cycle still to come
        self.applied = NULL_VOLTAGE
        self.since = 0             # samples since the last command reached the plant

    def __call__(self, loop, k, t, voltage):
        if self.left == 0:
            u = self.rng.random()
            i = int(np.searchsorted(self.cum, u, side='right'))
            if i < len(self.gs):
                self.left = self.gs[i] - 1
        if self.left > 0:
            self.left -= 1
            self.since += 1
            xdot = loop.plant.measured[2]
            if (self.hold_s > 0.0 and self.since * loop.dt > self.hold_s + 1e-12
                    and abs(xdot) < self.hold_velocity):
                return NULL_VOLTAGE       # the bridge's valve_null_voltage
            return self.applied
        self.since = 0
        self.applied = voltage
        return voltage


def _job(task):
    from pneumrac_ros.core import params as P
    from pneumrac_ros.core import runner
    from pneumrac_ros.experiments import tolerances as T
    from pneumrac_ros.experiments.sweep import apply_overrides
    scenario, seed, table, hold_s, hold_velocity, delay, extra = task
    files = [P.config_path('paper.yaml'), P.scenario_path(scenario), P.config_path('hardware.yaml'),
             *extra]
    values = apply_overrides(P.load_params(files), {'plant_sim.noise_seed': seed,
                                                    'plant_sim.transport_delay_samples': delay})
    hook = LateCycles(table, seed, hold_s, hold_velocity)
    m = T.measure(runner.run(values, valve_hook=hook))
    return m, T.classify(m)


def summary(name, results):
    ss = np.array([m['steady_state_error_mm'] if m['steady_state_error_mm'] is not None
                   else np.nan for m, _ in results])
    n = len(results)
    hunt = sum(st != 'ok' for _, st in results)
    if np.all(np.isnan(ss)):
        mx = np.array([m['tracking_error_max_mm'] for m, _ in results])
        return (f'{name:>13}: max tracking error median {np.median(mx):.3f} mm, worst {mx.max():.3f} '
                f'mm; {hunt} of {n} limit-cycle')
    p95 = np.array([m['steady_state_error_p95_mm'] for m, _ in results])
    return (f'{name:>13}: holds < 0.05 mm on {int(np.sum(ss < 0.05))} of {n}, p95 < 0.08 mm on '
            f'{int(np.sum(p95 < 0.08))}; {hunt} hunt; worst-step error median {np.median(ss):.3f} '
            f'mm, worst {np.max(ss):.3f} mm')


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seeds', type=int, default=40, help='runs per variant (noise and late-cycle seeds)')
    ap.add_argument('--scenario', default='step_60mm')
    ap.add_argument('--hold-ms', type=float, default=2.5, help="the rule's command_hold_s, in ms")
    ap.add_argument('--hold-velocity', type=float, default=0.02, help="the rule's command_hold_velocity, m/s")
    ap.add_argument('--from-bags', nargs='+', metavar='BAG', help='take the late-cycle table from these bags')
    ap.add_argument('--scale', type=float, default=1.0, help='multiply every probability of the table')
    ap.add_argument('--delay-samples', type=float, default=1.0, help="the plant's transport delay")
    ap.add_argument('--params', nargs='+', default=[], metavar='FILE',
                    help='params files after config/hardware.yaml (e.g. config/stiction.yaml)')
    ap.add_argument('--jobs', type=int, default=os.cpu_count() or 1)
    args = ap.parse_args(argv)
    if args.seeds < 1 or args.scale < 0 or args.hold_ms <= 0:
        raise SystemExit('--seeds must be >= 1, --scale >= 0, --hold-ms > 0')
    missing = [f for f in args.params if not os.path.isfile(f)]
    if missing:
        raise SystemExit(f'--params: no such file: {", ".join(missing)}')
    table = table_from_bags(args.from_bags) if args.from_bags else MEASURED
    table = tuple((g, p * args.scale) for g, p in table)
    print(f'{args.scenario}, {args.seeds} seeds, transport delay {args.delay_samples:g} samples; late '
          f'cycles per 1000 samples: {1000 * sum(p for _, p in table):.2f} '
          f'({", ".join(f"{g}: {1000 * p:.3g}" for g, p in table)})')
    t0 = time.perf_counter()
    variants = (('kept', 0.0), ('null at rest', 1e-3 * args.hold_ms))
    extra = tuple(os.path.abspath(f) for f in args.params)
    tasks = [(args.scenario, seed, table, hold, args.hold_velocity, args.delay_samples, extra)
             for _, hold in variants for seed in range(1, args.seeds + 1)]
    with ProcessPoolExecutor(max(1, args.jobs)) as ex:
        results = list(ex.map(_job, tasks))
    for i, (name, _) in enumerate(variants):
        print(summary(name, results[i * args.seeds:(i + 1) * args.seeds]))
    print(f'({time.perf_counter() - t0:.0f} s; the rule: null after {args.hold_ms:g} ms without a '
          f'command, while |xdot| < {args.hold_velocity:g} m/s)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
