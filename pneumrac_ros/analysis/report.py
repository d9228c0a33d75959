"""The report page of the paper's experiments: tables, figures and numbers from the recorded bags.

:func:`pneumrac_ros.experiments.report.make_report` (``pneumrac report``,
``pneumrac demo``) runs the experiments; this module reads and writes what they
left:

- :func:`analyse_bag`: the metrics of a bag (:func:`pneumrac_ros.analysis.compute_metrics`,
  the numbers in the report are the recorded bags', never the runner's arrays),
  plus how much the friction estimates roam over the second half of the run;
  :func:`x_difference_mm`: how far the ROS run's x is from the offline run's;
- :func:`write_report`: ``DIR/report.md`` with the table of design.md section 6
  (columns paper / offline paper variant / offline extended / ROS), every run's
  metrics, the figures of step_60mm, sine_0p5hz and step_60mm_payload (Fig. 5, 6, 8)
  and the others that were drawn, the plant values used (plant_sim of
  config/paper.yaml, with the scenario overlays) and the command that regenerates
  the page; and ``DIR/results.json`` with the same results for machines.

:data:`FIGURE_OF` says which of the paper's figures (:mod:`.plots`) each scenario is drawn as.
"""

import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from .. import bags, contract


# Figures drawn per scenario: the paper's figure number (plots.FIGURES).
FIGURE_OF = {
    'step_60mm': '5', 'sine_0p5hz': '6', 'sine_1hz': '7', 'step_60mm_payload': '8',
    'sine_0p5hz_payload': '9', 'force_1hz': '4', 'force_20hz': '4',
}
# The three the issue asks for, embedded first.
MAIN_FIGURES = ('step_60mm', 'sine_0p5hz', 'step_60mm_payload')

ROS_COLUMN = 'ROS (lockstep, separate processes)'
BENCH_COLUMN = 'offline, bench plant'
COLUMNS = ('paper', 'offline paper variant', 'offline extended', BENCH_COLUMN, ROS_COLUMN)
#: The scenarios also run on the bench plant (config/bench.yaml) for BENCH_COLUMN.
BENCH_SCENARIOS = ('step_60mm', 'sine_1hz', 'step_60mm_payload')


# ----------------------------------------------------------------------------- analysis

def _spread(t, v):
    """max - min of v over the second half of the run (how far an estimate roams)."""
    if t is None or not len(t):
        return None
    sel = t >= t[0] + 0.5 * (t[-1] - t[0])
    w = v[sel]
    w = w[np.isfinite(w)]
    return float(np.max(w) - np.min(w)) if w.size else None


def _extras(data):
    """Numbers beyond compute_metrics that the table needs."""
    out = {}
    mrac = data.arrays.get(contract.MRAC_STATE)
    if mrac is not None:
        t = mrac[:, 0]
        for name in ('fv_hat', 'fcpos_hat', 'fcneg_hat'):
            out[f'{name}_spread'] = _spread(t, bags.field(data, contract.MRAC_STATE, name))
    return out


def analyse_bag(path, keep=False):
    """(metrics, extras) of the bag at ``path`` (and its BagData with ``keep``)."""
    from .metrics import compute_metrics
    data = bags.read_bag(path)
    result = compute_metrics(data.arrays), _extras(data)
    return result + (data,) if keep else result


def x_difference_mm(bag_a, bag_b):
    """Largest |x_a - x_b| (mm) at common sample times of two bags' /pneumrac/state, or None."""
    try:
        a = bags.read_bag(bag_a, topics=[contract.STATE]).arrays[contract.STATE]
        b = bags.read_bag(bag_b, topics=[contract.STATE]).arrays[contract.STATE]
    except (bags.BagError, KeyError):
        return None
    ka = np.round(a[:, 0] * 1e6).astype(np.int64)
    kb = np.round(b[:, 0] * 1e6).astype(np.int64)
    _, ia, ib = np.intersect1d(ka, kb, return_indices=True)
    if not ia.size:
        return None
    return float(np.max(np.abs(a[ia, 1] - b[ib, 1])) * 1e3)


# ----------------------------------------------------------------------------- table cells

def _f(v, digits=3, unit=''):
    if v is None:
        return 'n/a'
    text = f'{v:.{digits}g}' if abs(v) < 1000 else f'{v:.0f}'
    return f'{text} {unit}'.strip()


def _shift(a, b):
    """'a -> b N (+d)' for an estimate moving from a to b."""
    if a is None or b is None:
        return _f(b, 3, 'N')
    return f'{a:.2f} -> {b:.2f} N ({b - a:+.2f})'


def _per_run(describe):
    """A table cell from ``describe(runs, name, ...)``, the text of one run: the cell
    ``(runs, names, ...)`` is that text of every run in ``names``, joined by '; '."""
    def cell(runs, names, *args, **kwargs):
        return '; '.join(describe(runs, name, *args, **kwargs) for name in names)
    return cell


@_per_run
def _cell_force(runs, name):
    m = runs[name]['metrics']
    label = name.replace('force_', '').replace('hz', ' Hz')
    return f'{label}: force error RMS {_f(m["force_tracking_rms_n"], 3, "N")}'


def _steady(m):
    """'steady-state error A mm (p95 B mm[, true C mm])' of one run's metrics."""
    text = (f'steady-state error {_f(m["steady_state_error_mm"], 3, "mm")} '
            f'(p95 {_f(m.get("steady_state_error_p95_mm"), 3, "mm")}')
    if m.get('position_error_true_mm') is not None:
        text += f', true {_f(m["position_error_true_mm"], 3, "mm")}'
    return text + ')'


@_per_run
def _cell_step(runs, name):
    m = runs[name]['metrics']
    return (f'{_steady(m)}, rise time '
            f'{_f(m["rise_time_s"], 3, "s")}, overshoot {_f(m["overshoot_mm"], 3, "mm")}, '
            f'chatter {_f(m["valve_chatter"], 3, "V")} RMS')


@_per_run
def _cell_sine(runs, name):
    m = runs[name]['metrics']
    return (f'tracking error max {_f(m["tracking_error_max_mm"], 3, "mm")} '
            f'(RMS {_f(m["tracking_error_rms_mm"], 3, "mm")})')


def _base_metrics(runs, name):
    """Metrics of the comparison run ``name`` in the same column, or None."""
    run = runs.get(name) if name else None
    return run['metrics'] if run and run.get('status') == 'ok' else None


@_per_run
def _cell_payload(runs, name, base, tracking=False):
    m = runs[name]['metrics']
    b = _base_metrics(runs, base.get(name))
    head = (f'tracking error max {_f(m["tracking_error_max_mm"], 3, "mm")}' if tracking else
            _steady(m))
    pos = _shift(b['fcpos_hat'] if b else None, m['fcpos_hat'])
    neg = _shift(b['fcneg_hat'] if b else None, m['fcneg_hat'])
    against = f' (vs {base[name]})' if b else ''
    return f'{head}; F_cpos {pos}, F_cneg {neg}{against}'


@_per_run
def _cell_symmetric(runs, name, base):
    m, x = runs[name]['metrics'], runs[name].get('extras', {})
    b = _base_metrics(runs, base.get(name))
    bx = runs[base[name]].get('extras', {}) if b else {}
    vs = (f' (two-parameter {base[name]}: {_f(b["steady_state_error_mm"], 3, "mm")}, '
          f'spread {_f(bx.get("fcpos_hat_spread"), 3, "N")})') if b else ''
    spread = _f(x.get('fcpos_hat_spread'), 3, 'N')
    return (f'{name}: steady-state error {_f(m["steady_state_error_mm"], 3, "mm")}, '
            f'F_c estimate spread over the 2nd half {spread}{vs}')


def _rows():
    """design.md section 6, one dict per row."""
    return [
        dict(experiment='force tracking, rod fixed mid-stroke, 1 Hz and 20 Hz sine',
             figure='Fig. 4', paper='good tracking up to 30 Hz',
             variant=[], extended=['force_1hz', 'force_20hz'], cell=_cell_force),
        dict(experiment='60 mm step (-30 <-> +30 mm), M = 1.05 kg', figure='Fig. 5',
             paper='steady-state error < 0.05 mm, rise time (10-90 %) about 200 ms, '
                   'little valve chatter',
             variant=['step_60mm_paper'], extended=['step_60mm'], cell=_cell_step),
        dict(experiment='0.5 Hz sine, 60 mm', figure='Fig. 6', paper='tracking error within 0.7 mm',
             variant=[], extended=['sine_0p5hz'], cell=_cell_sine),
        dict(experiment='1 Hz sine, 60 mm', figure='Fig. 7', paper='tracking error within 1.2 mm',
             variant=['sine_1hz_paper'], extended=['sine_1hz'], cell=_cell_sine),
        dict(experiment='step with payload, M = 1.78 kg, model 1.05 kg', figure='Fig. 8',
             paper='steady-state error < 0.1 mm; F_cpos 4.2 -> -2.9 N and F_cneg 4.1 -> 11.2 N: '
                   'shift by about 7.1 N in opposite directions',
             variant=['step_60mm_payload_paper'], extended=['step_60mm_payload'],
             cell=lambda runs, names: _cell_payload(runs, names, {
                 'step_60mm_payload': 'step_60mm',
                 'step_60mm_payload_paper': 'step_60mm_paper'})),
        dict(experiment='sine with payload (0.5 Hz, 60 mm)', figure='Fig. 9',
             paper='tracking kept, estimates shift',
             variant=[], extended=['sine_0p5hz_payload'],
             cell=lambda runs, names: _cell_payload(runs, names, {
                 'sine_0p5hz_payload': 'sine_0p5hz'}, tracking=True)),
        dict(experiment='symmetric Coulomb model (one parameter)', figure='section 4 (ablation)',
             paper='estimate roams, error not minimised',
             variant=[], extended=['step_60mm_symmetric', 'step_60mm_payload_symmetric'],
             cell=lambda runs, names: _cell_symmetric(runs, names, {
                 'step_60mm_symmetric': 'step_60mm',
                 'step_60mm_payload_symmetric': 'step_60mm_payload'})),
    ]


def _cell(row, names, runs, selected, why_missing):
    """The text of one cell: the row's metrics for ``names`` from ``runs`` (status 'ok')."""
    if not names:
        return '— (no scenario)'
    ok = [n for n in names if runs.get(n, {}).get('status') == 'ok']
    notes = []
    for n in names:
        if n not in selected:
            notes.append(f'{n}: not selected')
        elif n not in ok:
            notes.append(f'{n}: {why_missing(n)}')
    text = row['cell'](runs, ok) if ok else ''
    if notes and ok:
        text += '; ' + '; '.join(notes)
    return text or '; '.join(notes)


# ----------------------------------------------------------------------------- markdown

def _md_escape(text):
    return str(text).replace('|', '\\|').replace('\n', ' ')


def _metric_table(results, order):
    from .metrics import METRIC_KEYS
    keys = [k for k in METRIC_KEYS if k not in ('samples',)]
    head = '| run | ' + ' | '.join(keys) + ' |'
    lines = [head, '|' + '---|' * (len(keys) + 1)]

    def fmt(v):
        if v is None:
            return '-'
        if isinstance(v, float):
            return f'{v:.4g}'
        return str(v)

    for name in order:
        for column in ('offline', 'bench', 'ros'):
            run = results[name].get(column, {})
            if run.get('status') != 'ok':
                continue
            lines.append(f'| {name} ({column}) | ' + ' | '.join(fmt(run['metrics'].get(k))
                                                            for k in keys) + ' |')
    return lines


def _plant_table():
    from ..core import params as P
    values = P.read_params_file(P.config_path('paper.yaml')).get('plant_sim', {})
    schema = P.SCHEMA['plant_sim']
    lines = ['| parameter | value | unit | description |', '|---|---|---|---|']
    for name, value in values.items():
        p = schema.get(name)
        unit = p.unit if p else ''
        desc = p.description if p else ''
        lines.append(f'| `{name}` | {value!r} | {unit} | {_md_escape(desc)} |')
    return values, lines


def _rel(path, root):
    return os.path.relpath(path, root).replace(os.sep, '/')


def _write_markdown(out, results, rows, order, plant_lines, command, ros_status, wall):
    lines = [
        '# Servo-pneumatic MRAC: the paper\'s experiments reproduced',
        '',
        'Accurate sub-millimeter servo-pneumatic tracking using model reference adaptive '
        'control (MRAC): each row of design.md section 6 against what this project '
        'measures from its own recorded bags (`pneumrac analyze` metrics).',
        '',
        '- **offline paper variant**: the published law and gains (`*_paper` scenarios: '
        'variant paper, Table 3 gains as printed, u_eq at gamma = 1).',
        '- **offline extended**: the project\'s default law (the scenarios without `_paper`).',
        f'- **{BENCH_COLUMN}**: {", ".join(BENCH_SCENARIOS)} on a plant that differs from the '
        'controllers\' model as a real bench does (config/bench.yaml: valve, supply, chambers, '
        'friction, sensors, loop delay), with the controllers as on a real axis '
        '(config/hardware.yaml\'s controller settings over paper.yaml\'s).',
        f'- **{ROS_COLUMN}**: the same scenarios on the ROS 2 nodes, lockstep. {ros_status}',
        '',
        f'Generated {time.strftime("%Y-%m-%d %H:%M:%S")} on {platform.node() or "?"}, '
        f'in {wall:.1f} s.',
        '',
        '## Side by side',
        '',
        '| experiment | ' + ' | '.join(COLUMNS) + ' |',
        '|---|' + '---|' * len(COLUMNS),
    ]
    for row in rows:
        cells = [f'{row["experiment"]} ({row["figure"]})', row['paper'],
                 row['offline paper variant'], row['offline extended'], row[BENCH_COLUMN],
                 row[ROS_COLUMN]]
        lines.append('| ' + ' | '.join(_md_escape(c) for c in cells) + ' |')
    lines += ['', 'Steady-state error: mean |x_m - x| over the last 0.5 s of each step, worst '
              'step (p95: its 95th percentile there; true: mean |r - x_true| from the plant\'s '
              'truth). Tracking error: |x_m - x| after the first period. Chatter: RMS of the '
              'valve voltage above 50 Hz. Estimate spread: max - min over the second half of '
              'the run. See `pneumrac_ros/analysis/metrics.py` for every definition.', '',
              '## Every run', '']
    lines += _metric_table(results, order)
    diffs = [(n, results[n]['ros'].get('x_max_diff_vs_offline_mm')) for n in order
             if results[n].get('ros', {}).get('status') == 'ok']
    if diffs:
        lines += ['', 'ROS against offline, largest |x_ros - x_offline| at common sample times: '
                  + ', '.join(f'{n} {_f(d, 3, "mm")}' for n, d in diffs) + '.']
    lines += ['', '## Figures', '']
    shown = [n for n in MAIN_FIGURES if n in order] + [n for n in order if n not in MAIN_FIGURES]
    any_figure = False
    for name in shown:
        run = results[name].get('offline', {})
        for file, caption in run.get('figures', []):
            any_figure = True
            rel = _rel(file, out)
            lines += [f'### {name}: {Path(file).name}', '', _md_escape(caption), '',
                      f'![{_md_escape(caption)}]({rel})', '']
        for skip in run.get('figures_skipped', []):
            lines.append(f'- not drawn: {skip}')
    if not any_figure:
        lines += ['No figure scenario was selected.', '']
    lines += ['## Plant values', '',
              'plant_sim of config/paper.yaml (the true plant of every run; the controller '
              'knows only its own model). Each scenario overlays it:', '']
    for name in order:
        desc = results[name].get('description', '')
        overlay = results[name].get('overlay', {})
        text = ', '.join(f'`{k}={v!r}`' for k, v in overlay.items())
        lines.append(f'- **{name}**: {_md_escape(desc)}. {text}')
    lines += [''] + plant_lines + ['', '## Regenerate', '', '```', command, '```', '']
    path = out / 'report.md'
    path.write_text('\n'.join(lines), encoding='utf-8')
    return path


# ----------------------------------------------------------------------------- the report

def _side_by_side(results, names, ros_global):
    """The rows of the side-by-side table (design.md section 6) from the runs' results."""
    selected = set(names)
    offline = {n: results[n]['offline'] for n in names}
    bench = {n: results[n].get('bench', {'status': 'not run', 'reason': 'not asked for'})
             for n in names}
    ros_runs = {n: results[n]['ros'] for n in names}
    rows = []
    for row in _rows():
        scen = row['variant'] + row['extended']
        entry = {
            'experiment': row['experiment'], 'figure': row['figure'], 'paper': row['paper'],
            'scenarios': scen,
            'offline paper variant': _cell(row, row['variant'], offline, selected,
                                           lambda n: 'failed: ' + offline[n].get('reason', '')),
            'offline extended': _cell(row, row['extended'], offline, selected,
                                      lambda n: 'failed: ' + offline[n].get('reason', '')),
            BENCH_COLUMN: _cell(row, [n for n in row['extended'] if n in BENCH_SCENARIOS], bench,
                                selected, lambda n: (f'{bench[n]["status"]}: '
                                                     f'{bench[n].get("reason", "")}')),
        }
        ros_names = [n for n in scen if n in selected]
        ros_ok = [n for n in ros_names if ros_runs[n].get('status') == 'ok']
        if ros_ok:
            parts = []
            for n in ros_ok:
                label = 'paper variant: ' if n in row['variant'] else ''
                parts.append(label + row['cell'](ros_runs, [n]))
            for n in ros_names:
                if n not in ros_ok:
                    parts.append(f'{n}: {ros_runs[n]["status"]}: {ros_runs[n].get("reason", "")}')
            entry[ROS_COLUMN] = '; '.join(parts)
        elif ros_names and ros_global:
            entry[ROS_COLUMN] = f'not run ({ros_global})'
        elif ros_names:
            reasons = {ros_runs[n].get('reason', '') for n in ros_names}
            entry[ROS_COLUMN] = (f'{ros_runs[ros_names[0]]["status"]}: '
                                 + '; '.join(sorted(r for r in reasons if r)))
        else:
            entry[ROS_COLUMN] = 'not selected'
        rows.append(entry)
    return rows


def write_report(out, results, names, *, command, ros, ros_status, ros_global, duration, wall_s):
    """Write ``out/report.md`` and ``out/results.json``; returns the path of report.md.

    ``results``: {scenario: {'description', 'overlay', 'offline': run, 'ros': run}},
    each run a dict with its ``status`` ('ok' with ``bag``, ``metrics``, ``extras``,
    ``figures``...; else a ``reason``), for the scenarios ``names`` in that order.
    ``command``: the command line that makes the page again; ``ros``: whether ROS
    runs were asked for, ``ros_status`` how they went (a sentence for the page),
    ``ros_global`` why none ran (short, for the table cells; '' if they were tried);
    ``duration``: the duration override, s (None: the scenarios' own); ``wall_s``:
    how long the runs took.
    """
    out = Path(out)
    rows = _side_by_side(results, names, ros_global)
    plant, plant_lines = _plant_table()
    report = _write_markdown(out, results, rows, names, plant_lines, command, ros_status, wall_s)

    def rel_paths(run):
        run = dict(run)
        if 'bag' in run:
            run['bag'] = _rel(run['bag'], out)
        if 'figures' in run:
            run['figures'] = [{'file': _rel(f, out), 'caption': c} for f, c in run['figures']]
        return run

    doc = {
        'generated': time.strftime('%Y-%m-%dT%H:%M:%S%z'),
        'command': command,
        'duration_override_s': duration,
        'wall_s': wall_s,
        'ros': {'enabled': ros, 'status': ros_status},
        'columns': list(COLUMNS),
        'rows': rows,
        'scenarios': {n: {'description': results[n]['description'],
                          'overlay': results[n]['overlay'],
                          'offline': rel_paths(results[n]['offline']),
                          'bench': rel_paths(results[n].get('bench', {'status': 'not run'})),
                          'ros': rel_paths(results[n]['ros'])} for n in names},
        'plant_sim': plant,
    }
    with open(out / 'results.json', 'w', encoding='utf-8') as f:
        json.dump(doc, f, indent=2, default=_json_default)
        f.write('\n')
    return report


def _json_default(value):
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f'not JSON serialisable: {type(value).__name__}')


__all__ = ['BENCH_COLUMN', 'BENCH_SCENARIOS', 'COLUMNS', 'FIGURE_OF', 'ROS_COLUMN', 'analyse_bag', 'write_report', 'x_difference_mm']
