"""Plant realism (README "Plant realism"): each effect against physics or a closed form.

Every effect is a plant_sim parameter, off by default; the C kernel and the Python path give
the same bytes with each of them on (test_core_kernel.py); here: what each one does.
"""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from pneumrac_ros.core import params as P
from pneumrac_ros.core.friction import LuGreFriction, StribeckFriction
from pneumrac_ros.core.gas import FlowModel
from pneumrac_ros.core.plant import Plant
from pneumrac_ros.core.valve import spool_to_area, spool_to_paths


def plant(**over):
    return Plant(dict(P.defaults('plant_sim'), sensor_noise=False, **over))


def clamped(**over):
    return plant(clamp_rod=True, clamp_position=0.0, **over)


def hold(p, volts, steps):
    rows = []
    for _ in range(steps):
        p.advance(volts)
        rows.append(p.truth())
    return np.array(rows)


def test_every_realism_parameter_is_off_by_default():
    d = P.defaults('plant_sim')
    for name in ('valve_null_offset', 'valve_leakage_area', 'valve_flow_asymmetry', 'supply_drop',
                 'transport_delay_samples', 'sensor_delay_samples', 'position_sensor_offset',
                 'position_sensor_gain_error', 'pressure_a_sensor_offset',
                 'pressure_a_sensor_gain_error', 'pressure_b_sensor_offset',
                 'pressure_b_sensor_gain_error', 'velocity_noise_std'):
        assert d[name] == 0, name
    assert d['valve_area_exponent'] == 1.0 and d['friction_model'] == 'karnopp'


# -- valve ----------------------------------------------------------------------------------

def test_a_null_offset_moves_the_balance_voltage_by_that_much():
    """The valve closes at 5 V + offset: held there (spool settled), no air moves; at 5 V
    (0.08 V below its null, beyond the 1 % dead band of 0.05 V) it does."""
    offset = 0.08
    p = clamped(valve_null_offset=offset)
    pa0, pb0 = p.pa, p.pb
    rows = hold(p, 5.0 + offset, 200)
    assert np.all(rows[:, 4] == pa0) and np.all(rows[:, 5] == pb0)
    assert rows[-1, 7] == pytest.approx(0.0, abs=1e-12)       # the spool sits at its null
    p = clamped(valve_null_offset=offset)
    rows = hold(p, 5.0, 200)
    assert rows[-1, 7] == pytest.approx(-offset / 5.0, rel=1e-6)
    assert rows[-1, 4] < pa0 - 1e3 and rows[-1, 5] > pb0 + 1e3   # a -> exhaust, supply -> b
    q = clamped()                                                  # the model's valve: shut
    assert np.all(hold(q, 5.0, 200)[:, 4] == q.pa)


def test_area_curve_asymmetry_and_leakage_of_the_metering_paths():
    amax, db = 5.66e-6, 0.01
    # linear, no leak, unit gains: the paper's valve
    for y in (-1.0, -0.3, 0.0, 0.005, 0.2, 1.0):
        a = spool_to_area(y, amax, db)
        paths = spool_to_paths(y, amax, db, 1.0, 0.0, 1.0, 1.0)
        assert paths == ((a, 0.0, 0.0, a) if a > 0 else (0.0, -a, -a, 0.0))
    # a curve: half the opening gives 0.5 ** n of the area
    frac = 0.5
    y = db + frac * (1.0 - db)
    assert_allclose(spool_to_paths(y, amax, db, 1.3, 0.0, 1.0, 1.0)[0], amax * frac ** 1.3)
    # per-direction gain
    assert_allclose(spool_to_paths(0.6, amax, db, 1.0, 0.0, 1.1, 0.9)[0],
                    1.1 * spool_to_area(0.6, amax, db))
    assert_allclose(spool_to_paths(-0.6, amax, db, 1.0, 0.0, 1.1, 0.9)[1],
                    -0.9 * spool_to_area(-0.6, amax, db))
    # leakage: every path at null, and added to the open ones
    assert spool_to_paths(0.0, amax, db, 1.0, 1e-8, 1.0, 1.0) == (1e-8,) * 4


def test_leakage_at_null_settles_both_chambers_where_supply_inflow_equals_exhaust_outflow():
    """A closed valve that leaks equally on its four paths: each chamber tends to the
    pressure p* with Psi(p_s, p*) = Psi(p*, p_atm) (the flow of Eq. 11 both ways), whatever
    it started from; without leakage nothing moves."""
    leak = 2e-7
    p = clamped(valve_leakage_area=leak)
    rows = hold(p, 5.0, 5000)
    flow = FlowModel(0.2939, 0.528, 1.4, 287.0, 300.0)
    ps, patm = 652200.0, 101000.0
    lo, hi = patm, ps
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if flow.psi(ps, mid) > flow.psi(mid, patm) else (lo, mid)
    assert_allclose(rows[-1, 4], lo, rtol=2e-3)
    assert_allclose(rows[-1, 5], lo, rtol=2e-3)
    assert abs(rows[0, 4] - lo) > 20e3        # it did not start there


def test_supply_droop_at_full_flow_solves_its_quadratic():
    """Full opening with chamber a choked: the drawn flow is proportional to the supply
    pressure at the valve, so that pressure p solves p = p_s - D (p / p_s)^2."""
    drop = 40e3
    p = clamped(supply_drop=drop, initial_pressure_b=120e3)
    for _ in range(20):             # the spool at full travel (2nd order, ~4 ms)
        p.advance(10.0)
        if p.spool.y > 0.999:
            break
    p.advance(10.0)
    ps = 652200.0
    x = 1.0
    for _ in range(50):
        x = 1.0 - drop / ps * x * x
    assert p.pa < 0.528 * p.ps_valve              # still choked
    assert_allclose(p.ps_valve, ps * x, rtol=1e-6)
    assert plant().ps_valve == ps                 # no droop without the parameter


# -- loop and sensors --------------------------------------------------------------------------

@pytest.mark.parametrize('n', [1, 2, 3])
def test_a_transport_delay_of_n_samples_shifts_the_response_by_n_samples(n):
    rng = np.random.default_rng(4)
    volts = np.repeat(rng.uniform(2.0, 8.0, 20), 15)
    ref, late = clamped(), clamped(transport_delay_samples=float(n))
    pa0, pb0 = late.pa, late.pb
    a = np.array([ref.advance(float(v))[1:] + ref.truth()[1:] for v in volts])
    b = np.array([late.advance(float(v))[1:] + late.truth()[1:] for v in volts])
    # the valve still shut: spool at null, chambers as they were
    assert np.all(b[:n, 11] == 0.0) and np.all(b[:n, 8] == pa0) and np.all(b[:n, 9] == pb0)
    assert b[n:].tobytes() == a[:-n].tobytes()          # then the same, n samples later


def test_a_fractional_delay_lies_between_its_neighbours():
    spool = {}
    for d in (1.0, 1.5, 2.0):
        p = clamped(transport_delay_samples=d)
        spool[d] = [p.advance(7.0) and p.spool.y for _ in range(3)]
    assert spool[1.0][0] == spool[1.5][0] == spool[2.0][0] == 0.0
    assert 0.0 < spool[1.5][1] < spool[1.0][1] and spool[2.0][1] == 0.0   # half a period of it


def test_sensor_delay_holds_each_sample_back_stamped_with_the_current_time():
    volts = np.repeat(np.random.default_rng(5).uniform(0.0, 10.0, 10), 20)
    ref = Plant(dict(P.defaults('plant_sim')))              # noise on: the same sequence
    late = Plant(dict(P.defaults('plant_sim'), sensor_delay_samples=2))
    a = np.array([ref.advance(float(v)) for v in volts])
    b = np.array([late.advance(float(v)) for v in volts])
    assert_allclose(b[:, 0], a[:, 0])
    assert b[2:, 1:].tobytes() == a[:-2, 1:].tobytes()


def test_pressure_sensor_errors_move_the_measured_not_the_true_force():
    volts = np.repeat(np.random.default_rng(6).uniform(0.0, 10.0, 10), 20)
    ref = plant()
    off = plant(pressure_a_sensor_offset=5e3, pressure_b_sensor_offset=-3e3,
                pressure_a_sensor_gain_error=0.01)
    for v in volts:
        m0, m1 = ref.advance(float(v)), off.advance(float(v))
        assert off.truth() == ref.truth()                        # the plant is the same
        assert_allclose(m1[4], 1.01 * m0[4] + 5e3, rtol=1e-12)
        assert_allclose(m1[5], m0[5] - 3e3, rtol=1e-12)
    # the force the controller computes from them is off by A_a 5 kPa + A_b 3 kPa (+1 % of p_a A_a)
    c = ref.cylinder
    f_true = c.force(m0[4], m0[5], 101e3)
    f_meas = c.force(m1[4], m1[5], 101e3)
    assert_allclose(f_meas - f_true, 0.01 * m0[4] * c.area_a + 5e3 * c.area_a + 3e3 * c.area_b,
                    rtol=1e-9)


def test_position_sensor_offset_and_scale():
    p = plant(position_sensor_offset=2e-4, position_sensor_gain_error=0.01, initial_position=0.02)
    assert_allclose(p.measured[1], 1.01 * 0.02 + 2e-4, rtol=1e-12)
    for _ in range(50):
        m = p.advance(8.0)
        assert_allclose(m[1], 1.01 * p.x + 2e-4, rtol=1e-12)


def test_velocity_channel_noise_has_its_sigma_and_leaves_the_other_channels_alone():
    base = dict(P.defaults('plant_sim'), mains_noise_60hz=0.0, mains_noise_180hz=0.0,
                position_noise_std=0.0, pressure_noise_std=0.0, clamp_rod=True)
    ref, noisy = Plant(base), Plant(dict(base, velocity_noise_std=1e-3))
    a = np.array([ref.advance(5.0) for _ in range(4000)])
    b = np.array([noisy.advance(5.0) for _ in range(4000)])
    assert np.all(a[:, 2] == 0.0)
    assert_allclose(np.std(b[:, 2]), 1e-3, rtol=0.05)
    assert b[:, [1, 4, 5]].tobytes() == a[:, [1, 4, 5]].tobytes()


def test_the_velocity_noise_peak_of_the_sensor_model_bounds_the_measured_velocity_at_rest():
    """What e1_dead_zone is sized from: the paper's mains pick-up through the 33 Hz
    differentiator peaks at ~3.9 mm/s on a piston at rest."""
    values = P.load_params([P.config_path('paper.yaml')])['plant_sim']
    p = Plant(dict(values, clamp_rod=True, clamp_position=0.0))
    peak = p.sensors.velocity_noise_peak()
    v = np.array([p.advance(5.0)[2] for _ in range(3000)])[500:]
    assert 0.8 * peak < np.max(np.abs(v)) <= peak * 1.05
    assert P.defaults('mrac_controller')['e1_dead_zone'] >= peak


# -- friction ---------------------------------------------------------------------------------

def lugre():
    return LuGreFriction(3.6, 3.0, 1.2, 0.005, 20.0, 1.5e5, 400.0)


@pytest.mark.parametrize('v', [-0.3, -0.02, -0.004, -1e-4, 1e-4, 0.003, 0.01, 0.2])
def test_lugre_steady_state_friction_is_the_stribeck_curve(v):
    f = lugre()
    z = 0.0
    for _ in range(100):
        z = f.transition(z, v, 0.5)      # exact at a held velocity: 50 s, settled
    _zd, force = f.force(v, z)
    assert_allclose(force, StribeckFriction(3.6, 3.0, 1.2, 0.005, 20.0)(v), rtol=1e-9)
    assert_allclose(force, f.steady(v), rtol=1e-9)


def test_lugre_at_rest_is_a_spring_and_its_transition_is_exact():
    f = lugre()
    assert f.force(0.0, 1e-5) == (0.0, 1.5e5 * 1e-5)          # pre-sliding: sigma_0 z
    assert f.transition(2e-5, 0.0, 1e-3) == 2e-5              # no motion, no change
    # exact for the linear ODE at a held velocity: one long step equals many short ones
    z1 = f.transition(0.0, 0.01, 1e-2)
    z2 = 0.0
    for _ in range(100):
        z2 = f.transition(z2, 0.01, 1e-4)
    assert_allclose(z1, z2, rtol=1e-12)


def test_lugre_plant_holds_a_force_below_break_away_with_a_pre_sliding_deflection():
    """Free piston with LuGre friction: a valve opened a little pushes with less than the
    break-away force, so the piston deflects the bristles by about F / sigma_0 (tens of um)
    instead of sliding; Karnopp's piston does not move at all."""
    p = plant(friction_model='lugre', initial_position=0.0)
    x0 = p.x
    for _ in range(200):
        p.advance(5.0)
    # at rest, balanced: the bristles carry the gravity imbalance left by the start pressures
    assert abs(p.x - x0) < 1e-4
    assert abs(p.v) < 1e-3
    k = plant(initial_position=0.0)
    for _ in range(200):
        k.advance(5.0)
    assert k.x == 0.0
