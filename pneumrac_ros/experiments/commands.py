"""CLI sub-commands that run experiments: ``pneumrac report`` and ``pneumrac demo``.

Each command turns bad input into a :class:`PneumracError` (one line); the
``pneumrac`` main prints it and exits 2. Heavy imports (the runner, rclpy,
matplotlib) happen inside the commands, so ``pneumrac --help`` stays fast.
"""

import argparse

from ..argtypes import positive_float, positive_int


def cmd_report(args):
    from .report import make_report
    path = make_report(out=args.out, scenarios=args.scenarios, ros=args.ros,
                       duration=args.duration, jobs=args.jobs, overwrite=args.overwrite,
                       bench=args.bench)
    print(f'report: {path}')
    return 0


def cmd_demo(args):
    """The README's main job: every experiment, offline and through the ROS nodes."""
    import time
    from .report import make_report
    out = args.out or f'results/demo-{time.strftime("%Y%m%d-%H%M%S")}'
    path = make_report(out=out, scenarios=args.scenarios, ros=True, jobs=args.jobs)
    print(f'report: {path}')
    return 0


#: The options that report and demo share, defined once so they read the same in both.
_SCENARIOS = dict(nargs='+', metavar='NAME',
                  help='scenarios to run (default: all of config/scenarios)')
_JOBS = dict(type=positive_int, metavar='N', help='offline worker processes (default: CPU count)')


def register(subparsers):
    """Add this module's sub-commands to the ``pneumrac`` parser."""
    p = subparsers.add_parser(
        'report', help="run the paper's experiments and write the side-by-side report",
        description="Run the paper's experiments offline (and on the ROS nodes when "
                    'available), analyse every bag, and write DIR/report.md and '
                    'DIR/results.json.')
    p.add_argument('--out', default='report', metavar='DIR',
                   help='output folder (default: report/)')
    p.add_argument('--scenarios', **_SCENARIOS)
    p.add_argument('--ros', action=argparse.BooleanOptionalAction, default=True,
                   help='also run through the ROS nodes when ROS is available (default: on)')
    p.add_argument('--duration', type=positive_float, metavar='S',
                   help='override every scenario duration, s')
    p.add_argument('--jobs', **_JOBS)
    p.add_argument('--overwrite', action='store_true',
                   help="replace the bags of an earlier report in DIR")
    p.add_argument('--bench', action=argparse.BooleanOptionalAction, default=True,
                   help='also run step_60mm, sine_1hz and step_60mm_payload offline on the bench '
                        'plant (config/bench.yaml) for the bench column (default: on)')
    p.set_defaults(func=cmd_report)

    p = subparsers.add_parser(
        'demo', help="the paper's experiments offline and through the ROS nodes, with report",
        description='Run every scenario offline and through the ROS nodes (lockstep, '
                    'separate processes), write bags, metrics, figures and report.md to a '
                    'new folder, and print its path.')
    p.add_argument('--out', metavar='DIR', help='output folder (default: results/demo-TIMESTAMP)')
    p.add_argument('--scenarios', **_SCENARIOS)
    p.add_argument('--jobs', **_JOBS)
    p.set_defaults(func=cmd_demo)

    from .sweep import register as register_sweep
    register_sweep(subparsers, _JOBS)
