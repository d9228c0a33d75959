"""The plant's C kernel gives the Python code's numbers bit for bit, and is optional.

The Python methods of ``Plant`` and ``ForceController`` are the reference; ``_ckernel``
(built by setup.py where a C compiler exists) runs the same operations. Equality is asserted with
the bytes of the doubles: not a tolerance, not even -0.0 for 0.0.
"""

import math
import os
import shutil
import struct
import subprocess
import sys
from dataclasses import astuple

import numpy as np
import pytest

from pneumrac_ros import contract as C
from pneumrac_ros.core import _kernel
from pneumrac_ros.core import params as P
from pneumrac_ros.core import runner
from pneumrac_ros.core.plant import Plant
from pneumrac_ros.core.smc import ForceController

# every experiment (goals is endless: an application drives it)
SCENARIOS = sorted(f[:-5] for f in os.listdir(P.config_path('scenarios'))
                   if f.endswith('.yaml') and f != 'goals.yaml')

needs_kernel = pytest.mark.skipif(not _kernel.available(), reason=_kernel.why_not() or 'built')


def plant_params(**over):
    return dict(P.defaults('plant_sim'), **over)


def test_the_kernel_is_built_where_a_compiler_is():
    """A C compiler at install time builds it: a silent build failure would only show as a
    slow machine, so it is caught here (scripts/setup-venv installs with the compiler)."""
    if shutil.which('cc') is None and shutil.which('gcc') is None:
        pytest.skip('no C compiler on this machine: the Python path is the one in use')
    if os.environ.get('PNEUMRAC_PURE_PYTHON', '') not in ('', '0'):
        pytest.skip('PNEUMRAC_PURE_PYTHON is set for this run')
    assert _kernel.available(), _kernel.why_not()
    assert tuple(_kernel._ckernel.CONSTANTS) == _kernel.CONSTANTS
    assert tuple(_kernel._ckernel.FORCE_CONSTANTS) == _kernel.FORCE_CONSTANTS


@needs_kernel
@pytest.mark.parametrize('name', SCENARIOS)
def test_every_scenario_runs_the_same_in_c_and_in_python(name, monkeypatch):
    values, _ = P.scenario_params(name)
    fast = runner.run(values, duration=1.0)
    monkeypatch.setenv('PNEUMRAC_PURE_PYTHON', '1')
    slow = runner.run(values, duration=1.0)
    assert fast.keys() == slow.keys()
    for topic in fast:
        assert fast[topic].tobytes() == slow[topic].tobytes(), topic


def _open_loop(plant, steps, seed=3, change_at=None, change=None):
    """Random valve voltages held 20 ms each: end stops, stiction, reversals."""
    rng = np.random.default_rng(seed)
    volts = np.repeat(rng.uniform(0.0, 10.0, steps // 20 + 1), 20)[:steps]
    rows = []
    for k, v in enumerate(volts):
        if k == change_at:
            plant.set_params(change)
        rows.append(plant.advance(float(v)) + plant.truth())
    return np.array(rows)


@needs_kernel
@pytest.mark.parametrize('over', [
    {},                                                         # noise on, free piston
    {'sensor_noise': False, 'payload_mass': 0.73, 'payload_time': 0.3, 'theta': 0.4},
    {'clamp_rod': True, 'clamp_position': 0.01},
    {'physics_substeps': 3, 'rate_hz': 500.0, 'valve_dead_band': 0.0},
])
def test_open_loop_states_are_bit_equal(over):
    """End stops, stiction, a payload added mid-run, the clamped rod, other step sizes, and a
    live parameter change: every state variable, every step."""
    change = {'supply_pressure': 500e3, 'coulomb_neg': 5.0, 'discharge_coeff': 0.25}
    runs = [_open_loop(Plant(plant_params(**over), accelerated=acc), 1500, change_at=700,
                       change=change) for acc in (True, False)]
    assert runs[0].tobytes() == runs[1].tobytes()
    x = runs[0][:, 7]
    assert np.all(np.isfinite(runs[0]))
    if not over.get('clamp_rod'):
        assert x.max() == 0.05 and x.min() < -0.04   # the end stop, and back


@needs_kernel
def test_the_kernel_can_be_swapped_between_any_two_steps():
    """The state lives in the Python objects: half a run in C, half in Python is the run."""
    whole = _open_loop(Plant(plant_params(), accelerated=False), 600)
    plant = Plant(plant_params(), accelerated=True)
    first = _open_loop(plant, 300)
    plant.kernel = None
    rng_state = np.random.default_rng(3)
    volts = np.repeat(rng_state.uniform(0.0, 10.0, 600 // 20 + 1), 20)[300:600]
    second = np.array([plant.advance(float(v)) + plant.truth() for v in volts])
    assert np.vstack([first, second]).tobytes() == whole.tobytes()


def test_without_the_extension_everything_runs_in_python_with_the_same_numbers(tmp_path):
    """A machine where the package was installed without a C compiler: the extension is
    missing, the import still works, the run gives the same doubles."""
    script = (
        "import sys\n"
        "sys.modules['pneumrac_ros.core._ckernel'] = None   # as if never built\n"
        "import numpy as np\n"
        "from pneumrac_ros.core import _kernel, params as P, runner\n"
        "assert not _kernel.available() and 'not built' in _kernel.why_not()\n"
        "values, _ = P.scenario_params('step_60mm')\n"
        "np.save(sys.argv[1], runner.run(values, duration=0.5)['/pneumrac/state'])\n")
    out = tmp_path / 'state.npy'
    env = dict(os.environ)
    env.pop('PNEUMRAC_PURE_PYTHON', None)
    subprocess.run([sys.executable, '-c', script, str(out)], check=True, env=env, timeout=120)
    values, _ = P.scenario_params('step_60mm')
    here = runner.run(values, duration=0.5)[C.STATE]
    assert np.load(out).tobytes() == here.tobytes()


def test_asking_for_a_kernel_that_is_not_there_says_why(monkeypatch):
    monkeypatch.setattr(_kernel, '_ckernel', None)
    assert not _kernel.available()
    assert Plant(plant_params()).kernel is None                 # the default falls back
    assert ForceController(P.defaults('force_controller')).kernel is None
    with pytest.raises(ValueError, match='not built'):
        Plant(plant_params(), accelerated=True)


def test_pure_python_switch(monkeypatch):
    monkeypatch.setenv('PNEUMRAC_PURE_PYTHON', '1')
    assert Plant(plant_params()).kernel is None
    assert 'PNEUMRAC_PURE_PYTHON' in _kernel.why_not()
    monkeypatch.setenv('PNEUMRAC_PURE_PYTHON', '0')
    assert _kernel.why_not() == _kernel._build_problem()


def test_kernel_constants_name_what_the_plant_derives():
    """Every constant is a finite double taken from the plant's own derived objects."""
    plant = Plant(plant_params(), accelerated=False)
    values = struct.unpack(f'{len(_kernel.CONSTANTS)}d', _kernel.CKernel.constants(plant))
    named = dict(zip(_kernel.CONSTANTS, values))
    assert all(math.isfinite(v) for v in values)
    assert named['h'] == plant.h and named['substeps'] == plant.substeps
    assert named['aa'] == plant.cylinder.area_a and named['ar'] == plant.cylinder.annulus_area
    assert named['half'] == 0.05 and named['ps'] == plant.config.supply_pressure
    assert named['vel_alpha'] == plant.sensors.vel.alpha


@needs_kernel
def test_the_force_law_is_bit_equal_in_c_and_python():
    """Random states over and beyond the working range: both Psi branches, the null, the
    boundary layer and beyond, the valve's saturation, chambers at or above supply (no flow
    on a branch), another polytropic exponent and live changes."""
    rng = np.random.default_rng(7)
    p = dict(P.defaults('force_controller'), polytropic_exponent=1.2)
    fast, slow = ForceController(p, accelerated=True), ForceController(p, accelerated=False)
    n = 20000
    pa, pb = rng.uniform(5e4, 7.5e5, n), rng.uniform(5e4, 7.5e5, n)
    x, xdot = rng.uniform(-0.05, 0.05, n), rng.normal(0.0, 0.3, n)
    fd, fd_dot = rng.normal(0.0, 60.0, n), rng.normal(0.0, 3e3, n)
    fd[::7] = (pa * 402.12e-6 - pb * 345.58e-6 - 101e3 * 56.54e-6)[::7] + rng.normal(0, 5, n)[::7]
    fd_dot[::11] = 0.0
    seen = set()
    for i in range(n):
        if i == n // 2:
            change = {'kappa': 2e-6, 'phi': 10.0, 'valve_dead_band': 0.0, 'supply_pressure': 6e5}
            fast.set_params(change)
            slow.set_params(change)
        args = (float(pa[i]), float(pb[i]), float(x[i]), float(xdot[i]), float(fd[i]),
                float(fd_dot[i]))
        a, b = fast.step(*args), slow.step(*args)
        assert struct.pack('6d', *astuple(a)) == struct.pack('6d', *astuple(b)), (i, args, a, b)
        seen.add((a.u > 0, a.u < 0, abs(a.u_sat) == 5.66e-6, abs(a.e_f) < fast.config.phi))
    assert len(seen) >= 6       # every kind of case above was met


@needs_kernel
def test_the_valve_null_offset_and_negative_area_are_bit_equal_in_c_and_python():
    """The model's valve null offset and per-direction full area (pneumrac identify writes
    them): both branches, saturation on each side, the null itself."""
    rng = np.random.default_rng(11)
    p = dict(P.defaults('force_controller'), polytropic_exponent=1.2, valve_null_offset=-0.073,
             valve_area_ratio_neg=0.91)
    fast, slow = ForceController(p, accelerated=True), ForceController(p, accelerated=False)
    n = 5000
    pa, pb = rng.uniform(1e5, 6.5e5, n), rng.uniform(1e5, 6.5e5, n)
    x, xdot = rng.uniform(-0.04, 0.04, n), rng.normal(0.0, 0.3, n)
    fd, fd_dot = rng.normal(0.0, 80.0, n), rng.normal(0.0, 3e3, n)
    volts = set()
    for i in range(n):
        args = (float(pa[i]), float(pb[i]), float(x[i]), float(xdot[i]), float(fd[i]),
                float(fd_dot[i]))
        a, b = fast.step(*args), slow.step(*args)
        assert struct.pack('6d', *astuple(a)) == struct.pack('6d', *astuple(b)), (i, args)
        volts.add(round(a.voltage, 3))
    assert max(volts) == round(10.0 - 0.073, 3) and min(volts) == round(-0.073, 3)
    assert fast.step(3e5, 3e5, 0.0, 0.0, fast.actuation_force(3e5, 3e5), 0.0).u_sat == 0.0


def test_defaults_of_the_new_valve_entries_change_nothing():
    """valve_null_offset 0 and valve_area_ratio_neg 1 are the valve map as it was."""
    from pneumrac_ros.core.valve import area_to_voltage
    for u in (-6e-6, -5.66e-6, -1e-7, 0.0, 2e-6, 5.66e-6, 9e-6):
        assert area_to_voltage(u, 5.66e-6, 0.01, 0.0, 5.66e-6 * 1.0) == area_to_voltage(u, 5.66e-6, 0.01)


REALISM = {
    'valve': {'valve_null_offset': 0.08, 'valve_area_exponent': 1.3, 'valve_leakage_area': 5e-8,
              'valve_flow_asymmetry': -0.1},
    'supply': {'supply_drop': 40e3},
    'delay': {'transport_delay_samples': 1.7},
    'sensors': {'position_sensor_offset': 1e-4, 'position_sensor_gain_error': 0.01,
                'pressure_a_sensor_offset': 5e3, 'pressure_b_sensor_gain_error': -0.01,
                'velocity_noise_std': 1e-3, 'sensor_delay_samples': 1},
    'lugre': {'friction_model': 'lugre'},
    'lugre_clamped': {'friction_model': 'lugre', 'clamp_rod': True, 'clamp_position': 0.01},
}


@needs_kernel
@pytest.mark.parametrize('name', sorted(REALISM))
def test_every_realism_effect_is_bit_equal_in_c_and_python(name):
    """Each effect of the bench (README "Plant realism") in both paths: every state variable,
    the supply pressure at the valve and the LuGre deflection, every step."""
    def run(acc):
        plant = Plant(plant_params(**REALISM[name]), accelerated=acc)
        rows = _open_loop(plant, 1200)
        return rows, (plant.ps_valve, plant.z)
    (fast, fs), (slow, ss) = run(True), run(False)
    assert fast.tobytes() == slow.tobytes()
    assert struct.pack('2d', *fs) == struct.pack('2d', *ss)
    assert np.all(np.isfinite(fast))


@needs_kernel
def test_the_bench_plant_closed_loop_is_the_same_in_c_and_python(monkeypatch):
    files = [P.config_path('paper.yaml'), P.scenario_path('step_60mm'),
             P.config_path('bench.yaml'), P.config_path('hardware.yaml')]
    values = P.load_params(files)
    fast = runner.run(values, duration=1.0)
    monkeypatch.setenv('PNEUMRAC_PURE_PYTHON', '1')
    slow = runner.run(values, duration=1.0)
    for topic in fast:
        assert fast[topic].tobytes() == slow[topic].tobytes(), topic
