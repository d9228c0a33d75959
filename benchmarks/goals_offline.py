"""The goals benchmark's 20 mm moves offline: in_position, settle error and overshoot in a second.

    .venv/bin/python benchmarks/goals_offline.py [--moves 12] [--seeds 1 2 3 4 5]
        [--params FILE ...] [--set NODE.NAME=VALUE ...] [--spacing 1.5]

The moves of ``benchmarks/goals.py`` (each 20 mm from the last, up or down at random
by ``--seed``, within +-40 mm) run through ``core.runner.run`` on config/paper.yaml and
config/scenarios/goals.yaml (``--params`` files on top, e.g. config/hardware.yaml,
config/bench.yaml; ``--set`` single values, e.g. ``mrac_controller.rest_error=0.0005``),
in lockstep with no loop delay: a goal every ``--spacing`` s, taken by the reference
generator's shaper as the node takes one. Per move, as the ROS benchmark measures it:
the time from the goal to in_position true (``core.goals.MotionComplete`` on the
measured position, with the node's position_tolerance, settle_time and
position_window_s), the settle error (the noise-free position's mean over the 0.2 s
after in_position, against the goal) and the overshoot (its furthest excursion past
the goal). Prints a line per seed and the summary against the floors of the issue.

What it is for: tuning the at-rest rules against in_position in seconds instead of
minutes over ROS (the ROS benchmark's figures are within a few tens of milliseconds of
these: the realtime loop's ~0.1 ms of delay and its timing are what it adds).
"""

import argparse
import os
import random
import statistics
import sys

import numpy as np
import yaml

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..'))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from goals import FLOORS, RANGE, SETTLE_WINDOW, STEP  # noqa: E402  (the ROS benchmark's moves)

from pneumrac_ros import contract as c  # noqa: E402
from pneumrac_ros.core import params as core_params  # noqa: E402
from pneumrac_ros.core.goals import MotionComplete  # noqa: E402
from pneumrac_ros.core.runner import run  # noqa: E402
from pneumrac_ros.experiments.sweep import SweepError, apply_overrides  # noqa: E402

FIRST_GOAL_S = 0.5


def goal_sequence(seed, moves, start=0.0):
    """The goals of benchmarks/goals.py for ``seed``: each STEP from the last, within +-RANGE."""
    rng = random.Random(seed)
    goals, x_goal = [], start
    for _ in range(moves):
        sign = rng.choice((-1.0, 1.0))
        goal = round(x_goal + sign * STEP, 6)
        if not -RANGE <= goal <= RANGE:
            goal = round(x_goal - sign * STEP, 6)
        goals.append(goal)
        x_goal = goal
    return goals


def load(files, settings):
    """paper.yaml, the goals scenario, ``files``, then ``settings`` ('node.name=value', checked
    by the schema as ``pneumrac sweep`` checks its grid), in lockstep."""
    params = core_params.load_params([core_params.config_path('paper.yaml'),
                                      core_params.scenario_path('goals'), *files])
    overrides = {}
    for item in settings:
        key, sep, text = item.partition('=')
        if not sep or '.' not in key:
            raise SystemExit(f'--set {item!r}: expected NODE.NAME=VALUE')
        try:
            overrides[key] = yaml.safe_load(text)
        except yaml.YAMLError:
            raise SystemExit(f'--set {item!r}: cannot parse the value') from None
    try:
        params = apply_overrides(params, overrides)
    except SweepError as err:
        raise SystemExit(f'--set: {err}') from None
    for values in params.values():
        if 'mode' in values:
            values['mode'] = 'lockstep'
    return params


def moves(params, goals, spacing):
    """[(time to in_position or None, settle error, overshoot)] of each goal, m and s."""
    schedule = [(FIRST_GOAL_S + k * spacing, g) for k, g in enumerate(goals)]
    pending = list(reversed(schedule))

    def take_goals(loop, _k, t, voltage):
        while pending and t >= pending[-1][0] - 1e-9:
            loop.reference.goals.goal(t, pending.pop()[1])
        return voltage

    arrays = run(params, duration=FIRST_GOAL_S + len(goals) * spacing,
                 topics=[c.STATE, c.REFERENCE, c.PLANT_TRUTH], valve_hook=take_goals)
    state, ref, truth = arrays[c.STATE], arrays[c.REFERENCE], arrays[c.PLANT_TRUTH]
    p = params['reference_generator']
    out = []
    for t_goal, goal in schedule:
        window = (state[:, 0] > t_goal) & (state[:, 0] < t_goal + spacing)
        complete = MotionComplete()
        t_in, r_prev = None, None
        for (t, x), r in zip(state[window, :2], ref[window, 1]):
            standing = r == r_prev          # the shaped reference stands once it arrived
            r_prev = r
            if complete.update(t, r, x, standing, p['position_tolerance'], p['settle_time'],
                               p['position_window_s']):
                t_in = t - t_goal
                break
        moved = truth[(truth[:, 0] > t_goal) & (truth[:, 0] < t_goal + spacing)]
        settle = None
        if t_in is not None:
            after = moved[(moved[:, 0] >= t_goal + t_in) & (moved[:, 0] < t_goal + t_in + SETTLE_WINDOW)]
            settle = abs(float(after[:, 1].mean()) - goal)
        sign = np.sign(goal - moved[0, 1])
        out.append((t_in, settle, max(0.0, float(np.max(sign * (moved[:, 1] - goal))))))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--moves', type=int, default=12, help='goals per seed (default 12)')
    ap.add_argument('--seeds', type=int, nargs='+', default=[1, 2, 3, 4, 5])
    ap.add_argument('--params', nargs='*', default=[], metavar='FILE', help='params files on top')
    ap.add_argument('--set', nargs='*', default=[], metavar='NODE.NAME=VALUE', dest='settings')
    ap.add_argument('--spacing', type=float, default=1.5, help='s from one goal to the next (default 1.5)')
    args = ap.parse_args(argv)
    params = load(args.params, args.settings)
    times, settles, overs, missing = [], [], [], 0
    for seed in args.seeds:
        result = moves(params, goal_sequence(seed, args.moves), args.spacing)
        line = ' '.join('none' if t is None else f'{t:.3f}' for t, _, _ in result)
        print(f'seed {seed}: in_position after the goal (s): {line}')
        times += [t for t, _, _ in result if t is not None]
        missing += sum(t is None for t, _, _ in result)
        settles += [s for _, s, _ in result if s is not None]
        overs += [o for _, _, o in result]
    n = len(times) + missing
    if times:
        print(f'in_position: min {min(times):.3f} s, median {statistics.median(times):.3f} s, max '
              f'{max(times):.3f} s; {sum(t >= FLOORS["in_position_s"] for t in times) + missing} of {n} '
              f'moves at or over {FLOORS["in_position_s"]:g} s ({missing} never)')
    else:
        print(f'in_position: never, in {n} moves')
    if settles:
        print(f'settle error, worst {max(settles) * 1e3:.4f} mm (floor < {FLOORS["settle_mm"]:g} mm); '
              f'overshoot, worst {max(overs) * 1e3:.3f} mm (floor < {FLOORS["overshoot_mm"]:g} mm)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
