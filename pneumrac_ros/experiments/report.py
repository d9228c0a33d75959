"""``pneumrac report`` and ``pneumrac demo``: run the paper's experiments, have the page written.

For every scenario (default: all of config/scenarios) :func:`make_report`

1. runs it offline (:func:`pneumrac_ros.core.runner.run`, one process) and writes
   the bag ``DIR/bags/offline/NAME`` (:func:`pneumrac_ros.bags.write_arrays`);
   Those of :data:`~pneumrac_ros.analysis.report.BENCH_SCENARIOS` also run on the bench
   plant (``bench``: config/bench.yaml and the controllers of config/hardware.yaml after
   the scenario) into ``DIR/bags/bench/NAME``, for the report's bench column;
2. when ``ros`` is on and ROS is there, runs it again on the ROS nodes (separate
   processes, lockstep) through ``pneumrac_ros.experiments.processes.run_scenario_to_bag
   (scenario, bag_dir, duration) -> bag path`` into ``DIR/bags/ros/NAME``; if that
   hook cannot be imported the ROS column says "not run" and why;
3. has every bag read back and measured (:func:`pneumrac_ros.analysis.report.analyse_bag`:
   the numbers in the report are the recorded bags', never the runner's arrays) and
   the figures of the paper's Fig. 4-9 scenarios drawn (:mod:`pneumrac_ros.analysis.plots`);
4. has ``DIR/report.md`` and ``DIR/results.json`` written from all of it
   (:func:`pneumrac_ros.analysis.report.write_report`, which says what is on the page).

Offline runs go to a pool of worker processes (``jobs``, default: the CPU
count): the full default set takes about 15 s on two cores. Each finished run is
told on stderr, with an estimate of the time left
(:class:`pneumrac_ros.experiments.progress.Progress`).
"""

import multiprocessing
import os
import shlex
import shutil
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from .. import bags
from ..analysis.report import (BENCH_SCENARIOS, FIGURE_OF, analyse_bag, write_report,
                               x_difference_mm)

#: What the bench column runs after the scenario (config/ files): the plant of a real bench,
#: the controllers as on a real axis.
BENCH_FILES = ('bench.yaml', 'hardware.yaml')
from ..core.errors import PneumracError
from .progress import Progress


#: Wall seconds a run takes per second of simulated time, assumed for the time left until
#: the column's first run is over (measured: ``pneumrac demo`` on this 2-core machine,
#: about 8 min for the ROS column). A run's weight is its duration plus START_UP_S.
OFFLINE_RATE = 0.1
ROS_RATE = 2.5
START_UP_S = 2.0


class ReportError(PneumracError):
    """A report that cannot be made (bad option, existing output, unknown scenario)."""


def _one_line(err):
    """``err`` on one line with its type: the reason of a run that failed or did not start."""
    text = ' '.join(str(err).split())
    return f'{type(err).__name__}: {text}' if text else type(err).__name__


# ----------------------------------------------------------------------------- scenarios

def all_scenarios():
    """Names of the experiments of config/scenarios/*.yaml, sorted: those with a run length
    (an endless one, such as ``goals``, waits for an application and is not an experiment)."""
    from ..core import params as P
    folder = P.config_path('scenarios')
    names = sorted(f[:-5] for f in os.listdir(folder) if f.endswith('.yaml'))
    return [n for n in names if P.scenario_params(n)[0]['reference_generator']['duration'] > 0.0]


def _scenario_text(name):
    """(leading comment, {node.param: value} of the overlay) of a scenario file."""
    from ..core import params as P
    path = P.scenario_path(name)
    with open(path, encoding='utf-8') as f:
        text = f.read()
    comment = []
    for line in text.splitlines():      # the leading comment block, as one sentence or more
        if not line.startswith('#'):
            break
        comment.append(line.lstrip('#').strip())
    first = ' '.join(c for c in comment if c).rstrip('.')
    overlay = {}
    for node, values in P.read_params_file(path).items():
        for key, value in values.items():
            overlay[f'{node}.{key}'] = value
    return first, overlay


# ----------------------------------------------------------------------------- runs

def run_offline(name, bag, duration=None, figure_dir=None, figure=None, extra=()):
    """One offline experiment: run, write the bag, read it back, analyse, plot (a JSON dict).
    ``extra``: params files (names in config/) applied after the scenario.

    Module-level so that a process pool can call it.
    """
    from ..core import params as P
    from ..core import runner
    if extra:
        values = P.load_params([P.config_path('paper.yaml'), P.scenario_path(name),
                                *(P.config_path(f) for f in extra)])
    else:
        values, _files = P.scenario_params(name)
    t0 = time.perf_counter()
    arrays = runner.run(values, duration=duration)
    sim_wall = time.perf_counter() - t0
    n = len(next(iter(arrays.values())))
    bags.write_arrays(bag, arrays)
    del arrays
    metrics, extras, data = analyse_bag(bag, keep=True)
    figures, skipped = [], []
    if figure_dir is not None and figure is not None:
        from ..analysis.plots import plot_data
        result = plot_data(data, bag, figure_dir, figure=figure, name=name)
        figures = [(str(f), result.captions.get(f.name, '')) for f in result.files
                   if f.suffix == '.png']
        skipped = result.skipped
    return {
        'status': 'ok', 'bag': str(bag), 'metrics': metrics, 'extras': extras,
        'sim_s': (n - 1) / values['plant_sim']['rate_hz'], 'sim_wall_s': sim_wall,
        'wall_s': time.perf_counter() - t0, 'figures': figures, 'figures_skipped': skipped,
    }


def _expected_duration(name, override):
    if override is not None:
        return override
    from ..core import params as P
    try:
        return float(P.scenario_params(name)[0]['reference_generator']['duration'])
    except (PneumracError, KeyError, TypeError, ValueError):
        return 0.0


def _ros_hook():
    """(run_scenario_to_bag, '') or (None, why it is not available)."""
    try:
        from .processes import run_scenario_to_bag
    except ImportError as err:
        return None, f'ROS bring-up not available ({_one_line(err)})'
    return run_scenario_to_bag, ''


def _command(args_view):
    """The ``pneumrac report`` command line that makes this report again."""
    parts = ['pneumrac', 'report', '--out', args_view['out']]
    if args_view['scenarios'] is not None:
        parts += ['--scenarios', *args_view['scenarios']]
    parts.append('--ros' if args_view['ros'] else '--no-ros')
    if args_view['duration'] is not None:
        parts += ['--duration', f'{args_view["duration"]:g}']
    if not args_view.get('bench', True):
        parts.append('--no-bench')
    return ' '.join(shlex.quote(p) for p in parts)


# ----------------------------------------------------------------------------- the report

def _prepare_out(out, names, ros, overwrite, bench=()):
    targets = [out / 'bags' / 'offline' / n for n in names]
    targets += [out / 'bags' / 'bench' / n for n in bench]
    if ros:
        targets += [out / 'bags' / 'ros' / n for n in names]
    existing = [t for t in targets if t.exists()]
    if existing and not overwrite:
        raise ReportError(f'{existing[0]}: already exists (a bag is never overwritten); '
                          'choose another --out or pass --overwrite')
    for t in existing:
        if t.is_dir() and ((t / 'metadata.yaml').exists() or any(t.glob('*.mcap'))
                           or any(t.glob('*.db3'))):
            shutil.rmtree(t)
        else:
            raise ReportError(f'{t}: exists and is not a bag; remove it yourself')
    for sub in ('offline', 'ros') if ros else ('offline',):
        (out / 'bags' / sub).mkdir(parents=True, exist_ok=True)
    if bench:
        (out / 'bags' / 'bench').mkdir(parents=True, exist_ok=True)


def make_report(out='report', scenarios=None, ros=True, duration=None, jobs=None,
                overwrite=False, log=print, progress=None, bench=True):
    """Run the experiments and write ``out/report.md`` and ``out/results.json``.

    ``scenarios``: names (default: all of config/scenarios). ``ros``: also run them
    on the ROS nodes when possible. ``bench``: also run those of BENCH_SCENARIOS on the
    bench plant (offline). ``duration``: override every scenario's
    duration, s. ``jobs``: offline worker processes (default: CPU count; 1 runs
    in this process). ``progress``: a :class:`Progress` told of every run (default: one
    on stderr). Returns the path of report.md.
    """
    started = time.perf_counter()
    known = all_scenarios()
    names = list(dict.fromkeys(scenarios)) if scenarios else known
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ReportError(f'unknown scenario {unknown[0]!r} (known: {", ".join(known)})')
    if duration is not None and not duration > 0:
        raise ReportError(f'--duration must be > 0 s, got {duration:g}')
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        bench_names = [n for n in names if n in BENCH_SCENARIOS] if bench else []
        _prepare_out(out, names, ros, overwrite, bench_names)
    except OSError as err:
        raise ReportError(f'{out}: cannot prepare the output folder: '
                          f'{err.strerror or err}') from None

    results = {}
    for name in names:
        desc, overlay = _scenario_text(name)
        results[name] = {'description': desc, 'overlay': overlay}

    progress = progress or Progress()
    log = progress.wrap(log)
    weights = {n: _expected_duration(n, duration) + START_UP_S for n in names}
    progress.plan('offline', weights, rate=OFFLINE_RATE)
    if bench_names:
        progress.plan('bench', {n: weights[n] for n in bench_names}, rate=OFFLINE_RATE)
    if ros:
        progress.plan('ROS', weights, rate=ROS_RATE)

    # -- offline ------------------------------------------------------------------------
    tasks = {('offline', n): (n, out / 'bags' / 'offline' / n, duration,
                              out / 'figures' / n if n in FIGURE_OF else None, FIGURE_OF.get(n))
             for n in names}
    tasks.update({('bench', n): (n, out / 'bags' / 'bench' / n, duration, None, None, BENCH_FILES)
                  for n in bench_names})
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(tasks)))
    log(f'offline: {len(names)} scenarios' + (f' and {len(bench_names)} on the bench plant'
                                               if bench_names else '')
        + f', {jobs} worker process{"es" if jobs > 1 else ""}')
    for name in names:
        if name not in bench_names:
            results[name]['bench'] = {'status': 'not run', 'reason': (
                '--no-bench' if not bench else 'not a bench scenario')}
    progress.start('offline')
    if bench_names:
        progress.start('bench')

    def record(key, result):
        column, name = key
        results[name][column] = result
        progress.done(column, name, result)

    if jobs == 1:
        for key, task in tasks.items():
            try:
                record(key, run_offline(*task))
            except ValueError as err:      # PneumracError, or the runner refusing a duration
                record(key, {'status': 'failed', 'reason': str(err)})
    else:
        ctx = multiprocessing.get_context('spawn')
        with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
            # Longest first, so the pool does not wait on one long run at the end.
            futures = {key: pool.submit(run_offline, *tasks[key])
                       for key in sorted(tasks, key=lambda k: -_expected_duration(k[1], duration))}
            for key in tasks:
                try:
                    record(key, futures[key].result())
                except ValueError as err:  # PneumracError, or the runner refusing a duration
                    record(key, {'status': 'failed', 'reason': str(err)})

    # -- ROS ---------------------------------------------------------------------------
    ros_global = ''       # why no scenario ran on ROS, short, for the table cells
    if not ros:
        ros_global = '--no-ros'
        ros_status = 'Not run: --no-ros.'
        for name in names:
            results[name]['ros'] = {'status': 'not run', 'reason': '--no-ros'}
    else:
        hook, why = _ros_hook()
        if hook is None:
            progress.drop('ROS')
            ros_global = 'ROS bring-up not available, see above'
            ros_status = f'Not run: {why}.'
            for name in names:
                results[name]['ros'] = {'status': 'not run', 'reason': why}
        else:
            ros_status = ('Each node started as its own process (the console scripts with '
                          '--ros-args --params-file), lockstep; topics recorded by a collector.')
            for name in names:
                progress.start('ROS', name)
                results[name]['ros'] = _run_ros(hook, name, out, duration, results)
                progress.done('ROS', name, results[name]['ros'])
    progress.close()
    log(f'ROS: {ros_status}')

    options = {'out': str(out), 'scenarios': scenarios and names, 'ros': ros, 'duration': duration,
               'bench': bench}
    wall = time.perf_counter() - started
    report = write_report(out, results, names, command=_command(options), ros=ros,
                          ros_status=ros_status, ros_global=ros_global, duration=duration,
                          wall_s=wall)
    log(f'offline and analysis: {wall:.1f} s')
    return report


def _run_ros(hook, name, out, duration, results):
    bag_dir = out / 'bags' / 'ros' / name
    t0 = time.perf_counter()
    try:
        bag = hook(name, str(bag_dir), duration)
    except ImportError as err:
        return {'status': 'not run', 'reason': f'ROS not available ({_one_line(err)})'}
    except KeyboardInterrupt:
        raise
    except Exception as err:  # noqa: BLE001 - a failed external run must not end the report
        return {'status': 'failed', 'reason': _one_line(err)}
    try:
        metrics, extras = analyse_bag(bag)
    except PneumracError as err:
        return {'status': 'failed', 'reason': f'bag {bag}: {err}', 'bag': str(bag)}
    offline = results[name].get('offline', {})
    diff = (x_difference_mm(offline['bag'], bag) if offline.get('status') == 'ok' else None)
    wall = time.perf_counter() - t0
    return {'status': 'ok', 'bag': str(bag), 'metrics': metrics, 'extras': extras,
            'wall_s': wall, 'x_max_diff_vs_offline_mm': diff}


__all__ = ['ReportError', 'all_scenarios', 'make_report', 'run_offline']