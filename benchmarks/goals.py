"""Driving the axis from an application: goals, trajectories, motion complete (README, goals).

    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST .venv/bin/python benchmarks/goals.py \\
        [--moves 10] [--seed 1] [--speed 5 [8 25 ...]] [--domain 47] [--keep]

``pneumrac bringup --scenario goals --no-bag`` (realtime, endless) runs in its own
process (its own process group); this benchmark is the application, a node in this
process (rclpy, its own context, an EventsExecutor), as in ``test/test_goals.py``. It
waits for the loop (the goal subscriber matched, pneumrac/plant/truth and the latched
pneumrac/in_position heard, the axis in position), then:

- ``--moves`` position goals on pneumrac/goal, each 20 mm from the last, up or down at
  random (``--seed``) within +-40 mm; per move, the time from publishing the goal to
  in_position true (5 s at most), the settle error |x - goal| (the truth's mean over
  the 0.2 s after in_position) and the overshoot (the truth's furthest excursion past
  the goal in the direction of travel, from the goal to the end of a 0.3 s hold);
- per ``--speed`` (mm/s), from -20 mm, the test's 5-point JointTrajectory (-15, -10,
  -5, -10, -8 mm, linear: no velocities) with its times scaled by 5 / speed, so its
  first four segments run at that speed and the last at 0.4 x; the figure is the
  test's: the largest |x - r_traj(t)| over the trajectory's span, r_traj the
  piecewise-linear plan through the points from the first moving reference sample;
- a goal beyond the travel (0.2 m): refused when rejected_goals on
  /reference_generator/diagnostics rises, and the axis must stay within 0.05 mm.

Prints a line per move and per trajectory, then the summary next to the floors of the
issue (settle < 0.05 mm, in_position < 1 s, overshoot < 0.5 mm, trajectory < 1 mm).
Exit 0 when it ran (whether or not a figure meets its floor), 1 if the loop died
during the run, 2 (one line) if the loop never came up, 130 on Ctrl-C.
"""

import argparse
import bisect
import os
import random
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

from pneumrac_ros.core import params as core_params
from pneumrac_ros.experiments.processes import _env, node_command, stop_processes

STEP = 0.020            # m, every move
RANGE = 0.040           # m, goals within +-RANGE
HOLD = 0.3              # s after in_position: the settle window and the rest of the hold
SETTLE_WINDOW = 0.2     # s after in_position: the settle error's mean
MOVE_TIMEOUT = 5.0      # s to in_position true
OUTSIDE = 0.2           # m, the refused goal
TRAJ_START = -0.020     # m, the test's trajectory starts where its last goal left the axis
TRAJ_POINTS = [(1.0, -0.015), (2.0, -0.010), (3.0, -0.005), (4.0, -0.010), (5.0, -0.008)]  # at 5 mm/s
TRAJ_SPEED = 5.0        # mm/s of TRAJ_POINTS' first segments
FLOORS = dict(settle_mm=0.05, in_position_s=1.0, overshoot_mm=0.5, trajectory_mm=1.0, stay_mm=0.05)


class LoopDown(Exception):
    """The loop's process ended, or a wait ran out before the loop came up."""


def _pneumrac():
    exe = node_command('pneumrac')
    return [sys.executable, '-m', 'pneumrac_ros.cli'] if exe[0] == sys.executable else exe


def _application(context):
    """The application node (imported here: rclpy only once the environment is set)."""
    from pneumrac_ros.experiments.goal_client import GoalClient
    return GoalClient('goals_benchmark', context=context)


def _trajectory_msg(joint, points):
    from builtin_interfaces.msg import Duration as DurationMsg
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    traj = JointTrajectory(joint_names=[joint])
    for tau, pos in points:
        sec = int(tau)
        traj.points.append(JointTrajectoryPoint(positions=[pos], time_from_start=DurationMsg(
            sec=sec, nanosec=int(round((tau - sec) * 1e9)))))
    return traj


class Bench:
    def __init__(self, app, executor, loop):
        self.app, self.executor, self.loop = app, executor, loop

    def spin(self, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self._alive()
            self.executor.spin_once(timeout_sec=0.01)

    def spin_until(self, done, timeout):
        """True once ``done()``, False after ``timeout`` s."""
        end = time.monotonic() + timeout
        while not done():
            self._alive()
            if time.monotonic() > end:
                return False
            self.executor.spin_once(timeout_sec=0.01)
        return True

    def _alive(self):
        if self.loop.poll() is not None:
            raise LoopDown(f'the loop exited with {self.loop.returncode}')

    def _true_after(self, n):
        """Wall time of in_position true after a false among in_position[n:], else None."""
        seen_false = False
        for w, v in self.app.in_position[n:]:
            if not v:
                seen_false = True
            elif seen_false:
                return w
        return None

    def move(self, goal, timeout=MOVE_TIMEOUT):
        """Send ``goal``; (time to in_position true or None, settle error, overshoot, in_position changes)."""
        app = self.app
        n = len(app.in_position)
        x0 = app.x_now()
        sent = time.monotonic()
        app.goal(goal)
        done = self.spin_until(lambda: self._true_after(n) is not None, timeout)
        t_in = self._true_after(n) if done else None
        self.spin(HOLD)
        if t_in is not None:
            window = app.x_between(t_in, t_in + SETTLE_WINDOW)
        else:                    # no in_position: the last 0.2 s, for the record
            window = app.x_between(time.monotonic() - SETTLE_WINDOW)
        settle = abs(float(window.mean()) - goal)
        moved = app.x_between(sent)
        sign = np.sign(goal - x0)
        overshoot = max(0.0, float(np.max(sign * (moved - goal))))
        changes = len(app.in_position) - n
        return (None if t_in is None else t_in - sent), settle, overshoot, changes

    def trajectory(self, joint, speed):
        """The test's trajectory scaled to ``speed`` mm/s from TRAJ_START; (max |error|, at tau, in_position)."""
        app = self.app
        scale = TRAJ_SPEED / speed
        points = [(tau * scale, pos) for tau, pos in TRAJ_POINTS]
        span = points[-1][0]
        n_ref, n_in = len(app.refs), len(app.in_position)
        sent = time.monotonic()
        app.pub_traj.publish(_trajectory_msg(joint, points))
        done = self.spin_until(lambda: self._true_after(n_in) is not None, span + MOVE_TIMEOUT)
        self.spin(HOLD)
        t_in = self._true_after(n_in)
        refs = np.array(app.refs[n_ref:])
        moving = np.flatnonzero(np.abs(np.diff(refs[:, 1])) > 0) if len(refs) > 1 else []
        if len(moving) == 0:
            return None, None, None
        t_start = refs[moving[0], 0]                 # the trajectory's first sample
        times = [0.0] + [p[0] for p in points]
        positions = [TRAJ_START] + [p[1] for p in points]

        def planned(tau):
            i = min(bisect.bisect_right(times, tau) - 1, len(times) - 2)
            s = (tau - times[i]) / (times[i + 1] - times[i])
            return positions[i] + s * (positions[i + 1] - positions[i])
        truth = np.array([(t, x) for _, t, x in app.truth])
        during = truth[(truth[:, 0] > t_start) & (truth[:, 0] < t_start + span)]
        error = np.array([x - planned(t - t_start) for t, x in during])
        k = int(np.argmax(np.abs(error)))
        return float(np.abs(error[k])), float(during[k, 0] - t_start), \
            (t_in - sent - span if done and t_in is not None else None)


def _mark(ok):
    return 'ok' if ok else 'MISSES'


def run(args, bench, values, out):
    app = bench.app
    p = values['reference_generator']
    joint = p['joint_name']
    lo, hi = max(p['travel_min'], -RANGE), min(p['travel_max'], RANGE)
    rng = random.Random(args.seed)

    out(f'{args.moves} moves of {STEP * 1e3:g} mm (seed {args.seed}), from {app.x_now() * 1e3:+.3f} mm:')
    moves = []
    x_goal = app.x_now()
    for k in range(args.moves):
        sign = rng.choice((-1.0, 1.0))
        goal = round(x_goal + sign * STEP, 6)
        if not lo <= goal <= hi:
            goal = round(x_goal - sign * STEP, 6)
        t_in, settle, overshoot, changes = bench.move(goal)
        moves.append((goal, t_in, settle, overshoot))
        when = f'in_position after {t_in:.3f} s' if t_in is not None else f'NO in_position within {MOVE_TIMEOUT:g} s'
        note = f' ({changes} in_position changes)' if changes != 2 else ''
        out(f'  move {k + 1:2d}: {x_goal * 1e3:+6.1f} -> {goal * 1e3:+6.1f} mm: {when}, settle error '
            f'{settle * 1e3:.4f} mm, overshoot {overshoot * 1e3:.3f} mm{note}')
        x_goal = goal

    trajs = []
    for speed in args.speed:
        if abs(x_goal - TRAJ_START) > 1e-9 or not app.in_position[-1][1]:
            t_in, settle, _, _ = bench.move(TRAJ_START)
            x_goal = TRAJ_START
            if t_in is None:
                out(f'  (to {TRAJ_START * 1e3:+.1f} mm for the trajectory: no in_position, settle error '
                    f'{settle * 1e3:.4f} mm)')
        err, at, late = bench.trajectory(joint, speed)
        x_goal = TRAJ_POINTS[-1][1]
        trajs.append((speed, err))
        if err is None:
            out(f'  trajectory at {speed:g} mm/s: the reference never moved')
            continue
        done = (f'in_position {late:.3f} s after its end' if late is not None
                else f'NO in_position within {MOVE_TIMEOUT:g} s of its end')
        out(f'  trajectory at {speed:g} mm/s ({TRAJ_POINTS[-1][0] * TRAJ_SPEED / speed:.2f} s, 5 points): '
            f'max |x - r_traj| {err * 1e3:.3f} mm at {at:.3f} s; {done}; final x '
            f'{app.x_now() * 1e3:+.4f} mm')

    # a goal beyond the travel: refused, counted; the axis stays
    bench.spin_until(lambda: 'rejected_goals' in app.counters, 5.0)
    before = app.counters.get('rejected_goals', 0.0)
    x_before = app.x_now()
    sent = time.monotonic()
    app.goal(OUTSIDE)
    refused = bench.spin_until(lambda: app.counters.get('rejected_goals', 0.0) > before, 10.0)
    bench.spin(0.5)
    stay = float(np.max(np.abs(app.x_between(sent) - x_before)))
    still = bool(app.in_position[-1][1])
    out(f'  goal {OUTSIDE:g} m (travel {p["travel_min"]:g} .. {p["travel_max"]:g} m): '
        f'{"refused" if refused else "NOT refused"} (rejected_goals {before:g} -> '
        f'{app.counters.get("rejected_goals", 0.0):g}), the axis moved {stay * 1e3:.4f} mm, in_position '
        f'{"true" if still else "false"}')

    done = [m[1] for m in moves if m[1] is not None]
    settle = max((m[2] for m in moves), default=float('nan'))
    over = max((m[3] for m in moves), default=float('nan'))
    out('summary:')
    if done:
        out(f'  in_position after the goal: min {min(done):.3f} s, median {statistics.median(done):.3f} s, '
            f'max {max(done):.3f} s ({len(done)} of {len(moves)} moves; floor < '
            f'{FLOORS["in_position_s"]:g} s: {_mark(len(done) == len(moves) and max(done) < FLOORS["in_position_s"])})')
    else:
        out(f'  in_position after the goal: never, in {len(moves)} moves (floor < {FLOORS["in_position_s"]:g} s: '
            f'MISSES)')
    out(f'  settle error, worst: {settle * 1e3:.4f} mm (floor < {FLOORS["settle_mm"]:g} mm: '
        f'{_mark(settle * 1e3 < FLOORS["settle_mm"])})')
    out(f'  overshoot, worst: {over * 1e3:.3f} mm (floor < {FLOORS["overshoot_mm"]:g} mm: '
        f'{_mark(over * 1e3 < FLOORS["overshoot_mm"])})')
    for speed, err in trajs:
        figure = f'{err * 1e3:.3f} mm' if err is not None else 'not run'
        out(f'  trajectory at {speed:g} mm/s, max error: {figure} (floor < {FLOORS["trajectory_mm"]:g} mm: '
            f'{_mark(err is not None and err * 1e3 < FLOORS["trajectory_mm"])})')
    out(f'  goal outside the travel refused: {"yes" if refused else "no"}, the axis stayed within '
        f'{stay * 1e3:.4f} mm (floor < {FLOORS["stay_mm"]:g} mm: '
        f'{_mark(refused and stay * 1e3 < FLOORS["stay_mm"])})')


def _stop(loop, timeout=20.0):
    """SIGINT the loop's process group (Ctrl-C), then kill what is left of it."""
    if loop.poll() is None:
        try:
            os.killpg(loop.pid, signal.SIGINT)
        except ProcessLookupError:
            pass
    stop_processes([loop], timeout=timeout)      # waits; kills the loop if it did not exit
    try:
        os.killpg(loop.pid, signal.SIGKILL)      # anything it left in its group
    except (ProcessLookupError, PermissionError):
        pass


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog='\n'.join(__doc__.splitlines()[2:]))
    ap.add_argument('--moves', type=int, default=10, help='position goals, 20 mm each (default 10)')
    ap.add_argument('--seed', type=int, default=1, help='the moves\' directions (default 1)')
    ap.add_argument('--speed', type=float, nargs='+', default=[5.0],
                    help='mm/s of the trajectory, one run each (default 5)')
    ap.add_argument('--domain', type=int, default=47, help='ROS_DOMAIN_ID of the run (default 47)')
    ap.add_argument('--timeout', type=float, default=60.0, help='s for the loop to come up (default 60)')
    ap.add_argument('--keep', action='store_true', help="keep the loop's log")
    args = ap.parse_args(argv)
    if args.moves < 0 or any(s <= 0 for s in args.speed):
        ap.error('--moves must be >= 0 and every --speed > 0')

    folder = tempfile.mkdtemp(prefix='pneumrac_goals_')
    env = _env()
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_DOMAIN_ID'] = str(args.domain)
    env['ROS_LOG_DIR'] = os.path.join(folder, 'ros_log')
    for key in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID', 'ROS_LOG_DIR'):
        os.environ[key] = env[key]                # this process's node too
    values, _ = core_params.scenario_params('goals')

    import rclpy
    from rclpy.context import Context
    from rclpy.executors import ExternalShutdownException
    from rclpy.experimental import EventsExecutor

    def out(line):
        print(line, flush=True)

    def _terminate(*_):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _terminate)
    started = time.monotonic()
    log_path = os.path.join(folder, 'loop.log')
    context = Context()
    rclpy.init(context=context, domain_id=args.domain)
    app = _application(context)
    executor = EventsExecutor(context=context)
    executor.add_node(app)
    log = open(log_path, 'w')
    loop = subprocess.Popen(_pneumrac() + ['bringup', '--scenario', 'goals', '--no-bag'], env=env,
                            stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    bench = Bench(app, executor, loop)
    rc = 0
    try:
        why = None
        try:
            if not bench.spin_until(app.ready, args.timeout):
                why = f'no goal subscriber, plant truth and in_position within {args.timeout:g} s'
            elif not bench.spin_until(lambda: app.in_position[-1][1], 10.0):
                why = 'in_position not true within 10 s of the loop coming up'
        except LoopDown as exc:
            why = str(exc)
        if why is not None:
            print(f'the loop never came up: {why} (log {log_path})', flush=True)
            args.keep = True
            return 2
        out(f'goals benchmark: pneumrac bringup --scenario goals --no-bag, ROS_DOMAIN_ID {args.domain}, '
            f'up after {time.monotonic() - started:.1f} s (log {log_path})')
        run(args, bench, values, out)
    except LoopDown as exc:
        out(f'{exc} during the run (log {log_path})')
        args.keep = True
        rc = 1
    except (KeyboardInterrupt, ExternalShutdownException):    # Ctrl-C, in Python or in rclpy's handler
        out('interrupted')
        rc = 130
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)   # a second Ctrl-C must not skip the clean-up
        _stop(loop)
        log.close()
        executor.shutdown()
        app.destroy_node()
        context.try_shutdown()
        signal.signal(signal.SIGINT, signal.default_int_handler)
    with open(log_path, encoding='utf-8', errors='replace') as f:
        refusals = [line.strip() for line in f if 'goal refused' in line]
    if refusals and rc == 0:
        out(f'  the loop logged: {refusals[-1][-160:]}')
    out(f'loop exit {loop.returncode}; run time {time.monotonic() - started:.1f} s')
    if not args.keep:
        shutil.rmtree(folder, ignore_errors=True)
    return rc


if __name__ == '__main__':
    sys.exit(main())
