"""MRAC position controller: reference model (Eq. 19), desired force (Eq. 20),
filtered error (Eq. 27) and adaptation law (Eq. 36).

    xm'' + 2 zeta wn xm' + wn^2 xm = wn^2 r                              (19)
    Fd = M (xm'' + kv e' + kp e) - M g cos(theta)
         + Fv^ x' + Fcpos^ sat1(x') + Fcneg^ sat2(x')                    (20)
    e = xm - x,  e1 = e' + eta e                                          (27)
    d/dt [Fv^, Fcpos^, Fcneg^] = [g1 x', g2 sat1, g3 sat2] e1 / M         (36)

Variants (parameter ``variant``):

- ``paper``: exactly the above. What stops it short of the target on a plant with
  stiction and the paper's sensors (measured on step_60mm_paper, the last 0.5 s of each
  hold): the measured velocity at rest is never zero but sensor noise (+-4 mm/s, sigma
  2 mm/s: the mains pick-up through the differentiator), so sat1 and sat2 are each on
  for half of the samples, at random. The friction feed-forward chatters between
  +F_cpos^ and -F_cneg^ and averages to (F_cpos^ - F_cneg^)/2, an offset that does not
  push in the direction of e; the adaptation sees the same random regressor and, with
  Table 3's gamma2 = gamma3 = 50, drifts by about 0.1 N/s, too slow to matter in a 2 s
  hold. What is left against static friction is M kp e, and the piston stays where it
  falls below the break-away force (0.58 mm of error on average there, 0.76 mm worst).
- ``extended`` (default) adds, each switchable:
  * the at-rest remedy: when |x'| < ``rest_velocity`` (above the velocity noise), the
    friction direction in H (and so in Eq. 20 and Eq. 36) is taken from the error, as a
    smooth sign s = sat(e / ``rest_error``), instead of from the noise-dominated velocity: at
    rest the static friction of the plant opposes the net applied force, whose direction
    is that of e. By default (``rest_friction_offset``) the term runs between the force
    that starts a move each way, F_cpos^ (1 + s)/2 - F_cneg^ (1 - s)/2: at e = 0 it is
    the estimates' common offset (F_cpos^ - F_cneg^)/2, which is what an unmodelled load
    does to them (false: F_cpos^ max(s, 0) + F_cneg^ min(s, 0), zero at e = 0). With
    ``adapt_at_rest`` (on by default) the Coulomb estimates keep adapting while the
    piston rests in a hold, through that regressor and from eta e alone (e' at rest is
    the velocity noise): near e = 0 they learn the offset, beyond ``rest_error`` the
    level of the error's direction. Integral action on e while the model and the
    piston are at rest (``rest_integral_gain``, on by default, clamped to
    ``rest_integral_limit``, restarted at every new move) supplies the Stribeck excess and
    any static offset; it is released when the piston breaks away
    (``rest_integral_release``), and optionally reset when e changes sign
    (``rest_integral_reset``, off). The piston counts as moving again only once |x'|
    has stayed at or above ``rest_velocity`` for ``rest_exit_time`` (5 ms): a crossing
    by velocity noise is not a break-away;
  * adaptation only where it measures friction: at rest only as above, none while |e|
    exceeds ``adapt_error_max`` during the flow-limited transient of a step (``adapt_gate``:
    'step' arms that hold at a jump of r and lifts it when model and piston have arrived;
    'always' holds whenever |e| is large, which on a smooth reference blocks exactly the
    large errors a plant with unmodelled offsets needs to learn from);
  * a dead zone on e1 (``e1_dead_zone``, above the sensor model's velocity noise);
  * projection of each estimate onto [fv_min, fv_max] / [fc_min, fc_max], and of the mean
    Coulomb estimate (F_cpos^ + F_cneg^)/2 onto >= ``fc_mean_min`` (dissipative
    friction; in the metric of Eq. 30, so the offset F_cpos^ - F_cneg^ is kept exactly
    when gamma2 = gamma3; asymmetric model only);
  * ``fd_dot_acceleration``: whether fd_dot, the force law's feed-forward, carries the
    measured acceleration (on by default, as the derivative of Eq. 20; config/hardware.yaml
    turns it off: with 1-3 ms of loop delay it feeds a 40 Hz limit cycle of the force loop);
  * ``friction_regressor``: the velocity of the friction terms (H of Eq. 20 and 36):
    'measured' (default) as the paper, or 'model' (desired compensation, after Sadegh
    and Horowitz): while the reference moves, the viscous term and the Coulomb direction
    take the model's xm', so the Coulomb term turns with the model at a reversal rather
    than after the lagged, noisy measured velocity (config/hardware.yaml); in a hold (a
    step's transient included: there the model's velocity runs far ahead of a
    flow-limited piston, and F_v^ xm' overshot the bench plant's step by 0.32 mm against
    0.07 mm) the measured velocity and the at-rest rules;
  * ``rest_dither_amplitude`` / ``rest_dither_frequency``: a sinusoidal dither in fd while
    the reference stands still and the model is at rest (from zero at each hold; not in
    fd_dot), against stick-slip hunting (config/stiction.yaml);
  * ``rest_error_filter``: a first-order low-pass on the e of the at-rest direction;
  * ``freeze_adaptation`` (and a hold the node uses while its input is stale).
- ``coulomb_model = symmetric``: one Coulomb parameter Fc^ sgn(x') (adapted with
  gamma2), the ablation of section 4; it is reported in both fcpos_hat and
  fcneg_hat.

Take-over (design.md 7.2): the first step after ``reset()`` or ``take_over()``
starts the reference model at the *measured* position, at rest, so e = 0 and the
first desired force is the one that holds the axis where it is. A gap between
that position and the reference larger than ``takeover_tolerance`` is closed by a
:class:`~pneumrac_ros.core.takeover.Tracker`: the model's input starts at the
measured position and follows r with its speed relative to r limited to
``takeover_velocity`` and its acceleration to ``takeover_acceleration``, until it
is on r (a step of r meanwhile is approached, never jumped to). ``take_over()``
keeps the learnt estimates; ``reset()`` does not.
"""

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from .config import set_derived, typed_params
from .errors import NonFiniteInputError
from .linear import zoh_discretize
from .takeover import Tracker
from .saturation import sat


@dataclass(frozen=True, slots=True)
class MracParams:
    """The ``mrac_controller`` parameters of the law (params.py has each one's meaning):
    rad/s, rad/s^2, kg, kg^2/m^2, kg^2/s^2, rad, m/s^2, N, N*s/m, m, m/s, m/s^2.

    Derived once: ``extended`` (variant 'extended'), ``symmetric`` (coulomb_model
    'symmetric') and ``weight`` = M g cos(theta), N, the gravity term of Eq. 20.
    """

    variant: str
    coulomb_model: str
    omega_n: float
    zeta: float
    kv: float
    kp: float
    eta: float
    gamma1: float
    gamma2: float
    gamma3: float
    mass: float
    theta: float
    gravity: float
    fv_hat0: float
    fcpos_hat0: float
    fcneg_hat0: float
    freeze_adaptation: bool
    projection: bool
    fv_min: float
    fv_max: float
    fc_min: float
    fc_max: float
    fc_mean_min: float
    e1_dead_zone: float
    adapt_error_max: float
    rest_velocity: float
    rest_error: float
    rest_friction_offset: bool
    adapt_at_rest: bool
    rest_integral_gain: float
    rest_integral_reset: bool
    rest_integral_limit: float
    rest_error_filter: float
    rest_dither_amplitude: float
    rest_dither_frequency: float
    takeover_velocity: float
    takeover_acceleration: float
    takeover_tolerance: float
    adapt_gate: str
    adapt_step_jump: float
    rest_integral_release: bool
    rest_exit_time: float
    fd_dot_acceleration: bool
    friction_regressor: str
    extended: bool = field(init=False)
    symmetric: bool = field(init=False)
    weight: float = field(init=False)

    def __post_init__(self) -> None:
        set_derived(self, extended=self.variant == 'extended',
                    symmetric=self.coulomb_model == 'symmetric',
                    weight=self.mass * self.gravity * math.cos(self.theta))


class ReferenceModel:
    """Eq. 19, discretised exactly with r held over each step: xm (m), xm_dot (m/s) for
    the natural frequency omega_n (rad/s) and damping zeta."""

    def __init__(self, omega_n: float, zeta: float) -> None:
        self.omega_n = omega_n
        self.zeta = zeta
        self._cache = {}
        self.xm = 0.0
        self.xm_dot = 0.0

    def reset(self, x0: float) -> None:
        """At rest at x0 (m)."""
        self.xm = x0
        self.xm_dot = 0.0

    def set_gains(self, omega_n: float, zeta: float) -> None:
        """New omega_n (rad/s) and zeta from the next step on."""
        self.omega_n, self.zeta = omega_n, zeta
        self._cache.clear()

    def accel(self, r: float) -> float:
        """xm'' in m/s^2 for the reference r (m), Eq. 19."""
        wn = self.omega_n
        return wn * wn * (r - self.xm) - 2.0 * self.zeta * wn * self.xm_dot

    def jerk(self, r_dot: float, xm_ddot: float) -> float:
        """d^3 xm/dt^3 in m/s^3 from r' (m/s) and xm'' (m/s^2): Eq. 19 differentiated."""
        wn = self.omega_n
        return wn * wn * (r_dot - self.xm_dot) - 2.0 * self.zeta * wn * xm_ddot

    def advance(self, r: float, dt: float) -> None:
        """Advance by dt (s) with r (m) held (exact zero-order-hold transition)."""
        d = self._cache.get(dt)
        if d is None:
            wn, z = self.omega_n, self.zeta
            d = zoh_discretize([[0.0, 1.0], [-wn * wn, -2.0 * z * wn]], [0.0, wn * wn], dt)
            self._cache[dt] = d
        (p11, p12, p21, p22), (g1, g2) = d
        xm, xmd = self.xm, self.xm_dot
        self.xm = p11 * xm + p12 * xmd + g1 * r
        self.xm_dot = p21 * xm + p22 * xmd + g2 * r


@dataclass(slots=True)
class MracOutput:
    """One step's desired force (N) and rate (N/s), model state (m, m/s, m/s^2), errors
    (m, m/s, m/s) and estimates (N*s/m, N, N)."""
    fd: float
    fd_dot: float
    xm: float
    xm_dot: float
    xm_ddot: float
    e: float
    e_dot: float
    e1: float
    fv_hat: float
    fcpos_hat: float
    fcneg_hat: float


class MracController:
    """Eq. 19-20, 27, 35-36 with the variants above; parameters from mrac_controller.

    ``params``: every ``mrac_controller`` parameter ``{name: value}``, checked by the
    schema and kept as :class:`MracParams` in ``config``. ``hold`` (set by the node while
    its state input is stale) stops the adaptation in every variant.
    """

    def __init__(self, params: Mapping[str, object]) -> None:
        self.params = dict(params)
        self.config = p = typed_params(MracParams, 'mrac_controller', self.params)
        self.model = ReferenceModel(p.omega_n, p.zeta)
        self.hold = False  # set by the node while its state input is stale
        self.reset()

    def set_params(self, changes: Mapping[str, object]) -> None:
        """Apply accepted changes ``{name: value}`` from the next step on; the state and the
        estimates are kept. Raises ParameterError, changing nothing, on a refused value."""
        merged = dict(self.params, **changes)
        p = typed_params(MracParams, 'mrac_controller', merged)
        self.params, self.config = merged, p
        if 'omega_n' in changes or 'zeta' in changes:
            self.model.set_gains(p.omega_n, p.zeta)

    def reset(self) -> None:
        """A new run: estimates back to their start values, then :meth:`take_over`."""
        self.reset_estimates()
        self.take_over()

    def take_over(self) -> None:
        """Start again from the axis as it is, keeping the learnt estimates: the next
        step restarts the reference model at the measured position, at rest."""
        self.started = False
        self.integral = 0.0
        self.moving = False          # extended: the piston counts as moving (rest_exit_time)
        self._fast_for = 0.0         # s that |x'| has been at or above rest_velocity
        self.gate_armed = False      # adapt_gate 'step': a step's transient is under way
        self.last: MracOutput | None = None
        self.tracker: Tracker | None = None   # the take-over's reference until it is on r
        self.e_filtered: float | None = None  # rest_error_filter: e low-passed, m
        self.dither_phase = 0.0      # rest_dither_*: s into the present hold

    def reset_estimates(self) -> None:
        """Estimates back to fv_hat0, fcpos_hat0, fcneg_hat0 (N*s/m, N, N)."""
        p = self.config
        self.fv_hat = p.fv_hat0
        self.fcpos_hat = p.fcpos_hat0
        self.fcneg_hat = p.fcpos_hat0 if p.symmetric else p.fcneg_hat0

    def regressor(self, xdot: float, e: float, moving: bool | None = None) -> tuple[float, float]:
        """(sat1, sat2) of H (Eq. 3-4) for this step from the velocity xdot (m/s), or at rest
        from the error e (m) (extended). ``moving``: whether the piston counts as moving
        (:meth:`step` passes its debounced :attr:`moving`); by default |xdot| >= rest_velocity."""
        p = self.config
        if moving is None:
            moving = abs(xdot) >= p.rest_velocity
        if p.extended and not moving:
            s = sat(e / p.rest_error)
            if p.rest_friction_offset:
                # between the force that starts a move each way: at e = 0 the estimates'
                # common offset (F_cpos^ - F_cneg^)/2, e.g. an unmodelled load's weight
                return 0.5 * (1.0 + s), -0.5 * (1.0 - s)
            return max(s, 0.0), min(s, 0.0)
        return (1.0 if xdot > 0.0 else 0.0), (-1.0 if xdot < 0.0 else 0.0)

    def step(self, dt: float, x: float, xdot: float, xddot: float, r: float,
             r_dot: float = 0.0) -> 'MracOutput':
        """One control step of length dt (s, the time since the previous step) from the
        measured x (m), xdot (m/s), xddot (m/s^2) to the reference r (m), r_dot (m/s).

        dt == 0 returns the previous output; dt < 0 raises; a non-finite input
        raises NonFiniteInputError and leaves the state unchanged.
        """
        if dt < 0.0:
            raise ValueError(f'dt must be >= 0, got {dt!r}')
        # Sample times travel as float seconds, so t_k - t_(k-1) carries rounding noise
        # (k*1e-3 - (k-1)*1e-3 != 1e-3). Rounded to the nanosecond, every path (offline,
        # nodes, replay) uses the same dt and so the same discretisation.
        dt = round(dt * 1e9) * 1e-9
        isfinite = math.isfinite
        if not (isfinite(x) and isfinite(xdot) and isfinite(xddot) and isfinite(r)
                and isfinite(r_dot)):
            for name, value in (('x', x), ('xdot', xdot), ('xddot', xddot), ('r', r),
                                ('r_dot', r_dot)):
                if not isfinite(value):
                    raise NonFiniteInputError(f'MRAC input {name} is not finite: {value!r}')
        if dt == 0.0 and self.last is not None:
            return self.last
        p = self.config
        m = self.model
        if not self.started:
            m.reset(x)
            self.started = True
            dt = 0.0
            self.tracker = (Tracker(x, p.takeover_velocity, p.takeover_acceleration)
                            if abs(x - r) > p.takeover_tolerance else None)
            # a take-over is a step's kind of transient: the force loop and the valve start
            # from wherever they are, the error is not friction (adapt_gate 'step')
            self.gate_armed = True
        elif dt > 0.0:
            m.advance(self._r_prev, dt)
        if self.tracker is not None:
            r_now = self.tracker.step(r, dt)
            if self.tracker.done:
                self.tracker = None
            else:
                r, r_dot = r_now, self.tracker.v
        if dt > 0.0 and abs(r - self._r_prev) > p.adapt_step_jump:
            self.gate_armed = True
        r_held = dt > 0.0 and r == self._r_prev      # a hold: the reference stands still
        self._r_prev = r
        mass = p.mass
        xm, xmd = m.xm, m.xm_dot
        xmdd = m.accel(r)
        e = xm - x
        ed = xmd - xdot
        e1 = ed + p.eta * e
        if p.extended:
            self._update_moving(dt, xdot, xmd, r_held)
        # the velocity of the friction regressor: the measured one, or while the reference
        # moves the model's (friction_regressor 'model', desired compensation); in a hold
        # the measured one and the at-rest rules either way
        e_rest = self._rest_error_input(dt, e) if p.extended else e
        desired = p.extended and p.friction_regressor == 'model'
        v_reg = xdot
        if desired and not r_held and abs(xmd) >= p.rest_velocity:
            v_reg = xmd
            s1, s2 = (1.0, 0.0) if xmd > 0.0 else (0.0, -1.0)
        else:
            s1, s2 = self.regressor(xdot, e_rest, self.moving)
        # (the adaptation's gate stays on the raw velocity: held for the first
        # rest_exit_time of every move too, the estimates learn worse: nominal step_60mm
        # 0.034 mm instead of 0.015)
        at_rest = p.extended and abs(xdot) < p.rest_velocity
        symmetric = p.symmetric
        if symmetric:
            friction = self.fv_hat * v_reg + self.fcpos_hat * (s1 + s2)
        else:
            friction = self.fv_hat * v_reg + self.fcpos_hat * s1 + self.fcneg_hat * s2
        if p.extended:
            self._integrate_at_rest(dt, self.moving, xmd, e)
            if (self.gate_armed and self.tracker is None and abs(r - xm) <= p.adapt_error_max
                    and abs(xmd) < p.rest_velocity):
                self.gate_armed = False   # the model has arrived on r and come to rest
        fd = mass * (xmdd + p.kv * ed + p.kp * e) - p.weight + friction + self.integral
        if p.extended and p.rest_dither_amplitude > 0.0:
            fd += self._dither(dt, r_held and abs(xmd) < p.rest_velocity)
        jerk = m.jerk(r_dot, xmdd)
        if p.extended and not p.fd_dot_acceleration:
            fd_dot = mass * (jerk + p.kv * xmdd + p.kp * ed)
        else:
            fd_dot = mass * (jerk + p.kv * (xmdd - xddot) + p.kp * ed) + self.fv_hat * xddot
        out = MracOutput(fd, fd_dot, xm, xmd, xmdd, e, ed, e1,
                         self.fv_hat, self.fcpos_hat,
                         self.fcpos_hat if symmetric else self.fcneg_hat)
        if not at_rest:
            self._adapt(dt, v_reg, s1, s2, e, e1, xmd)
        elif p.adapt_at_rest and r_held:
            # At rest the measured velocity is sensor noise: in e1 = e' + eta e it is all of
            # e' (e' = -x' with the model at rest), and x' e1 ~ -x'^2 would drag F_v^ down.
            # So only the Coulomb estimates learn, through the at-rest regressor (the
            # error's direction), from eta e, the part of e1 the noise does not make: an
            # integral of e that, unlike the at-rest integral, is not released at
            # break-away and carries over to the next hold. In a hold only: at the
            # reversals of a sine it worsened the bench plant's 1 Hz sine (0.59-0.63
            # against 0.57-0.61 mm over noise seeds 1-5).
            self._adapt(dt, 0.0, s1, s2, e, p.eta * e, xmd, at_rest=True)
        self.last = out
        return out

    def _rest_error_input(self, dt: float, e: float) -> float:
        """The error (m) the at-rest friction direction takes: e, or with
        ``rest_error_filter`` e through a first-order low-pass of that time constant (its
        state follows e on every step, so it is current whenever the piston comes to rest).
        The at-rest term F_c^ sat(e / rest_error) is a position feedback some 8x steeper than
        M kp; on a plant whose friction yields in pre-sliding the loop's 2-5 ms of lag make
        it ring at ~40 Hz, and a few ms of filter take it out there."""
        tau = self.config.rest_error_filter
        if tau <= 0.0:
            return e
        ef = self.e_filtered
        self.e_filtered = ef = e if ef is None else ef + (e - ef) * min(1.0, dt / tau)
        return ef

    def _dither(self, dt: float, in_hold: bool) -> float:
        """``rest_dither_amplitude`` sin(2 pi ``rest_dither_frequency`` t), N, with t the time
        since the present hold began (so it starts from zero); 0 outside a hold."""
        if not in_hold:
            self.dither_phase = 0.0
            return 0.0
        p = self.config
        self.dither_phase += dt
        return p.rest_dither_amplitude * math.sin(2.0 * math.pi * p.rest_dither_frequency
                                                  * self.dither_phase)

    def _update_moving(self, dt: float, xdot: float, xm_dot: float, r_held: bool) -> None:
        """Extended: whether the piston counts as moving this step.

        At rest the measured velocity is sensor noise, and on a noisy axis (mains pick-up
        through the differentiator, the velocity channel's own noise) it crosses
        ``rest_velocity`` for a sample or two now and then. Taken as motion, each crossing
        would release the at-rest integral and swap the friction term for a full Coulomb
        level in the noise's direction: a kick to the held piston. So the piston counts
        as moving once |x'| has stayed at or above ``rest_velocity`` for
        ``rest_exit_time`` (a break-away slip lasts tens of ms; 0: from the first such
        sample), and as at rest again at the first sample below it. That is for a hold (the
        reference standing still, the model at rest on it); otherwise motion is what the
        model asks for, and the piston counts as moving from the first sample (at the
        reversals of a sine the delay left the friction uncompensated: 0.89 and 0.60
        instead of 0.54 mm on the bench plant with the model's velocity alone, then with
        it and without the reference's condition).
        """
        p = self.config
        if abs(xdot) >= p.rest_velocity:
            self._fast_for += dt
            # (1 ns: the sum of dt, each rounded to the nanosecond, against the limit)
            self.moving = (self.moving or not r_held or abs(xm_dot) >= p.rest_velocity
                           or self._fast_for >= p.rest_exit_time - 1e-9)
        else:
            self._fast_for = 0.0
            self.moving = False

    def _integrate_at_rest(self, dt: float, moving: bool, xm_dot: float, e: float) -> None:
        """Extended: integral action on e while the model and the piston are at rest.

        It supplies what static friction needs beyond the Coulomb feed-forward
        (the Stribeck excess, an unmodelled offset) so that the piston breaks
        away from a small error instead of sticking at M kp |e| < F_static. It
        starts from zero at every new move (the model moving), so it never
        fights the adaptive feed-forward during motion, and is clamped to
        +-rest_integral_limit (anti-windup).
        """
        p = self.config
        if abs(xm_dot) >= p.rest_velocity:
            self.integral = 0.0
        elif moving:
            if p.rest_integral_release:
                # broke away: sliding friction is Coulomb, the integral's static excess would
                # carry the piston past the target (stick-slip hunting)
                self.integral = 0.0
        elif p.rest_integral_gain > 0.0:
            if e * self.integral < 0.0 and p.rest_integral_reset:
                # the piston crossed the target: a wound-up integral would push it
                # on and start a stick-slip hunt; restart from zero (Clegg-style reset)
                self.integral = 0.0
            lim = p.rest_integral_limit
            self.integral = min(max(self.integral + p.rest_integral_gain * e * dt, -lim), lim)

    def _adapt(self, dt: float, xdot: float, s1: float, s2: float, e: float, e1: float,
               xm_dot: float = 0.0, at_rest: bool = False) -> None:
        """Eq. 36 over dt with the regressor (s1, s2), and the extended variant's rules.
        ``at_rest``: the at-rest adaptation (``adapt_at_rest``), whose e1 is eta e alone;
        the dead zone on e1, sized for the measured velocity's noise, does not apply."""
        p = self.config
        if self.hold:  # the node's watchdog: a safety hold in every variant
            return
        extended = p.extended
        if extended:
            if abs(e) > p.adapt_error_max and (p.adapt_gate == 'always' or self.gate_armed
                                                or abs(xm_dot) < p.rest_velocity):
                return   # a step's transient, or a disturbance about a model at rest
            if p.freeze_adaptation or (abs(e1) < p.e1_dead_zone and not at_rest):
                return
        k = dt * e1 / p.mass
        self.fv_hat += p.gamma1 * xdot * k
        if p.symmetric:
            self.fcpos_hat += p.gamma2 * (s1 + s2) * k
        else:
            self.fcpos_hat += p.gamma2 * s1 * k
            self.fcneg_hat += p.gamma3 * s2 * k
        if extended and p.projection:
            self.fv_hat = min(max(self.fv_hat, p.fv_min), p.fv_max)
            self.fcpos_hat = min(max(self.fcpos_hat, p.fc_min), p.fc_max)
            self.fcneg_hat = min(max(self.fcneg_hat, p.fc_min), p.fc_max)
            self._project_dissipative()

    def _project_dissipative(self) -> None:
        """Extended (with projection): keep the Coulomb friction the estimates model dissipative.

        (F_cpos^ + F_cneg^)/2 is the friction that opposes motion in both directions;
        (F_cpos^ - F_cneg^)/2 is a constant offset (an unmodelled gravity load, section
        5.3). An oscillation about a model at rest (e' = -x') drives both estimates down
        through Eq. 36 (sat1 e1 and sat2 e1 ~ -|x'|), and a negative mean turns the
        feed-forward into a relay that pushes along the velocity and sustains the
        oscillation (benchmarks/command_gaps.py). The mean is projected onto
        >= fc_mean_min, in the metric of the Lyapunov function of Eq. 30 (a~' Gamma^-1 a~):
        the point of the half-plane nearest in that metric moves F_cpos^ by
        2 d gamma2 / (gamma2 + gamma3) and F_cneg^ by 2 d gamma3 / (gamma2 + gamma3) for a
        deficit d of the mean, so V does not grow (the projection's usual guarantee). With
        gamma2 = gamma3 (paper.yaml) both move by d and the offset is kept exactly; with
        one gain zero that estimate is not adapted and stays, the other carries it all. The
        symmetric model (the ablation of section 4) is left to fc_min: its one parameter
        has to carry the offset too, and roaming is what that ablation shows.
        """
        p = self.config
        if p.symmetric:
            return
        lo = p.fc_mean_min
        deficit = lo - 0.5 * (self.fcpos_hat + self.fcneg_hat)
        if deficit <= 0.0:
            return
        g2, g3 = p.gamma2, p.gamma3
        if g2 == g3:
            dp = dn = deficit
        else:
            dp = 2.0 * deficit * g2 / (g2 + g3)
            dn = 2.0 * deficit * g3 / (g2 + g3)
        hi = p.fc_max
        fcp, fcn = self.fcpos_hat + dp, self.fcneg_hat + dn
        if fcp > hi:
            fcp, fcn = hi, fcn + (fcp - hi)
        elif fcn > hi:
            fcp, fcn = fcp + (fcn - hi), hi
        self.fcpos_hat, self.fcneg_hat = fcp, fcn
