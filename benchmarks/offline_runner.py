"""Time the offline closed loop: how much faster than real time is a 10 s experiment?

    .venv/bin/python benchmarks/offline_runner.py [--scenario step_60mm] [--repeat 3] [--profile]

Prints the best wall time of ``--repeat`` runs, the real-time factor, and with
``--profile`` where the time goes (cProfile, top functions by own time).
No ROS involved: this is the core library only.
"""

import argparse
import cProfile
import pstats
import sys
import time

from pneumrac_ros.core import params as P
from pneumrac_ros.core import runner


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--scenario', default='step_60mm')
    ap.add_argument('--duration', type=float, default=10.0)
    ap.add_argument('--repeat', type=int, default=3)
    ap.add_argument('--profile', action='store_true')
    args = ap.parse_args(argv)
    values, _ = P.scenario_params(args.scenario)
    plant = values['plant_sim']
    best = float('inf')
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        runner.run(values, duration=args.duration)
        best = min(best, time.perf_counter() - t0)
    physics_hz = plant['rate_hz'] * plant['physics_substeps']
    print(f'{args.scenario}: {args.duration:.1f} s simulated (control {plant["rate_hz"]:.0f} Hz, '
          f'physics {physics_hz:.0f} Hz) in {best:.3f} s best of {args.repeat}: '
          f'{args.duration / best:.1f}x real time, {best / args.duration:.3f} s per simulated second')
    if args.profile:
        prof = cProfile.Profile()
        prof.enable()
        runner.run(values, duration=args.duration)
        prof.disable()
        pstats.Stats(prof, stream=sys.stdout).sort_stats('tottime').print_stats(12)
    return 0


if __name__ == '__main__':
    sys.exit(main())
