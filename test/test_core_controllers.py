"""The sliding-mode force law and the MRAC against the paper's equations."""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from pneumrac_ros.core import params as P
from pneumrac_ros.core.errors import NonFiniteInputError
from pneumrac_ros.core.linear import expm, zoh_discretize
from pneumrac_ros.core.mrac import MracController, ReferenceModel
from pneumrac_ros.core.plant import Plant, dynamics
from pneumrac_ros.core.smc import ForceController


def force_params(**over):
    p = P.defaults('force_controller')
    p.update(over)
    return p


def mrac_params(**over):
    p = P.defaults('mrac_controller')
    p.update(over)
    return p


def plant_params(**over):
    p = P.defaults('plant_sim')
    p.update(sensor_noise=False)
    p.update(over)
    return p


def test_expm_and_zoh_against_closed_forms():
    a = np.array([[0.0, 1.0], [-4.0, -1.0]])
    # expm of a diagonalisable matrix through its eigen-decomposition
    w, v = np.linalg.eig(a * 0.3)
    assert_allclose(expm(a * 0.3), (v @ np.diag(np.exp(w)) @ np.linalg.inv(v)).real, atol=1e-12)
    # first-order lag x' = -x + u: Phi = e^-dt, Gamma = 1 - e^-dt
    phi, gamma = zoh_discretize([[-1.0]], [1.0], 0.1)
    assert_allclose(phi[0], math.exp(-0.1), rtol=1e-12)
    assert_allclose(gamma[0], 1 - math.exp(-0.1), rtol=1e-12)


@pytest.mark.parametrize('state', [
    (0.0, 0.0, 400e3, 300e3, 30.0),     # piston still, force rising (u > 0 branch)
    (0.01, 0.15, 380e3, 420e3, -60.0),  # moving, force falling (u < 0 branch)
    (-0.02, -0.3, 300e3, 250e3, 10.0),
])
def test_equivalent_control_makes_ds_dt_zero(state):
    """Eq. 16 (with gamma) solves ds/dt = 0 of Eq. 15: check with the plant's own Eq. 7."""
    x, xdot, pa, pb, fd_dot = state
    gamma = 1.2
    fc = ForceController(force_params(polytropic_exponent=gamma))
    pp = plant_params(polytropic_exponent=gamma, dead_volume_a=fc.params['dead_volume_a'])
    u_pos = fc.equivalent_control(pa, pb, x, xdot, fd_dot, True)
    u_neg = fc.equivalent_control(pa, pb, x, xdot, fd_dot, False)
    u = u_pos if u_pos >= 0 else u_neg
    assert (u >= 0) == (u_pos >= 0)  # the branch agrees with the sign (Eq. 10)
    _, _, dpa, dpb = dynamics(0.0, (x, xdot, pa, pb), u, pp)
    f_act_dot = dpa * pp['area_a'] - dpb * pp['area_b']  # Eq. 6
    assert_allclose(f_act_dot, fd_dot, rtol=1e-9, atol=1e-6)
    # and a finite difference of Eq. 14 along the trajectory says the same
    h = 1e-7
    f0 = pa * pp['area_a'] - pb * pp['area_b']
    f1 = (pa + h * dpa) * pp['area_a'] - (pb + h * dpb) * pp['area_b']
    assert_allclose((f1 - f0) / h, fd_dot, rtol=1e-6, atol=1e-4)


def test_gamma_one_reduces_to_eq16_as_printed():
    fc = ForceController(force_params(polytropic_exponent=1.0))
    pa, pb, x, xdot, fdd = 400e3, 350e3, 0.0, 0.1, 50.0
    u = fc.equivalent_control(pa, pb, x, xdot, fdd, True)
    m = fc.model
    aa, ab = m.cylinder.area_a, m.cylinder.area_b
    va, vb = m.cylinder.va0 + aa * x, m.cylinder.vb0 - ab * x
    psi_a, psi_b = m.flow.psi(m.supply_pressure, pa), m.flow.psi(pb, m.atmospheric_pressure)
    eq16 = ((pa * aa ** 2 * vb + pb * ab ** 2 * va) * xdot + va * vb * fdd) / (
        m.rt * (aa * vb * psi_a + ab * va * psi_b))
    assert_allclose(u, eq16, rtol=1e-12)


def test_smc_law_and_saturation():
    fc = ForceController(force_params())
    p = fc.config
    out = fc.step(400e3, 400e3, 0.0, 0.0, fd=-20.0, fd_dot=0.0)
    f_act = 400e3 * (p.area_a - p.area_b) - p.atmospheric_pressure * (p.area_a - p.area_b)
    assert_allclose(out.f_act, f_act)
    # e_F > phi: full robustness term, u = u_eq - kappa (Eq. 17)
    assert out.e_f > p.phi
    assert_allclose(out.u, out.u_eq - p.kappa, rtol=1e-12)
    assert out.voltage < 5.0
    # inside the boundary layer the term is proportional: u = u_eq - kappa e_F / phi
    out = fc.step(400e3, 400e3, 0.0, 0.0, fd=10.0, fd_dot=0.0)
    assert abs(out.e_f) < p.phi
    assert_allclose(out.u, out.u_eq - p.kappa * out.e_f / p.phi, rtol=1e-12)
    # a huge demand saturates at the valve area and 0-10 V
    out = fc.step(200e3, 500e3, 0.0, 0.0, fd=500.0, fd_dot=1e5)
    assert out.u_sat == p.valve_max_area and out.voltage == 10.0
    with pytest.raises(NonFiniteInputError):
        fc.step(float('nan'), 400e3, 0.0, 0.0, 0.0, 0.0)


def test_smc_drives_force_error_into_boundary_layer_on_a_fixed_rod():
    p = P.defaults('plant_sim')
    p.update(sensor_noise=False, clamp_rod=True, clamp_position=0.0)
    plant = Plant(p)
    fc = ForceController(force_params())
    errs = []
    state = plant.measured
    for k in range(600):
        fd = 40.0 if k >= 100 else 0.0
        out = fc.step(state[4], state[5], state[1], state[2], fd, 0.0)
        errs.append(out.e_f)
        state = plant.advance(out.voltage)
    errs = np.abs(errs)
    assert errs[100] > 35.0              # the step in F_d
    assert np.all(errs[200:] < fc.config.phi)   # inside the boundary layer ...
    assert np.all(errs[300:] < 1.0)      # ... and settled well inside it


def test_reference_model_step_response_is_critically_damped():
    rm = ReferenceModel(40.0, 1.0)
    rm.reset(0.0)
    dt = 1e-3
    xs = []
    for _ in range(400):
        rm.advance(1.0, dt)
        xs.append(rm.xm)
    t = dt * np.arange(1, 401)
    assert_allclose(xs, 1 - (1 + 40 * t) * np.exp(-40 * t), atol=1e-12)
    t10 = t[np.argmax(np.array(xs) >= 0.1)]
    t90 = t[np.argmax(np.array(xs) >= 0.9)]
    assert 0.082 <= t90 - t10 <= 0.086  # the 84 ms of design.md


def _step(ctrl, x, xdot, r, n=1, dt=1e-3):
    out = None
    for _ in range(n):
        out = ctrl.step(dt, x, xdot, 0.0, r)
    return out


def test_desired_force_is_eq20():
    p = mrac_params(variant='paper', fv_hat0=10.0, fcpos_hat0=4.0, fcneg_hat0=5.0,
                    gamma1=0.0, gamma2=0.0, gamma3=0.0)
    c = MracController(p)
    out = c.step(0.0, -0.001, 0.05, 0.0, 0.0)  # first step: model at the measured x, at rest
    e, ed = 0.0, 0.0 - 0.05
    xm_ddot = 40.0 ** 2 * (0.0 - (-0.001))      # Eq. 19 pulls the model towards r
    expected = 1.05 * (xm_ddot + 200 * ed + 4000 * e) - 1.05 * 9.81 + 10.0 * 0.05 + 4.0
    assert_allclose(out.fd, expected, rtol=1e-12)
    assert_allclose(out.e1, ed + 30 * e)
    out = c.step(1e-3, 0.0, -0.05, 0.0, 0.0)
    assert_allclose(out.fd - (1.05 * (200 * (out.xm_dot + 0.05) + out.xm_ddot + 4000 * out.xm)
                              - 1.05 * 9.81), 10.0 * -0.05 - 5.0, atol=1e-6)


@pytest.mark.parametrize('xdot,x,which,sign', [
    (0.05, -0.001, 'fcpos_hat', +1),   # moving +, lagging (e1 > 0): more positive force
    (0.05, 0.001, 'fcpos_hat', -1),    # moving +, ahead (e1 < 0): less
    (-0.05, 0.001, 'fcneg_hat', +1),   # moving -, lagging (e1 < 0): sat2 = -1 -> F_cneg grows
    (-0.05, -0.001, 'fcneg_hat', -1),
])
def test_adaptation_moves_each_estimate_as_eq36_says(xdot, x, which, sign):
    c = MracController(mrac_params(variant='paper'))
    c.step(0.0, 0.0, 0.0, 0.0, 0.0)
    c.model.xm_dot = xdot  # the model moves with the piston: e' = 0, e1 = eta e
    before = {k: getattr(c, k) for k in ('fv_hat', 'fcpos_hat', 'fcneg_hat')}
    out = c.step(1e-3, x, xdot, 0.0, 0.0)
    after = {k: getattr(c, k) for k in before}
    e1 = out.e1
    assert math.copysign(1, e1) == math.copysign(1, -x)
    assert math.copysign(1, after[which] - before[which]) == sign
    other = 'fcneg_hat' if which == 'fcpos_hat' else 'fcpos_hat'
    assert after[other] == before[other]
    # viscous: d Fv^/dt = gamma1 xdot e1 / M
    assert_allclose(after['fv_hat'] - before['fv_hat'], 1e-3 * 1e4 * xdot * e1 / 1.05, rtol=1e-9)


def test_paper_variant_has_no_friction_or_adaptation_at_standstill():
    c = MracController(mrac_params(variant='paper', fcpos_hat0=4.0, fcneg_hat0=4.0))
    c.step(0.0, 0.0, 0.0, 0.0, 0.0)
    for _ in range(100):
        out = c.step(1e-3, -0.0005, 0.0, 0.0, 0.0)
    assert c.fcpos_hat == 4.0 and c.fcneg_hat == 4.0
    assert_allclose(out.fd, 1.05 * 4000 * 0.0005 - 1.05 * 9.81, rtol=1e-9)


def test_extended_at_rest_pushes_in_the_direction_of_the_error_and_integrates():
    c = MracController(mrac_params(fcpos_hat0=4.0, fcneg_hat0=3.0, adapt_at_rest=False))
    c.step(0.0, 0.0, 0.0, 0.0, 0.0)
    out = c.step(1e-3, -0.001, 0.0, 0.0, 0.0)       # stuck 1 mm below the target
    base = 1.05 * 4000 * 0.001 - 1.05 * 9.81
    assert out.fd > base + 3.9                        # + F_cpos^ (e beyond rest_error)
    first = out.fd
    out = _step(c, -0.001, 0.0, 0.0, n=100)
    assert out.fd > first + 5.0                       # integral action at rest
    assert c.fcpos_hat == 4.0                         # adapt_at_rest off: learnt in motion only
    c2 = MracController(mrac_params(fcpos_hat0=4.0, fcneg_hat0=3.0))
    c2.step(0.0, 0.0, 0.0, 0.0, 0.0)
    out = c2.step(1e-3, 0.001, 0.0, 0.0, 0.0)
    assert out.fd < -1.05 * 4000 * 0.001 - 1.05 * 9.81 - 2.9  # - F_cneg^


def test_projection_dead_zone_and_freeze():
    c = MracController(mrac_params(fc_max=6.0, gamma2=1e6, adapt_error_max=1.0))
    c.step(0.0, 0.0, 0.0, 0.0, 0.0)
    c.model.xm_dot = 0.05
    for _ in range(50):
        c.model.xm_dot = 0.05
        c.step(1e-3, -0.01, 0.05, 0.0, 0.0)
    assert c.fcpos_hat == 6.0
    c = MracController(mrac_params(e1_dead_zone=1.0))
    c.step(0.0, 0.0, 0.0, 0.0, 0.0)
    c.step(1e-3, -0.01, 0.05, 0.0, 0.0)
    assert c.fcpos_hat == 0.0 and c.fv_hat == 0.0
    c = MracController(mrac_params(freeze_adaptation=True))
    c.step(0.0, 0.0, 0.0, 0.0, 0.0)
    c.step(1e-3, -0.001, 0.05, 0.0, 0.0)
    assert c.fcpos_hat == 0.0
    c = MracController(mrac_params())
    c.hold = True
    c.step(0.0, 0.0, 0.0, 0.0, 0.0)
    c.step(1e-3, -0.001, 0.05, 0.0, 0.0)
    assert c.fcpos_hat == 0.0


def test_symmetric_variant_has_one_coulomb_parameter():
    c = MracController(mrac_params(variant='paper', coulomb_model='symmetric', fcpos_hat0=3.0))
    c.step(0.0, 0.0, 0.0, 0.0, 0.0)
    c.model.xm_dot = -0.05
    out = c.step(1e-3, 0.001, -0.05, 0.0, 0.0)
    assert out.fcpos_hat == out.fcneg_hat
    assert c.fcpos_hat > 3.0  # moving -, lagging: the single estimate grows


def test_mrac_dt_rules_and_non_finite_input():
    c = MracController(mrac_params())
    first = c.step(0.0, 0.0, 0.0, 0.0, 0.01)
    assert c.step(0.0, 0.0, 0.0, 0.0, 0.01) is first
    with pytest.raises(ValueError):
        c.step(-1e-3, 0.0, 0.0, 0.0, 0.0)
    snapshot = (c.model.xm, c.fcpos_hat, c.last)
    with pytest.raises(NonFiniteInputError):
        c.step(1e-3, float('inf'), 0.0, 0.0, 0.0)
    assert (c.model.xm, c.fcpos_hat, c.last) == snapshot
    c.fcpos_hat = 9.0
    c.reset_estimates()
    assert c.fcpos_hat == 0.0


# --- the limit cycle after a valve-command gap (benchmarks/command_gaps.py) -------------------

def test_oscillation_about_a_model_at_rest_drives_both_coulomb_estimates_down():
    """The mechanism: with the model at rest e' = -x', so Eq. 36 integrates
    sat1 e1 ~ -|x'| and sat2 e1 ~ +|x'|: both estimates fall, whichever way the
    piston swings. fc_mean_min (default 2 N) keeps their mean, the dissipative part, at
    or above it."""
    def swing(**over):
        c = MracController(mrac_params(fcpos_hat0=3.0, fcneg_hat0=3.0, gamma2=2000.0,
                                       gamma3=2000.0, **over))  # paper.yaml's gains
        c.step(0.0, 0.0, 0.0, 0.0, 0.0)
        for k in range(2000):  # a 1 mm peak-to-peak, 10 Hz oscillation about r = 0
            w = 2 * math.pi * 10.0
            x, xd = 0.0005 * math.sin(w * k * 1e-3), 0.0005 * w * math.cos(w * k * 1e-3)
            c.step(1e-3, x, xd, 0.0, 0.0)
        return c
    off = swing(fc_mean_min=-40.0)
    assert off.fcpos_hat < -10.0 and off.fcneg_hat < -10.0
    on = swing()
    assert 0.5 * (on.fcpos_hat + on.fcneg_hat) >= 2.0 - 1e-12
    assert on.fcpos_hat < 3.0 and on.fcneg_hat < 3.0


def test_mean_coulomb_projection_keeps_the_offset():
    def after_one_step(fcp, fcn, **over):
        c = MracController(mrac_params(fcpos_hat0=fcp, fcneg_hat0=fcn, gamma2=0.0, gamma3=0.0,
                                       **over))
        c.step(0.0, 0.0, 0.0, 0.0, 0.0)
        c.model.xm_dot = 0.05
        c.step(1e-3, -0.0005, 0.05, 0.0, 0.0)  # moving, adapting (gains 0: only projection acts)
        return c.fcpos_hat, c.fcneg_hat
    assert_allclose(after_one_step(-8.0, -40.0), (18.0, -14.0))          # mean 2 N, offset 32 N kept
    assert_allclose(after_one_step(-8.0, -40.0, fc_mean_min=0.0), (16.0, -16.0))
    assert_allclose(after_one_step(0.0, 0.0), (2.0, 2.0))        # the start: no friction learnt yet
    assert_allclose(after_one_step(-8.0, -40.0, fc_mean_min=1.0), (17.0, -15.0))
    assert after_one_step(-8.0, -40.0, fc_mean_min=-40.0) == (-8.0, -40.0)  # off
    assert after_one_step(-2.9, 11.2) == (-2.9, 11.2)    # the paper's payload estimates: untouched
    assert_allclose(after_one_step(39.0, -40.0, fc_max=39.0, fc_mean_min=0.5), (39.0, -38.0))
    c = MracController(mrac_params(coulomb_model='symmetric', fcpos_hat0=-5.0, gamma2=0.0))
    c.step(0.0, 0.0, 0.0, 0.0, 0.0)
    c.step(1e-3, -0.0005, 0.05, 0.0, 0.0)
    assert c.fcpos_hat == -5.0                         # the symmetric ablation is left to fc_min
    with pytest.raises(P.ParameterError):
        P.validate('mrac_controller', dict(P.defaults('mrac_controller'), fc_mean_min=50.0))


def test_the_mean_coulomb_floor_is_below_every_plants_friction():
    """The default floor may ask for no more Coulomb friction than a real cylinder has: not
    above either level of paper.yaml's plant, nor above the tolerance table's lowest."""
    from pneumrac_ros.experiments.tolerances import TOLERANCES
    floor = P.defaults('mrac_controller')['fc_mean_min']
    plant = P.load_params([P.config_path('paper.yaml')])['plant_sim']
    assert 0.0 < floor <= min(plant['coulomb_pos'], plant['coulomb_neg'])
    lowest = {t.name: t.lo for t in TOLERANCES if t.name in ('coulomb_pos', 'coulomb_neg')}
    assert len(lowest) == 2 and floor <= min(lowest.values())


def _gap_run(gap_start, gap_s, delay=0, duration=4.5, **mrac):
    from collections import deque
    from pneumrac_ros import contract as C
    from pneumrac_ros.core import runner
    values, _ = P.scenario_params('step_60mm')
    values['mrac_controller'].update(mrac)
    queue, held = deque([5.0] * delay), [5.0]

    def hook(loop, k, t, voltage):
        queue.append(voltage)
        v = queue.popleft()
        if gap_start - 1e-9 <= t < gap_start + gap_s - 1e-9:
            return held[0]
        held[0] = v
        return v
    a = runner.run(values, duration=duration, topics=(C.STATE, C.MRAC_STATE), valve_hook=hook)
    w = slice(int(round((duration - 0.5) * 1000)), None)  # the last 0.5 s: at rest after a step
    return (float(np.mean(np.abs(a[C.MRAC_STATE][w, 4]))) * 1e3,
            float(np.ptp(a[C.STATE][w, 1])) * 1e3)


def test_command_gap_no_longer_leaves_a_limit_cycle():
    # 30 ms of held valve command 50 ms into the 2.5 s step (kv = 200, paper.yaml)
    err, ptp = _gap_run(2.55, 0.030, fc_mean_min=-40.0)
    assert err > 1.0 and ptp > 3.0                     # without the remedy: a ~5 mm limit cycle
    err, ptp = _gap_run(2.55, 0.030)
    assert err < 0.1 and ptp < 0.2                     # with it: no limit cycle in that hold
    # (the at-rest integral, released at each break-away, may take that hold to settle:
    # 0.06 mm there, one slip of 0.14 mm) and sub-0.05 mm rest by the next one
    err, ptp = _gap_run(2.55, 0.030, duration=6.5)
    assert err < 0.05 and ptp < 0.2


def test_command_gap_with_hardware_delay_recovers():
    # hardware.yaml's kv = 100 with 2 ms of sample-to-command delay, a 10 ms gap at 0.62 s:
    # a limit cycle without the dissipative projection (with rest_exit_time or without)
    for exit_s in (0.005, 0.0):
        err, ptp = _gap_run(0.62, 0.010, delay=2, duration=2.5, kv=100.0, fc_mean_min=-40.0,
                            rest_exit_time=exit_s)
        assert ptp > 3.0, exit_s
        err, ptp = _gap_run(0.62, 0.010, delay=2, duration=2.5, kv=100.0, rest_exit_time=exit_s)
        assert err < 0.05 and ptp < 0.2, exit_s


def test_runner_valve_hook_identity_is_the_default_path():
    from pneumrac_ros.core import runner
    values, _ = P.scenario_params('step_60mm')
    plain = runner.run(values, duration=0.3)
    hooked = runner.run(values, duration=0.3, valve_hook=lambda loop, k, t, v: v)
    assert plain.keys() == hooked.keys()
    for topic in plain:
        assert np.array_equal(plain[topic], hooked[topic])


# --- take-over: the controller starts from the axis as it is (design.md 7.2) ------------------

def test_take_over_first_command_holds_the_axis_where_it_is():
    """Started against an axis at rest 25 mm from the reference: e = 0, no model
    acceleration, no friction push: the first desired force is the one that holds the
    axis against gravity (with rest_friction_offset, and the load the estimates have
    learnt: their common offset (F_cpos^ - F_cneg^)/2), and the learnt estimates are kept."""
    for offset, load in ((False, 0.0), (True, 0.5 * (5.5 - 2.5))):
        c = MracController(mrac_params(fcpos_hat0=4.0, fcneg_hat0=3.0, rest_friction_offset=offset))
        c.fcpos_hat, c.fcneg_hat = 5.5, 2.5            # learnt before
        c.take_over()
        out = c.step(0.0, -0.025, 0.0, 0.0, 0.0)
        assert out.e == 0.0 and out.e_dot == 0.0 and out.xm == -0.025 and out.xm_ddot == 0.0
        assert_allclose(out.fd, -1.05 * 9.81 + load, atol=1e-12)
        assert (c.fcpos_hat, c.fcneg_hat) == (5.5, 2.5)
        c.reset()
        assert (c.fcpos_hat, c.fcneg_hat) == (4.0, 3.0)


def test_take_over_closes_a_large_gap_within_the_velocity_and_acceleration_limits():
    """The gap is closed by a Tracker on r: the model reaches r, its speed stays at the
    take-over limit (the 2nd-order model lags the tracker, never outruns it)."""
    p = mrac_params(takeover_velocity=0.05, takeover_acceleration=0.5)
    c = MracController(p)
    dt, xs, vs = 1e-3, [], []
    for k in range(2500):
        out = c.step(dt if k else 0.0, -0.030, 0.0, 0.0, 0.030)   # the axis stays put
        xs.append(out.xm)
        vs.append(out.xm_dot)
    assert xs[0] == -0.030
    assert max(vs) <= 0.05 * 1.001 and min(vs) >= -1e-9
    assert abs(xs[-1] - 0.030) < 1e-6 and c.tracker is None
    # the move takes 0.06/0.05 + 0.05/0.5 = 1.3 s; the model settles 0.1-0.2 s later
    assert abs(xs[1300] - 0.030) > 1e-5 and abs(xs[1600] - 0.030) < 2e-5


def test_tracker_catches_a_moving_reference_and_approaches_a_step():
    """The take-over's Tracker: on a static target it is the time-optimal trapezoid (it
    arrives, never passes); a 1 Hz, 30 mm sine (up to 0.19 m/s, faster than the 0.05 m/s
    limit) is caught, the limit applying to the speed relative to it; a step of the target
    while it closes in is approached at the limits, never jumped to."""
    from pneumrac_ros.core.takeover import Tracker
    dt = 1e-3
    tr = Tracker(-0.03, 0.05, 0.5)
    ps = [tr.step(0.03, dt) for _ in range(2000)]
    assert tr.done and ps[-1] == 0.03 and max(ps) <= 0.03 + 1e-12 and ps[-2] > 0.03 - 1e-5
    assert 1.28 < next(k for k, p in enumerate(ps) if p > 0.03 - 1e-5) * dt < 1.36
    tr = Tracker(0.02, 0.05, 0.5)                # 20 mm off a sine that starts at 0
    r = [0.03 * math.sin(2 * math.pi * k * dt) for k in range(5000)]
    ps = [tr.step(rk, dt) for rk in r]
    k_done = next(k for k, p in enumerate(ps) if p == r[k])
    rel = np.diff(np.array(ps[:k_done]) - np.array(r[:k_done])) / dt
    assert tr.done and 100 < k_done < 3000
    assert np.abs(rel[1:]).max() < 0.05 + 0.5 * dt + 1e-3   # (a sampled rate estimate)
    tr = Tracker(-0.03, 0.05, 0.5)
    ps = [tr.step(0.03 if k < 400 else -0.03, dt) for k in range(3000)]
    assert np.abs(np.diff(ps)).max() <= 0.05 * dt * 1.0001 and min(ps) >= -0.03 - 1e-9
    assert tr.done and ps[-1] == -0.03


def test_move_is_the_time_optimal_trapezoid():
    from pneumrac_ros.core.reference import Move
    m = Move(-0.03, 0.03, 0.05, 0.5)
    assert_allclose(m.duration, 0.06 / 0.05 + 0.05 / 0.5, rtol=1e-12)
    taus = np.linspace(0.0, m.duration, 2001)
    pv = np.array([m(t) for t in taus])
    assert pv[0, 0] == -0.03 and abs(pv[-1, 0] - 0.03) < 1e-12 and pv[-1, 1] == 0.0
    assert pv[:, 1].max() <= 0.05 + 1e-12 and pv[:, 1].min() >= 0.0
    acc = np.diff(pv[:, 1]) / np.diff(taus)
    assert np.abs(acc).max() <= 0.5 * (1 + 1e-6)
    # position is the integral of the velocity
    assert_allclose(np.trapezoid(pv[:, 1], taus), 0.06, rtol=1e-5)
    short = Move(0.0, -0.001, 0.05, 0.5)             # too short to reach v_max: a triangle
    assert_allclose(short.duration, 2 * math.sqrt(0.001 / 0.5), rtol=1e-12)
    assert short(short.duration / 2)[1] == pytest.approx(-math.sqrt(0.001 * 0.5))


def test_reference_takes_over_from_the_measured_position():
    from pneumrac_ros.core import params as P
    from pneumrac_ros.core.reference import Reference
    p = dict(P.defaults('reference_generator'), waveform='square', amplitude=0.03, frequency=0.25,
             start_time=0.5)
    ref = Reference(p)
    ref.start(7.0, 0.010)                        # first sample at device time 7 s, axis at +10 mm
    assert ref(7.0) == (0.010, 0.0)              # no step: it starts where the axis is
    d = ref.approach.duration
    assert_allclose(d, 0.04 / 0.05 + 0.05 / 0.5, rtol=1e-12)
    assert ref(7.0 + d)[0] == pytest.approx(-0.03)         # the scenario's first level ...
    assert ref(7.0 + d + 0.49)[0] == pytest.approx(-0.03)  # ... and its own clock from there
    assert ref(7.0 + d + 0.51)[0] == pytest.approx(0.03)
    assert ref.elapsed(9.0) == pytest.approx(2.0)
    ref.start(0.0, -0.0302)                      # within approach_tolerance: no move at all
    assert ref.approach is None and ref(0.6)[0] == 0.03


def test_regressor_is_eq3_and_eq4_in_motion_and_the_error_direction_at_rest():
    """H's friction columns: sat1 (Eq. 3) and sat2 (Eq. 4) of the velocity; in the extended
    variant at rest (|x'| < rest_velocity) the smooth sign of e, width rest_error."""
    paper = MracController(mrac_params(variant='paper'))
    assert paper.regressor(0.1, 0.0) == (1.0, 0.0)
    assert paper.regressor(-0.1, 0.0) == (0.0, -1.0)
    assert paper.regressor(0.0, 0.001) == (0.0, 0.0)       # at rest the paper's law has none
    ext = MracController(mrac_params(rest_friction_offset=False, rest_error=5e-4))
    assert ext.regressor(0.0, 0.001) == (1.0, 0.0)
    assert ext.regressor(0.005, -0.00025) == (0.0, -0.5)
    assert ext.regressor(0.0, 0.0) == (0.0, 0.0)           # one-sided: nothing at e = 0
    assert ext.regressor(0.05, -0.001) == (1.0, 0.0)       # moving: the velocity decides
    # rest_friction_offset: between the force that starts a move each way
    both = MracController(mrac_params())                   # the default: rest_error 2e-4
    assert both.regressor(0.0, 0.001) == (1.0, 0.0)        # beyond rest_error: F_cpos^
    assert both.regressor(0.005, -0.00025) == (0.0, -1.0)  # and -F_cneg^ the other way
    assert both.regressor(0.0, 0.0) == (0.5, -0.5)         # at e = 0 the estimates' offset
    assert both.regressor(0.005, 0.0001) == (0.75, -0.25)
    assert both.regressor(0.05, -0.001) == (1.0, 0.0)
    # and Eq. 2, F_f = F_v x' + F_cpos sat1 + F_cneg sat2, is what Eq. 20 adds
    c = MracController(mrac_params(variant='paper', fv_hat0=10.0, fcpos_hat0=4.0, fcneg_hat0=5.0,
                                   gamma1=0.0, gamma2=0.0, gamma3=0.0))
    c.step(0.0, 0.0, 0.0, 0.0, 0.0)
    a = c.step(1e-3, 0.0, -0.1, 0.0, 0.0)
    b = MracController(mrac_params(variant='paper', gamma1=0.0, gamma2=0.0, gamma3=0.0))
    b.step(0.0, 0.0, 0.0, 0.0, 0.0)
    assert a.fd - b.step(1e-3, 0.0, -0.1, 0.0, 0.0).fd == pytest.approx(10.0 * -0.1 - 5.0)


def held_at_rest(e0, **over):
    """A controller in a hold: model at rest on r = 0, the piston at rest e0 (m) from it."""
    c = MracController(mrac_params(fcpos_hat0=4.0, fcneg_hat0=3.0, gamma2=2000.0, gamma3=1000.0,
                                   **over))
    c.step(0.0, 0.0, 0.0, 0.0, 0.0)
    c.step(1e-3, -e0, 0.0, 0.0, 0.0)
    return c


def test_adapt_at_rest_learns_the_coulomb_estimates_from_eta_e_in_a_hold():
    """In a hold, at rest: Eq. 36 with the at-rest regressor and eta e in place of e1 (e' is
    velocity noise there); F_v^ does not move; the velocity noise changes nothing, and a
    small error is learnt even where |e1| would be inside the dead zone."""
    e0 = 5e-5                              # s = e/rest_error = 0.25: regressor (0.625, -0.375)
    c = held_at_rest(e0)
    before = (c.fv_hat, c.fcpos_hat, c.fcneg_hat)
    out = c.step(1e-3, -e0, 0.003, 0.0, 0.0)           # +3 mm/s of noise, below rest_velocity
    k = 1e-3 * 30.0 * e0 / 1.05                        # dt eta e / M
    assert 30.0 * e0 < 4e-3                            # eta e alone is inside e1_dead_zone
    assert c.fv_hat == before[0]
    assert_allclose(c.fcpos_hat - before[1], 2000.0 * 0.625 * k, rtol=1e-9)
    assert_allclose(c.fcneg_hat - before[2], 1000.0 * -0.375 * k, rtol=1e-9)
    assert out.e == pytest.approx(e0)
    other = held_at_rest(e0)
    other.step(1e-3, -e0, -0.003, 0.0, 0.0)            # the noise the other way: the same
    assert (other.fcpos_hat, other.fcneg_hat) == (c.fcpos_hat, c.fcneg_hat)
    # the offset grows (the piston needs more force towards +), the mean only by (s1 + s2)/2
    assert (c.fcpos_hat - c.fcneg_hat) > (before[1] - before[2])


def test_adapt_at_rest_is_for_holds_only_and_switchable():
    """Not at rest on a moving reference (a sine's reversal), not with the option off, and
    not beyond adapt_error_max."""
    off = held_at_rest(1e-4, adapt_at_rest=False)
    est = (off.fv_hat, off.fcpos_hat, off.fcneg_hat)
    off.step(1e-3, -1e-4, 0.0, 0.0, 0.0)
    assert (off.fv_hat, off.fcpos_hat, off.fcneg_hat) == est
    moving_r = held_at_rest(1e-4)
    est = (moving_r.fv_hat, moving_r.fcpos_hat, moving_r.fcneg_hat)
    moving_r.step(1e-3, -1e-4, 0.0, 0.0, 1e-6)         # r moves on: not a hold
    assert (moving_r.fv_hat, moving_r.fcpos_hat, moving_r.fcneg_hat) == est
    far = held_at_rest(3e-3)                           # |e| > adapt_error_max (2 mm)
    est = (far.fcpos_hat, far.fcneg_hat)
    far.step(1e-3, -3e-3, 0.0, 0.0, 0.0)
    assert (far.fcpos_hat, far.fcneg_hat) == est


def test_typed_parameters_are_checked_once_and_swapped_whole():
    from dataclasses import FrozenInstanceError
    c = MracController(mrac_params())
    assert c.config.extended and not c.config.symmetric
    assert c.config.weight == pytest.approx(1.05 * 9.81)
    with pytest.raises(FrozenInstanceError):
        c.config.kp = 1.0
    before = c.config
    with pytest.raises(P.ParameterError, match='kp'):
        c.set_params({'kp': -1.0})
    assert c.config is before and c.params['kp'] == 4000.0   # a refused change changes nothing
    c.set_params({'variant': 'paper', 'kp': 8000, 'watchdog_s': 0.2})  # node-only keys pass
    assert not c.config.extended and c.config.kp == 8000.0 and isinstance(c.config.kp, float)
    with pytest.raises(P.ParameterError, match='variant'):
        MracController(mrac_params(variant='fancy'))


# --- robustness on plants that differ from the model (issue 10) --------------------------------

def _moving(c, e, steps=20, xdot=0.05, r=0.0):
    """Steps with the model moving at xdot and the piston e behind it (so e1 = eta e)."""
    for _ in range(steps):
        c.model.xm_dot = xdot
        out = c.step(1e-3, c.model.xm - e, xdot, 0.0, r)
    return out


def test_adapt_gate_step_learns_a_large_error_on_a_smooth_reference():
    """A 4 mm error on a reference without a jump is friction to learn ('step'); 'always'
    holds the adaptation as long as |e| > adapt_error_max."""
    for gate, learns in (('step', True), ('always', False)):
        c = MracController(mrac_params(adapt_gate=gate, gamma2=2000.0, gamma3=2000.0))
        c.step(0.0, 0.0, 0.0, 0.0, 0.0)
        _moving(c, 0.004)
        assert (c.fcpos_hat > 0.0) == learns, gate


def test_adapt_gate_step_holds_from_a_jump_until_model_and_piston_arrive():
    # (adapt_at_rest off: its learning at rest, and then the fc_mean_min floor, would
    # move fcpos_hat in the steps at rest below)
    c = MracController(mrac_params(gamma2=2000.0, gamma3=2000.0, adapt_at_rest=False))
    c.step(0.0, 0.0, 0.0, 0.0, 0.0)
    c.step(1e-3, 0.0, 0.0, 0.0, 0.06)              # a 60 mm step of r
    assert c.gate_armed
    _moving(c, 0.004, r=0.06)                       # the valve's lag: not learnt
    assert c.fcpos_hat == 0.0
    c.model.xm, c.model.xm_dot = 0.0599, 0.0        # the model has arrived, at rest
    c.step(1e-3, 0.0598, 0.0, 0.0, 0.06)
    assert not c.gate_armed
    c.model.xm_dot = 0.0                             # about a model at rest: a disturbance
    out = c.step(1e-3, c.model.xm - 0.004, 0.05, 0.0, 0.06)
    assert abs(out.e) > 0.002 and c.fcpos_hat == 0.0


def test_the_at_rest_integral_is_released_when_the_piston_breaks_away():
    for release, left in ((True, 0.0), (False, None)):
        c = MracController(mrac_params(rest_integral_release=release))
        c.step(0.0, 0.0, 0.0, 0.0, 0.0)
        for _ in range(200):                        # stuck 0.2 mm short: the integral grows
            c.step(1e-3, -0.0002, 0.0, 0.0, 0.0)
        wound = c.integral
        assert wound > 3.0
        for k in range(4):                          # broke away (model at rest): fast for
            c.step(1e-3, -0.00019 + 1e-5 * k, 0.02, 0.0, 0.0)   # rest_exit_time, 5 ms
        wound = c.integral
        c.step(1e-3, -0.00015, 0.02, 0.0, 0.0)
        assert c.integral == (wound if left is None else left)


def test_a_velocity_noise_crossing_is_not_a_break_away():
    """In a hold, |x'| at or above rest_velocity for less than rest_exit_time (5 ms) leaves
    the at-rest rules on: the integral is kept and the friction direction still comes from
    e; from the 5th sample the piston counts as moving, and below rest_velocity at rest
    again at once. rest_exit_time 0 is the rule without it (the first such sample is a
    break-away), as is any crossing while the reference moves."""
    def stuck(**over):
        c = MracController(mrac_params(fcpos_hat0=4.0, fcneg_hat0=5.0, gamma1=0.0, gamma2=0.0,
                                       gamma3=0.0, rest_friction_offset=False, rest_error=5e-4,
                                       **over))
        c.step(0.0, 0.0, 0.0, 0.0, 0.0)
        for _ in range(200):                        # stuck 0.2 mm short: the integral grows
            c.step(1e-3, -0.0002, 0.0, 0.0, 0.0)
        return c
    c = stuck()
    at_rest = c.step(1e-3, -0.0002, 0.0, 0.0, 0.0).fd
    wound = c.integral
    for _ in range(4):                              # 4 ms of noise at -15 mm/s: not motion
        out = c.step(1e-3, -0.0002, -0.015, 0.0, 0.0)
        assert not c.moving and c.integral > wound
        wound = c.integral
    # the friction term is still +F_cpos^ sat(e / rest_error) (e > 0), not -F_cneg^
    assert c.regressor(-0.015, 2e-4, c.moving) == (0.4, 0.0)
    assert out.fd > at_rest - 1.05 * 200.0 * 0.015 - 0.1
    c.step(1e-3, -0.0002, -0.015, 0.0, 0.0)         # the 5th: moving, released
    assert c.moving and c.integral == 0.0
    c.step(1e-3, -0.0002, 0.0, 0.0, 0.0)
    assert not c.moving
    # without the rule the first crossing is a break-away
    c = stuck(rest_exit_time=0.0)
    c.step(1e-3, -0.0002, -0.015, 0.0, 0.0)
    assert c.moving and c.integral == 0.0
    # outside a hold (the reference moving, as at a sine's reversal) too
    c = stuck()
    c.step(1e-3, -0.0002, -0.015, 0.0, 1e-6)
    assert c.moving


def test_fd_dot_without_the_measured_acceleration():
    def fd_dot(flag, xddot):
        c = MracController(mrac_params(fd_dot_acceleration=flag, fv_hat0=20.0))
        c.step(0.0, 0.0, 0.0, 0.0, 0.0)
        return c.step(1e-3, 0.0, 0.0, xddot, 0.01).fd_dot
    assert fd_dot(False, 0.0) == fd_dot(False, 5.0)
    assert fd_dot(True, 5.0) == pytest.approx(fd_dot(True, 0.0) - (1.05 * 200.0 - 20.0) * 5.0)
    assert fd_dot(True, 0.0) == fd_dot(False, 0.0)


def test_the_model_regressor_takes_the_friction_terms_from_the_models_velocity():
    """friction_regressor 'model' (desired compensation): while the model moves on a
    moving reference, the Coulomb direction and the viscous term of Eq. 20 come from xm',
    not from the measured x' (here of the opposite sign, as just after a reversal with the
    loop's lag), and Eq. 36 learns F_v^ along xm'; in a hold (a step's transient and
    approach included) the law is the measured one's."""
    def ramp(reg, xdot, **over):
        values = dict(friction_regressor=reg, fv_hat0=20.0, fcpos_hat0=4.0, fcneg_hat0=5.0,
                      gamma1=0.0, gamma2=0.0, gamma3=0.0)
        c = MracController(mrac_params(**dict(values, **over)))
        c.step(0.0, 0.0, 0.0, 0.0, 0.0)
        for k in range(1, 51):
            out = c.step(1e-3, 0.0, xdot, 0.0, 1e-4 * k)      # r runs at 0.1 m/s
        return c, out
    _, model = ramp('model', -0.05)
    _, measured = ramp('measured', -0.05)
    assert model.xm_dot > 0.01 and (model.e, model.e_dot) == (measured.e, measured.e_dot)
    # +F_cpos^ + F_v^ xm' against -F_cneg^ + F_v^ x'
    assert model.fd - measured.fd == pytest.approx(20.0 * (model.xm_dot + 0.05) + 4.0 + 5.0)

    def hold(reg, xdot):
        c = MracController(mrac_params(friction_regressor=reg, fv_hat0=20.0, fcpos_hat0=4.0,
                                       fcneg_hat0=5.0, gamma1=0.0, gamma2=0.0, gamma3=0.0))
        c.step(0.0, 0.0, 0.0, 0.0, 0.0)
        for _ in range(20):
            c.step(1e-3, -1e-4, 0.0, 0.0, 0.0)
        return c.step(1e-3, -1e-4, xdot, 0.0, 0.0).fd
    # in a hold the two are one law: the measured velocity (at rest, F_v^ x' and M kv e')
    for xdot in (0.004, -0.004, 0.03):
        assert hold('model', xdot) == hold('measured', xdot)
    assert hold('model', 0.004) - hold('model', -0.004) == pytest.approx((20.0 - 1.05 * 200.0)
                                                                          * 0.008)

    c, _ = ramp('model', -0.05, gamma1=1.0e4)
    before = c.fv_hat
    out = c.step(1e-3, 0.0, -0.05, 0.0, 51e-4)
    assert c.fv_hat - before == pytest.approx(1.0e4 * out.xm_dot * 1e-3 * out.e1 / 1.05)
    assert c.fv_hat - before > 0.0          # x' < 0 would have taken it the other way


def test_rest_error_filter_low_passes_the_at_rest_friction_direction():
    """rest_error_filter tau: the at-rest friction direction s = sat(e_f / rest_error) takes
    e through a first-order low-pass, e_f(k) = e_f(k-1) + (e - e_f(k-1)) dt / tau; the
    rest of the law still sees e itself (M kp e)."""
    def held(tau):
        c = MracController(mrac_params(rest_error_filter=tau, fcpos_hat0=4.0, fcneg_hat0=5.0,
                                       gamma1=0.0, gamma2=0.0, gamma3=0.0,
                                       rest_integral_gain=0.0))
        c.step(0.0, 0.0, 0.0, 0.0, 0.0)
        return c, [c.step(1e-3, -3e-4, 0.0, 0.0, 0.0).fd for _ in range(40)]
    _, plain = held(0.0)
    c, filtered = held(0.005)
    ef = 0.0
    for k, (fd_plain, fd_filtered) in enumerate(zip(plain, filtered)):
        ef += (3e-4 - ef) * 0.2
        s = min(1.0, ef / 2e-4)
        friction = 4.0 * 0.5 * (1.0 + s) - 5.0 * 0.5 * (1.0 - s)
        # without the filter the direction is at +F_cpos^ (e = 0.3 mm > rest_error) at once
        assert fd_filtered - fd_plain == pytest.approx(friction - 4.0, abs=1e-9), k
    assert filtered[0] < plain[0] - 3.0 and filtered[-1] == pytest.approx(plain[-1])
    assert c.e_filtered == pytest.approx(3e-4 * (1.0 - 0.8 ** 40))


def test_rest_dither_only_in_a_hold_from_zero_and_not_in_fd_dot():
    """rest_dither_amplitude A at rest_dither_frequency f: fd gains A sin(2 pi f t), t from
    the start of the hold (the reference standing still, the model at rest), nothing while
    the reference moves, and again from zero at the next hold; fd_dot does not carry it,
    and nothing else of the law changes."""
    def run(amplitude):
        c = MracController(mrac_params(rest_dither_amplitude=amplitude,
                                       rest_dither_frequency=100.0, gamma1=0.0, gamma2=0.0,
                                       gamma3=0.0))
        out = [c.step(0.0, 0.0, 0.0, 0.0, 0.0)]
        refs = [0.0] * 8 + [1e-5 * k for k in range(1, 6)] + [5e-5] * 8
        out += [c.step(1e-3, 0.0, 0.0, 0.0, r) for r in refs]
        return out
    plain, dithered = run(0.0), run(3.0)
    added = [d.fd - p.fd for p, d in zip(plain, dithered)]
    assert all(d.fd_dot == p.fd_dot and d.e == p.e for p, d in zip(plain, dithered))
    expected = [0.0] + [3.0 * math.sin(2.0 * math.pi * 100.0 * 1e-3 * k) for k in range(1, 9)]
    assert added[:9] == pytest.approx(expected, abs=1e-12)
    assert added[9:14] == [0.0] * 5           # the reference moving: no dither
    # the model still moves after the reference stops: the dither waits for it to rest
    rest = [k for k in range(14, 22) if abs(dithered[k].xm_dot) < 0.01]
    assert rest and added[rest[0]] == pytest.approx(3.0 * math.sin(2.0 * math.pi * 0.1))


def test_stiction_overlay_turns_the_hold_rules_on_over_the_hardware_file():
    """config/stiction.yaml, after config/hardware.yaml, sets the dither and the filter and
    nothing else; config/hardware.yaml alone leaves them off and uses the desired
    compensation."""
    base = [P.config_path('paper.yaml'), P.scenario_path('step_60mm'), P.config_path('hardware.yaml')]
    hw_all = P.load_params(base)
    hw = hw_all['mrac_controller']
    st = P.load_params(base + [P.config_path('stiction.yaml')])
    assert (hw['friction_regressor'], hw['rest_dither_amplitude'], hw['rest_error_filter']) == \
        ('model', 0.0, 0.0)
    changed = {k for k, v in st['mrac_controller'].items() if hw[k] != v}
    assert changed == {'rest_dither_amplitude', 'rest_error_filter'}
    assert st['mrac_controller']['rest_dither_amplitude'] > 0.0
    MracController(st['mrac_controller'])          # accepted by the law
    assert all(st[n] == hw_all[n] for n in st if n != 'mrac_controller')


def test_dissipative_projection_is_gamma_weighted():
    """The nearest point of the half-plane mean >= fc_mean_min in the metric of Eq. 30: with
    gamma2 = 3 gamma3 F_cpos^ moves three times as far; the mean lands on the bound."""
    c = MracController(mrac_params(gamma1=0.0, gamma2=3.0, gamma3=1.0, fcpos_hat0=-8.0,
                                   fcneg_hat0=-40.0))
    c.fcpos_hat, c.fcneg_hat = -8.0, -40.0
    c._project_dissipative()
    assert_allclose(0.5 * (c.fcpos_hat + c.fcneg_hat), 2.0, atol=1e-12)   # the default floor
    assert_allclose((c.fcpos_hat + 8.0) / (c.fcneg_hat + 40.0), 3.0)
    c = MracController(mrac_params(gamma2=2000.0, gamma3=2000.0))
    c.fcpos_hat, c.fcneg_hat = -8.0, -40.0
    c._project_dissipative()
    assert (c.fcpos_hat, c.fcneg_hat) == (18.0, -14.0)   # equal gains: the offset kept exactly


def test_a_take_over_arms_the_step_gate_until_the_model_rests_on_r():
    """Taking over 20 mm from the reference: the tracker's move is a transient of the loop
    (the force loop and the valve start from wherever they are), not friction to learn."""
    c = MracController(mrac_params(gamma2=2000.0, gamma3=2000.0))
    c.step(0.0, -0.02, 0.0, 0.0, 0.0)
    assert c.gate_armed and c.tracker is not None
    _moving(c, 0.004)
    assert c.fcpos_hat == 0.0
    d = MracController(mrac_params())
    d.step(0.0, 0.0, 0.0, 0.0, 0.0)                  # on r, at rest: nothing to wait for
    assert not d.gate_armed
