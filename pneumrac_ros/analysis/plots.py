"""The paper's figures from a recorded bag, as PNG files (matplotlib, Agg).

``plot_bag(path, out_dir)`` reads a bag with :func:`pneumrac_ros.bags.read_bag`
and draws what its run is, in the layout of the paper's figure for that kind
of run (section 5 of the paper):

- a step run (the reference jumps): Fig. 5, panels (a)-(i): (a) position
  tracking r, x_m, x; (b) zoom of one step, reference model against actual;
  (c)/(d) steady state at the top and at the bottom, with the paper's
  +-0.05 mm band around x_m; (e) steady-state error x_m - x; (f) valve input
  voltage; (g)-(i) the estimates fv_hat, fcpos_hat, fcneg_hat. With a payload
  (``payload=True``; by default guessed from 'payload' in the bag's folder
  name) it is Fig. 8, whose panels (a)-(g) are tracking, top, bottom, valve
  and the three estimates, with a +-0.1 mm band; its remaining two cells show
  the step zoom and the steady-state error, marked "as Fig. 5b/5e".
- a sine run: Fig. 6 (0.5 Hz), Fig. 7 (1 Hz) or Fig. 9 (with payload): (a)
  tracking, (b) tracking error x_m - x with the paper's bound, (c)-(e) the
  estimates, plus the valve voltage in the last cell.
- a force run (force state but no MRAC): Fig. 4a (1 Hz) or 4b (20 Hz):
  actuation force against desired force, a zoom over a few periods, the force
  error and the valve voltage.
- every position run also gets ``force_tracking.png``: actuation force against
  desired force of the inner sliding-mode loop (as Fig. 4, in closed loop).

Axes are in s, mm, N, N s/m and V. Gain changes recorded on
``/parameter_events`` (``rcl_interfaces/msg/ParameterEvent``, changed
parameters) are drawn as dotted vertical lines labelled ``name=value`` at the
sample time they happened (the event's log time mapped onto the run's sample
time t through /pneumrac/state's log times). A panel whose topic is not in the
bag says so inside it, and the result lists what was skipped.

Figures are built with ``matplotlib.figure.Figure`` on an Agg canvas, never
through pyplot: no global backend switch, no display needed, safe in threads.
"""

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.transforms import blended_transform_factory

from .. import bags, contract
from ..core.errors import PneumracError
from .metrics import FORCE_SKIP_S, estimate_period, find_steps

MM = 1e3
# What the figures draw (read_bag decodes only these).
PLOTTED_TOPICS = (contract.STATE, contract.REFERENCE, contract.VALVE_CMD, contract.MRAC_STATE,
                  contract.FORCE_STATE)
FIGURES = ('auto', '4', '5', '6', '7', '8', '9')
PAPER_BAND_MM = {'5': 0.05, '8': 0.1}           # steady-state error bounds of 5.2.1 / 5.3.1
PAPER_TRACKING_MM = {'6': 0.7, '7': 1.2}         # sine tracking bounds of 5.2
DPI = 100
COLORS = {'r': '0.45', 'xm': 'tab:blue', 'x': 'tab:red', 'fd': 'tab:blue', 'f_act': 'tab:red',
          'event': 'tab:purple'}


class PlotError(PneumracError):
    """A figure that cannot be drawn (bad option, unwritable output folder)."""


@dataclass
class PlotResult:
    """What :func:`plot_bag` wrote: ``files`` (PNGs, then index.md) and what it left out."""
    files: list
    kind: str                       # 'step', 'sine', 'force' or 'other'
    figure: str                     # the paper figure, e.g. 'Fig. 5'
    skipped: list = field(default_factory=list)
    events: list = field(default_factory=list)      # (t, 'name=value') drawn
    captions: dict = field(default_factory=dict)    # file name -> caption


# ----------------------------------------------------------------------------- data

class _Run:
    """The columns of a bag the figures use, in plotting units, or None where missing."""

    def __init__(self, data):
        self.data = data
        self.present = set(data.arrays)

        def col(topic, name, scale=1.0):
            if topic not in data.arrays:
                return None, None
            return data.arrays[topic][:, 0], bags.field(data, topic, name) * scale

        self.t_x, self.x = col(contract.STATE, 'x', MM)
        self.t_r, self.r = col(contract.REFERENCE, 'r', MM)
        self.t_m, self.xm = col(contract.MRAC_STATE, 'xm', MM)
        _, self.e = col(contract.MRAC_STATE, 'e', MM)
        _, self.fv = col(contract.MRAC_STATE, 'fv_hat')
        _, self.fcpos = col(contract.MRAC_STATE, 'fcpos_hat')
        _, self.fcneg = col(contract.MRAC_STATE, 'fcneg_hat')
        self.t_v, self.volt = col(contract.VALVE_CMD, 'voltage')
        self.t_f, self.f_act = col(contract.FORCE_STATE, 'f_act')
        _, self.fd = col(contract.FORCE_STATE, 'fd')
        times = [a[:, 0] for a in data.arrays.values() if len(a)]
        self.t0 = float(min(t.min() for t in times))
        self.t1 = float(max(t.max() for t in times))
        self.steps = find_steps(self.t_r, self.r / MM) if self.r is not None else []

    def kind(self):
        if self.r is not None:
            return 'step' if self.steps else 'sine'
        if self.f_act is not None:
            return 'force'
        return 'other'

    def frequency(self, t, v):
        if t is None:
            return None
        period = estimate_period(t, v)
        return 1.0 / period if period else None


def _format_value(value):
    """A rcl_interfaces/ParameterValue as short text."""
    kind = int(getattr(value, 'type', 0))
    if kind == 1:
        return 'true' if value.bool_value else 'false'
    if kind == 2:
        return str(int(value.integer_value))
    if kind == 3:
        return f'{float(value.double_value):g}'
    if kind == 4:
        return str(value.string_value)
    arrays = {5: 'byte_array_value', 6: 'bool_array_value', 7: 'integer_array_value',
              8: 'double_array_value', 9: 'string_array_value'}
    if kind in arrays:
        items = list(getattr(value, arrays[kind]))
        text = '[' + ', '.join(f'{v:g}' if isinstance(v, float) else str(v) for v in items[:4])
        return text + (', ...]' if len(items) > 4 else ']')
    return '?'


def parameter_changes(path, data):
    """Gain changes in the bag: a list of (sample time t in s, 'name=value'), in time order.

    Only ``changed_parameters`` count (``new_parameters`` are the declarations at
    start-up). Log times are mapped onto sample times through the log times of
    /pneumrac/state (of the first topic if there is no state), so the lines sit
    right in lockstep (log time = t) and in real-time runs alike.
    """
    if '/parameter_events' not in data.msgtypes:
        return []
    if data.msgtypes['/parameter_events'] != bags.PARAMETER_EVENT:
        return []
    events = bags.parameter_events(path, getattr(data, 'namespace', ''))
    topic = contract.STATE if contract.STATE in data.stamps else next(iter(data.stamps))
    stamps = data.stamps[topic].astype(float)
    times = data.arrays[topic][:, 0]
    out = []
    for stamp, msg in events:
        for p in msg.changed_parameters:
            if len(stamps) > 1:
                t = float(np.interp(float(stamp), stamps, times,
                                    left=np.nan, right=np.nan))
            else:
                t = float(times[0]) if len(times) else float('nan')
            if np.isfinite(t):
                out.append((t, f'{p.name}={_format_value(p.value)}'))
    out.sort(key=lambda e: e[0])
    return out


# ----------------------------------------------------------------------------- drawing helpers

def _new_figure(rows, cols, width=5.0, height=3.2):
    # Fixed margins rather than constrained layout: the layout solver took longer
    # than drawing the data, and the panels are regular.
    fig = Figure(figsize=(cols * width, rows * height), dpi=DPI)
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, squeeze=False)
    fig.subplots_adjust(left=0.95 / (cols * width), right=1 - 0.3 / (cols * width),
                        bottom=0.55 / (rows * height), top=1 - 0.6 / (rows * height),
                        wspace=0.36, hspace=0.5)
    return fig, axes


def _save(fig, path):
    fig.savefig(path, dpi=DPI, format='png')
    return path


def _placeholder(ax, title, why):
    ax.set_title(title, fontsize=10)
    ax.text(0.5, 0.5, f'not drawn:\n{why}', transform=ax.transAxes, ha='center', va='center',
            fontsize=9, color='0.4', wrap=True)
    ax.set_xticks([])
    ax.set_yticks([])


def _style(ax, title, ylabel, xlabel='time t (s)'):
    ax.set_title(title, fontsize=10)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, lw=0.4, alpha=0.6)


def _window(t, v, lo, hi):
    sel = (t >= lo) & (t <= hi)
    return t[sel], v[sel]


def _events(ax, events, label):
    """Dotted lines at the gain changes inside the x range of ``ax``."""
    lo, hi = ax.get_xlim()
    trans = blended_transform_factory(ax.transData, ax.transAxes)
    for t, text in events:
        if lo <= t <= hi:
            ax.axvline(t, color=COLORS['event'], ls=':', lw=1.0)
            if label:
                ax.text(t, 0.98, ' ' + text, transform=trans, rotation=90, va='top', ha='right',
                        fontsize=7, color=COLORS['event'])


class _Panels:
    """Draws the panels; records what it could not draw."""

    def __init__(self, run, events, figure_name):
        self.run = run
        self.events = events
        self.figure = figure_name
        self.skipped = []

    def skip(self, ax, title, *topics):
        missing = [t for t in topics if t not in self.run.present]
        why = 'needs ' + ', '.join(missing) + ' (not in the bag)'
        _placeholder(ax, title, why)
        self.skipped.append(f'{self.figure} {title}: {why}')

    def _finish(self, ax, label_events=False, xlim=None):
        if xlim is not None:
            ax.set_xlim(*xlim)
        _events(ax, self.events, label_events)

    # -- position ------------------------------------------------------------------------
    def tracking(self, ax, title, xlim=None, label_events=True):
        run = self.run
        if run.x is None and run.xm is None and run.r is None:
            return self.skip(ax, title, contract.STATE, contract.MRAC_STATE, contract.REFERENCE)
        lo, hi = xlim if xlim else (run.t0, run.t1)
        if run.r is not None:
            ax.plot(*_window(run.t_r, run.r, lo, hi), color=COLORS['r'], ls='--', lw=1.0,
                    label='command r')
        if run.xm is not None:
            ax.plot(*_window(run.t_m, run.xm, lo, hi), color=COLORS['xm'], lw=1.2,
                    label='reference model $x_m$')
        if run.x is not None:
            ax.plot(*_window(run.t_x, run.x, lo, hi), color=COLORS['x'], lw=1.0,
                    label='measured $x$')
        _style(ax, title, 'position (mm)')
        ax.legend(fontsize=7, loc='lower right')
        self._finish(ax, label_events, (lo, hi))
        missing = [n for n, v in (('x_m', run.xm), ('x', run.x), ('r', run.r)) if v is None]
        if missing:
            self.skipped.append(f'{self.figure} {title}: {", ".join(missing)} not drawn '
                                '(topic not in the bag)')

    def steady(self, ax, title, level, window, band):
        """Zoom on a plateau: r, x_m and x with x_m +- band."""
        run = self.run
        if run.x is None or run.xm is None:
            return self.skip(ax, title, contract.STATE, contract.MRAC_STATE)
        lo, hi = window
        tm, xm = _window(run.t_m, run.xm, lo, hi)
        tx, x = _window(run.t_x, run.x, lo, hi)
        if not len(tm) or not len(tx):
            return _placeholder(ax, title, 'no samples in the window')
        ax.fill_between(tm, xm - band, xm + band, color=COLORS['xm'], alpha=0.15, lw=0,
                        label=f'$x_m$ $\\pm${band:g} mm (paper)')
        ax.plot(tm, xm, color=COLORS['xm'], lw=1.2, label='$x_m$')
        ax.plot(tx, x, color=COLORS['x'], lw=0.8, label='$x$')
        dev = max(float(np.max(np.abs(x - level))), float(np.max(np.abs(xm - level))))
        half = min(max(3 * band, 1.2 * dev), 2.0)
        ax.set_ylim(level - half, level + half)
        _style(ax, title, 'position (mm)')
        ax.legend(fontsize=7, loc='upper right')
        self._finish(ax, False, (lo, hi))

    def error(self, ax, title, band=None, bound=None, ylim=None):
        """Tracking error x_m - x over the run (zoomed when ``ylim`` is given)."""
        run = self.run
        if run.e is None:
            return self.skip(ax, title, contract.MRAC_STATE)
        ax.plot(run.t_m, run.e, color='tab:green', lw=0.8, label='$e = x_m - x$')
        if band:
            ax.axhspan(-band, band, color=COLORS['xm'], alpha=0.12, lw=0,
                       label=f'$\\pm${band:g} mm (paper)')
        if bound:
            for s in (-bound, bound):
                ax.axhline(s, color='k', ls='--', lw=0.8)
            ax.plot([], [], color='k', ls='--', lw=0.8, label=f'paper: within {bound:g} mm')
        if ylim:
            ax.set_ylim(-ylim, ylim)
        if band:
            text = _hold_summary(run.data)
            if text:
                ax.text(0.01, 0.02, text, transform=ax.transAxes, fontsize=7, va='bottom',
                        bbox=dict(facecolor='white', alpha=0.8, lw=0))
        _style(ax, title, 'error $x_m - x$ (mm)')
        ax.legend(fontsize=7, loc='upper right')
        self._finish(ax, False, (run.t0, run.t1))

    def valve(self, ax, title):
        run = self.run
        if run.volt is None:
            return self.skip(ax, title, contract.VALVE_CMD)
        ax.plot(run.t_v, run.volt, color='tab:olive', lw=0.6)
        ax.axhline(5.0, color='0.5', ls=':', lw=0.8)
        _style(ax, title, 'valve input voltage (V)')
        self._finish(ax, False, (run.t0, run.t1))

    def estimate(self, ax, title, which):
        run = self.run
        values = {'fv': run.fv, 'fcpos': run.fcpos, 'fcneg': run.fcneg}[which]
        if values is None:
            return self.skip(ax, title, contract.MRAC_STATE)
        label = {'fv': ('$\\hat F_v$', 'viscous $\\hat F_v$ (N s/m)'),
                 'fcpos': ('$\\hat F_{c+}$', 'Coulomb $\\hat F_{c+}$ (N)'),
                 'fcneg': ('$\\hat F_{c-}$', 'Coulomb $\\hat F_{c-}$ (N)')}[which]
        ax.plot(run.t_m, values, color='tab:purple' if which == 'fv' else 'tab:brown', lw=1.0,
                label=label[0])
        final = float(np.mean(values[run.t_m >= run.t_m[-1] - 0.1]))
        ax.text(0.98, 0.04, f'final {final:.3g}', transform=ax.transAxes, ha='right',
                va='bottom', fontsize=8,
                bbox=dict(facecolor='white', edgecolor='none', alpha=0.85, pad=1.5))
        _style(ax, title, label[1])
        self._finish(ax, True, (run.t0, run.t1))

    # -- force -------------------------------------------------------------------------------
    def force(self, ax, title, xlim=None, label_events=True):
        run = self.run
        if run.f_act is None:
            return self.skip(ax, title, contract.FORCE_STATE)
        lo, hi = xlim if xlim else (run.t0, run.t1)
        ax.plot(*_window(run.t_f, run.fd, lo, hi), color=COLORS['fd'], lw=1.2,
                label='desired $F_d$')
        ax.plot(*_window(run.t_f, run.f_act, lo, hi), color=COLORS['f_act'], lw=0.9,
                label='actuation $F_{act}$')
        _style(ax, title, 'force (N)')
        ax.legend(fontsize=7, loc='upper right')
        self._finish(ax, label_events, (lo, hi))

    def force_error(self, ax, title):
        run = self.run
        if run.f_act is None:
            return self.skip(ax, title, contract.FORCE_STATE)
        # From 0.1 s on, as the metric (force_tracking_rms_n): the loop starts from rest.
        sel = run.t_f >= run.t_f[0] + FORCE_SKIP_S
        ax.plot(run.t_f[sel], run.f_act[sel] - run.fd[sel], color='tab:green', lw=0.6)
        _style(ax, title, '$F_{act} - F_d$ (N)')
        self._finish(ax, False, (run.t0, run.t1))


# ----------------------------------------------------------------------------- step windows

def _step_views(run):
    """(one up step's zoom window, top plateau window, top level, bottom window, bottom level)."""
    steps = run.steps
    end = run.t1
    plateaus = []       # (start, stop, level_mm, up)
    for k, (ts, r0, r1) in enumerate(steps):
        stop = steps[k + 1][0] if k + 1 < len(steps) else end
        plateaus.append((ts, stop, r1 * MM, r1 > r0))
    if not plateaus:
        return None
    ups = [p for p in plateaus if p[3]] or plateaus
    downs = [p for p in plateaus if not p[3]] or plateaus
    # The last complete up step (the estimates have settled by then), as in Fig. 5b.
    full_ups = [p for p in ups if p[1] - p[0] >= 0.6] or ups
    shown = full_ups[-1]
    zoom = (shown[0] - 0.1, min(shown[0] + 0.5, shown[1]))

    def last_part(p):
        length = min(1.0, 0.5 * (p[1] - p[0]))
        return (p[1] - length, p[1])

    top = max(ups, key=lambda p: (p[2], p[1] - p[0] >= 1.0, p[0]))
    bottom = min(downs, key=lambda p: (p[2], -(p[1] - p[0] >= 1.0), -p[0]))
    return zoom, last_part(top), top[2], last_part(bottom), bottom[2]


def _hold_summary(data):
    """The worst hold's steady-state figures (metrics.py) as a line or two, or ''."""
    from .metrics import compute_metrics
    m = compute_metrics(data.arrays)
    if m['steady_state_error_mm'] is None:
        return ''
    text = (f'worst hold, last 0.5 s: mean |e| {m["steady_state_error_mm"]:.3f} mm, '
            f'p95 {m["steady_state_error_p95_mm"]:.3f} mm')
    if m['position_error_true_mm'] is not None:
        text += f'\ntrue position: mean |r - x| {m["position_error_true_mm"]:.3f} mm'
    return text


def _steady_error_ylim(run, band):
    """Half-range of the steady-state error panel: the worst plateau's end, at least 3 bands."""
    worst = 0.0
    if run.e is not None:
        for k, (ts, _r0, _r1) in enumerate(run.steps):
            stop = run.steps[k + 1][0] if k + 1 < len(run.steps) else run.t1
            sel = (run.t_m >= stop - 0.5) & (run.t_m <= stop)
            if np.any(sel):
                worst = max(worst, float(np.max(np.abs(run.e[sel]))))
    return min(max(3 * band, 1.3 * worst), 5.0)


# ----------------------------------------------------------------------------- figures

def _fig_step(run, events, number, name, out):
    band = PAPER_BAND_MM.get(number, 0.05)
    P = _Panels(run, events, f'Fig. {number}')
    fig, ax = _new_figure(3, 3)
    views = _step_views(run)
    zoom, top, top_level, bottom, bottom_level = views
    if number == '8':
        fig.suptitle(f'Fig. 8: 60 mm step tracking with model mass error ({name})', fontsize=12)
        cells = [
            (ax[0, 0], lambda a: P.tracking(a, '(a) 60 mm step tracking with payload disturbance')),
            (ax[0, 1], lambda a: P.steady(a, '(b) zoom of step tracking precision at top',
                                          top_level, top, band)),
            (ax[0, 2], lambda a: P.steady(a, '(c) zoom of step tracking precision at bottom',
                                          bottom_level, bottom, band)),
            (ax[1, 0], lambda a: P.valve(a, '(d) valve input voltage')),
            (ax[1, 1], lambda a: P.tracking(a, 'as Fig. 5b: zoom of one step (reference model '
                                            'vs actual)', xlim=zoom, label_events=False)),
            (ax[1, 2], lambda a: P.error(a, 'as Fig. 5e: zoom of steady-state error', band=band,
                                         ylim=_steady_error_ylim(run, band))),
            (ax[2, 0], lambda a: P.estimate(a, '(e) viscous friction estimation', 'fv')),
            (ax[2, 1], lambda a: P.estimate(a, '(f) positive direction Coulomb friction '
                                            'estimation', 'fcpos')),
            (ax[2, 2], lambda a: P.estimate(a, '(g) negative direction Coulomb friction '
                                            'estimation', 'fcneg')),
        ]
        file, caption = 'fig8_step_payload.png', (
            'Fig. 8: 60 mm step tracking with model mass error: (a) position tracking, (b) upper '
            'and (c) lower steady state, (d) valve command, (e) viscous, (f) positive and (g) '
            'negative Coulomb friction estimates; plus the step zoom and steady-state error of '
            'Fig. 5b/5e')
    else:
        fig.suptitle(f'Fig. 5: 60 mm step response ({name})', fontsize=12)
        cells = [
            (ax[0, 0], lambda a: P.tracking(a, '(a) 60 mm step tracking')),
            (ax[0, 1], lambda a: P.tracking(a, '(b) zoom of one step: reference model response '
                                            'and actual', xlim=zoom, label_events=False)),
            (ax[0, 2], lambda a: P.steady(a, '(c) zoom of step tracking precision at top',
                                          top_level, top, band)),
            (ax[1, 0], lambda a: P.steady(a, '(d) zoom of step tracking precision at bottom',
                                          bottom_level, bottom, band)),
            (ax[1, 1], lambda a: P.error(a, '(e) zoom of steady-state error', band=band,
                                         ylim=_steady_error_ylim(run, band))),
            (ax[1, 2], lambda a: P.valve(a, '(f) valve input voltage')),
            (ax[2, 0], lambda a: P.estimate(a, '(g) viscous friction parameter estimation', 'fv')),
            (ax[2, 1], lambda a: P.estimate(a, '(h) positive direction Coulomb friction '
                                            'estimation', 'fcpos')),
            (ax[2, 2], lambda a: P.estimate(a, '(i) negative direction Coulomb friction '
                                            'estimation', 'fcneg')),
        ]
        file, caption = 'fig5_step.png', (
            'Fig. 5: 60 mm step response: (a) position tracking, (b) one step, reference model '
            'and actual response, (c) upper and (d) lower steady state, (e) steady-state error, '
            '(f) valve command, (g) viscous, (h) positive and (i) negative Coulomb friction '
            'estimates')
    for axis, draw in cells:
        draw(axis)
    return _save(fig, out / file), caption, P.skipped


def _fig_sine(run, events, number, name, out):
    P = _Panels(run, events, f'Fig. {number}')
    freq = run.frequency(run.t_r, run.r)
    ftext = f'{freq:.2g} Hz' if freq else 'sine'
    payload = number == '9'
    head = {'6': '0.5 Hz 60 mm sinusoidal tracking', '7': '1 Hz 60 mm sinusoidal tracking',
            '9': f'{ftext} 60 mm sinusoidal tracking with model mass error'}[number]
    fig, ax = _new_figure(3, 2, width=6.5)
    fig.suptitle(f'Fig. {number}: {head} ({name}; reference at {ftext})', fontsize=12)
    P.tracking(ax[0, 0], f'(a) {ftext} sinusoidal tracking' + (' with payload' if payload else ''))
    P.error(ax[0, 1], '(b) position tracking error', bound=PAPER_TRACKING_MM.get(number))
    P.estimate(ax[1, 0], '(c) viscous friction parameter estimation', 'fv')
    P.estimate(ax[1, 1], '(d) positive direction Coulomb friction estimation', 'fcpos')
    P.estimate(ax[2, 0], '(e) negative direction Coulomb friction estimation', 'fcneg')
    P.valve(ax[2, 1], 'valve input voltage (not in the paper\'s figure)')
    slug = {'6': 'fig6_sine_0p5hz.png', '7': 'fig7_sine_1hz.png', '9': 'fig9_sine_payload.png'}
    caption = (f'Fig. {number}: {head}: (a) position tracking, (b) position error, (c) viscous, '
               '(d) positive and (e) negative Coulomb friction estimates; valve voltage added')
    return _save(fig, out / slug[number]), caption, P.skipped


def _fig_force(run, events, name, out, closed_loop):
    freq = run.frequency(run.t_f, run.fd) if run.fd is not None else None
    ftext = f'{freq:.2g} Hz' if freq else ''
    if closed_loop:
        figname, file = 'force loop', 'force_tracking.png'
        title = (f'Actuation vs desired force of the sliding-mode force loop, in closed loop '
                 f'under the MRAC (cf. Fig. 4) ({name})')
        caption = ('Actuation force F_act against the desired force F_d of the MRAC (inner '
                   'sliding-mode loop, cf. Fig. 4): whole run, zoom, force error')
    else:
        letter = ('b' if freq > 5 else 'a') if freq else ''
        figname = f'Fig. 4{letter}'
        slug = ftext.replace(' ', '').replace('.', 'p').lower()
        file = f'fig4{letter}_force_{slug}.png' if freq else 'fig4_force.png'
        title = f'Fig. 4{letter}: {ftext} actuation force tracking, rod fixed mid-stroke ({name})'
        caption = (f'Fig. 4{letter}: sliding-mode actuator force tracking of a {ftext} sine: '
                   'whole run, zoom over a few periods, force error, valve voltage')
    P = _Panels(run, events, figname)
    fig, ax = _new_figure(2, 2, width=6.5)
    fig.suptitle(title, fontsize=12)
    P.force(ax[0, 0], f'(a) {ftext} actuation force tracking'.replace('  ', ' ')
            if not closed_loop else '(a) actuation force vs desired force')
    zoom = None
    if run.f_act is not None:
        if freq:
            span = min(3.0 / freq, run.t1 - run.t0)
        else:
            span = min(1.0, run.t1 - run.t0)
        if closed_loop and run.steps:
            ts = _step_views(run)[0][0] + 0.1
            zoom = (ts - 0.1, ts + 0.5)
        else:
            zoom = (run.t1 - span, run.t1)
    P.force(ax[0, 1], '(b) zoom', xlim=zoom, label_events=False)
    P.force_error(ax[1, 0], f'(c) force tracking error (from t = {FORCE_SKIP_S:g} s on)')
    P.valve(ax[1, 1], '(d) valve input voltage')
    return _save(fig, out / file), caption, P.skipped


# ----------------------------------------------------------------------------- entry point

def _choose_figure(run, figure, payload, kind):
    if figure != 'auto':
        return figure
    if kind == 'force':
        return '4'
    if kind == 'step':
        return '8' if payload else '5'
    if kind == 'sine':
        if payload:
            return '9'
        freq = run.frequency(run.t_r, run.r)
        return '7' if freq and freq > 0.75 else '6'
    return '5'


def _check_figure(figure, kind):
    wanted = {'4': ('force',), '5': ('step',), '8': ('step',), '6': ('sine',), '7': ('sine',),
              '9': ('sine',)}[figure]
    if kind not in wanted and kind != 'other':
        raise PlotError(f'figure {figure} is a {wanted[0]} run; this bag is a {kind} run '
                        '(use --figure auto)')


def plot_bag(path, out_dir, figure='auto', payload=None, name=None, namespace=None):
    """Draw the paper's figures of the bag at ``path`` into ``out_dir``; returns a PlotResult.

    ``figure`` forces the layout ('4'-'9'); 'auto' picks it from the run: force,
    step (5, or 8 with payload) or sine (6 at 0.5 Hz, 7 at 1 Hz, 9 with payload).
    ``payload`` (None: 'payload' in the bag's folder name) selects Fig. 8/9.
    ``name`` labels the figures (default: the bag's folder name, and the namespace).
    ``namespace`` ('axis1') draws the loop in that namespace of a bag of several.
    Raises BagError for a bag that cannot be read, PlotError for a bad option or
    output folder.
    """
    path = Path(path)
    data = bags.read_bag(path, topics=PLOTTED_TOPICS, namespace=namespace)
    if name is None and data.namespace:
        name = f'{path.resolve().name} {data.namespace}'
    return plot_data(data, path, out_dir, figure=figure, payload=payload, name=name)


def plot_data(data, path, out_dir, figure='auto', payload=None, name=None):
    """:func:`plot_bag` for a bag already read (``data`` from read_bag of ``path``).

    ``path`` is only opened again for /parameter_events, when the bag has them.
    """
    if figure not in FIGURES:
        raise PlotError(f'figure {figure!r} is not one of {", ".join(FIGURES)}')
    path = Path(path)
    name = name or path.resolve().name
    if payload is None:
        payload = 'payload' in name.lower()
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise PlotError(f'{out}: cannot create the output folder: {err.strerror or err}') from None
    if not os.access(out, os.W_OK):
        raise PlotError(f'{out}: output folder is not writable')

    run = _Run(data)
    kind = run.kind()
    number = _choose_figure(run, figure, payload, kind)
    _check_figure(number, kind)
    events = parameter_changes(path, data)
    files, captions, skipped = [], {}, []

    def add(result):
        file, caption, skip = result
        files.append(file)
        captions[file.name] = caption
        skipped.extend(skip)

    if number == '4':
        add(_fig_force(run, events, name, out, closed_loop=False))
    else:
        if number in ('5', '8') and not run.steps:
            # No reference (or one without jumps): the tracking/error/estimates layout.
            number = '9' if number == '8' else '6'
        if number in ('5', '8'):
            add(_fig_step(run, events, number, name, out))
        else:
            add(_fig_sine(run, events, number, name, out))
        add(_fig_force(run, events, name, out, closed_loop=True))
    result = PlotResult(files=files, kind=kind, figure=f'Fig. {number}', skipped=skipped,
                        events=events, captions=captions)
    ns = getattr(data, 'namespace', '')
    index = _write_index(out, f'{path}, namespace {ns}' if ns else path, result)
    result.files.append(index)
    return result


def _write_index(out, path, result):
    lines = [f'# Figures of {path}', '',
             f'Run kind: {result.kind}; layout of the paper\'s {result.figure}. Units: s, mm, N, '
             'N s/m, V.', '']
    for file in result.files:
        lines += [f'## {file.name}', '', result.captions[file.name], '',
                  f'![{result.captions[file.name]}]({file.name})', '']
    if result.events:
        lines += ['## Gain changes (/parameter_events)', '']
        lines += [f'- t = {t:.3f} s: `{text}`' for t, text in result.events] + ['']
    if result.skipped:
        lines += ['## Not drawn', '']
        lines += [f'- {s}' for s in result.skipped] + ['']
    index = out / 'index.md'
    index.write_text('\n'.join(lines), encoding='utf-8')
    return index


__all__ = ['FIGURES', 'PLOTTED_TOPICS', 'PlotError', 'PlotResult', 'parameter_changes', 'plot_bag',
           'plot_data']
