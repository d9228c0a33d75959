"""The servo-pneumatic axis: valve, two chambers, piston and load, friction, end stops, sensors.

Continuous state (SI): x [m], v [m/s], pa, pb [Pa abs], spool y [-] and y' [1/s].

    M x'' = F_act + M g cos(theta) - F_friction          (Eq. 5 for F_act, Eq. 1 friction)
    pa'   = gamma/Va (R T m_dot_a - pa Aa v)             (Eq. 7, Va' = Aa v)
    pb'   = gamma/Vb (R T m_dot_b + pb Ab v)             (Eq. 7, Vb' = -Ab v)
    m_dot by Eq. 8-11 for the signed orifice area A(y)

Integration: fixed step ``dt/physics_substeps`` (10 kHz by default). The spool
is a linear system and is advanced exactly (``SpoolDynamics``); pressures and
the piston use Heun's method (2nd order), with the friction mode frozen over a
substep. Stiction (Karnopp-style): a piston at rest stays at rest while the
applied force is below the break-away level of that direction; a sliding piston
whose velocity crosses zero inside a substep is stopped there. End stops at
+-stroke/2 are inelastic: the piston is held at the stop, never pushed through.
``dynamics`` below gives the continuous right-hand side f(t, x, u, params) for
tests and for readers.

Realism (README "Plant realism"; each off by default, and then the plant is the one
above, operation for operation):

- valve: the spool's null at 5 V + ``valve_null_offset``; four metering paths
  (``valve.spool_to_paths``) whose area grows as a power of the opening
  (``valve_area_exponent``), with a clearance leak on each (``valve_leakage_area``) and
  a different gain per direction (``valve_flow_asymmetry``);
- supply: the pressure at the valve drops with the flow drawn (``supply_drop``, quadratic
  in the flow), from the supply flow at the end of the previous substep (a lag of 0.1 ms,
  far shorter than the line's own);
- loop: the valve gets the command ``transport_delay_samples`` periods late, resolved to a
  substep (a fractional delay switches the spool command inside the period);
- sensors: offsets and scale errors, velocity-channel noise (:mod:`.sensors`), and the
  whole measured state ``sensor_delay_samples`` samples late;
- friction: ``friction_model: lugre`` (:class:`.friction.LuGreFriction`): the bristle state
  z joins Heun's state, advanced by its exact transition at the stage's velocity, and
  replaces the stiction logic (``_substep``).

Speed: one control period (``Plant.advance``: the substeps of spool, chambers,
piston and analog velocity filter) runs in the C kernel of :mod:`._kernel` when it
is built, else in the Python methods below; both give the same numbers, bit for bit
(the C code mirrors ``_substep`` and the functions it calls, operation for operation).
"""

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass

from . import _kernel
from .config import typed_params
from .friction import StribeckFriction
from .gas import PneumaticModel, PneumaticParams
from .sensors import SensorModel
from .valve import VOLTAGE_SPAN, SpoolDynamics, spool_to_area, spool_to_paths, voltage_to_spool_command


@dataclass(frozen=True, slots=True)
class PlantParams(PneumaticParams):
    """The ``plant_sim`` parameters the physics uses (params.py has each one's meaning):
    Hz, s, kg, rad, m/s^2, N, m/s, N*s/m, m, Pa abs; the shared gas, valve and cylinder
    fields of :class:`.gas.PneumaticParams` first."""

    rate_hz: float
    physics_substeps: int
    valve_bandwidth_hz: float
    valve_damping: float
    moving_mass: float
    payload_mass: float
    payload_time: float
    theta: float
    gravity: float
    coulomb_pos: float
    coulomb_neg: float
    stribeck_force: float
    stribeck_velocity: float
    viscous_friction: float
    initial_position: float
    initial_pressure_b: float
    clamp_rod: bool
    clamp_position: float
    sensor_noise: bool
    noise_seed: int
    position_noise_std: float
    mains_noise_60hz: float
    mains_noise_180hz: float
    position_quantization: float
    pressure_noise_std: float
    pressure_quantization: float
    velocity_filter_hz: float
    acceleration_filter_hz: float
    valve_null_offset: float
    valve_area_exponent: float
    valve_leakage_area: float
    valve_flow_asymmetry: float
    supply_drop: float
    transport_delay_samples: float
    sensor_delay_samples: int
    position_sensor_offset: float
    position_sensor_gain_error: float
    pressure_a_sensor_offset: float
    pressure_a_sensor_gain_error: float
    pressure_b_sensor_offset: float
    pressure_b_sensor_gain_error: float
    velocity_noise_std: float
    friction_model: str
    lugre_stiffness: float
    lugre_damping: float


class Plant:
    """The true plant, stepped one control period at a time by ``advance(voltage)``.

    ``params``: every ``plant_sim`` parameter ``{name: value}``; they are checked by the
    schema and kept as :class:`PlantParams` in ``config``. ``accelerated``: None (default)
    runs the C kernel where it is built and not turned off (``PNEUMRAC_PURE_PYTHON=1``),
    False the Python methods, True requires the kernel.
    """

    def __init__(self, params: Mapping[str, object], *, accelerated: bool | None = None) -> None:
        self.params = dict(params)
        self.config = p = typed_params(PlantParams, 'plant_sim', self.params)
        self.kernel = _kernel.choose(accelerated)
        self.dt = 1.0 / p.rate_hz
        self.substeps = p.physics_substeps
        self.h = self.dt / self.substeps
        self.spool = SpoolDynamics(p.valve_bandwidth_hz, p.valve_damping, self.h)
        self.sensors = SensorModel(p, self.h, self.dt)
        self.reset()

    # -- parameters that may change live (plant_sim forwards accepted changes here)
    def set_params(self, changes: Mapping[str, object]) -> None:
        """Apply accepted parameter changes ``{name: value}`` from the next ``advance`` on
        (the state is kept). Raises ParameterError, changing nothing, on a refused value."""
        merged = dict(self.params, **changes)
        self.config = typed_params(PlantParams, 'plant_sim', merged)
        self.params = merged
        self._derive()

    def _derive(self) -> None:
        """Quantities that follow from the parameters; re-run after a live change."""
        p = self.config
        self.model = m = PneumaticModel.from_params(p)
        self.cylinder = c = m.cylinder
        self.ps = m.supply_pressure
        self.patm = m.atmospheric_pressure
        self.half = c.half_stroke
        self.g_cos = p.gravity * math.cos(p.theta)
        self.friction = StribeckFriction.from_params(p)
        self.lugre = p.friction_model == 'lugre'
        self.clamped = p.clamp_rod
        # realism (README "Plant realism"); all off: the plant of the paper's figures
        self.null_y = p.valve_null_offset / VOLTAGE_SPAN
        self.paths = (p.valve_area_exponent != 1.0 or p.valve_leakage_area != 0.0
                      or p.valve_flow_asymmetry != 0.0 or p.supply_drop != 0.0)
        self.gain_pos = 1.0 + p.valve_flow_asymmetry
        self.gain_neg = 1.0 - p.valve_flow_asymmetry
        # the choked flow of the full opening to atmosphere: supply_drop's reference flow
        full_flow = m.valve_max_area * m.flow.psi(self.ps, self.patm)
        self.drop_per_flow2 = p.supply_drop / (full_flow * full_flow)
        self.delay_substeps = int(round(p.transport_delay_samples * p.physics_substeps))
        if self.kernel is not None:
            self._constants = self.kernel.constants(self)

    def mass_at(self, t: float) -> float:
        """Moving mass in kg at time ``t`` (s): the payload is added at ``payload_time``."""
        p = self.config
        extra = p.payload_mass if t >= p.payload_time - 1e-12 else 0.0
        return p.moving_mass + extra

    def reset(self) -> None:
        """Back to t = 0 with the configured initial conditions (pressures balance gravity)."""
        self._derive()
        p = self.config
        c = self.cylinder
        self.z = 0.0                  # LuGre bristle deflection, m
        self.ps_valve = self.ps       # supply pressure at the valve, Pa abs
        # spool commands on their way to the valve (transport delay): the null before t = 0
        null = voltage_to_spool_command(5.0) - self.null_y
        self._commands = deque([null] * (self.delay_substeps // self.substeps + 1))
        self._samples = deque()       # measured samples on their way (sensor delay)
        self.k = 0
        self.t = 0.0
        self.x = p.clamp_position if self.clamped else p.initial_position
        self.v = 0.0
        self.acc = 0.0
        self.stuck = True
        m = self.mass_at(0.0)
        self.pb = p.initial_pressure_b
        pa = (self.pb * c.area_b + self.patm * c.annulus_area - m * self.g_cos) / c.area_a
        self.pa = min(max(pa, self.patm), self.ps)
        self.f_friction = 0.0
        self.spool.reset(0.0)
        self.voltage = 5.0
        self.sensors.reset(self.x, 0.0)
        self.measured = (0.0,) + self._sample(self.x, 0.0, self.pa, self.pb)

    def _sample(self, x: float, t: float, pa: float, pb: float) -> tuple[float, ...]:
        """The sensors' sample at t, or the one of ``sensor_delay_samples`` earlier (the
        first sample stands in for those before t = 0)."""
        sample = self.sensors.sample(x, t, pa, pb)
        n = self.config.sensor_delay_samples
        if not n:
            return sample
        q = self._samples
        if not q:
            q.extend([sample] * n)
        q.append(sample)
        return q.popleft()

    # -- one control period
    def advance(self, voltage: float) -> tuple[float, float, float, float, float, float]:
        """Hold ``voltage`` (V) for one control period, integrate, sample the sensors.

        Returns the measured state tuple (t, x, xdot, xddot, pa, pb) at the new time
        (s, m, m/s, m/s^2, Pa, Pa).
        """
        if not math.isfinite(voltage):
            raise ValueError(f'valve voltage must be finite, got {voltage!r}')
        self.voltage = voltage
        y_cmd = voltage_to_spool_command(voltage)
        if self.null_y:
            y_cmd -= self.null_y
        # transport delay of D substeps = n periods and m substeps: the first m substeps of
        # this period get the command of n + 1 periods ago, the others that of n periods ago
        early, split = y_cmd, 0
        if self.delay_substeps:
            q = self._commands
            q.append(y_cmd)
            y_cmd, split = q[1], self.delay_substeps % self.substeps
            early = q.popleft()
        if self.kernel is not None:
            self.kernel.advance(self, y_cmd, early, split)
        else:
            self._advance_python(y_cmd, early, split)
        self.k += 1
        self.t = self.k * self.dt
        self.measured = (self.t,) + self._sample(self.x, self.t, self.pa, self.pb)
        return self.measured

    def _advance_python(self, y_cmd: float, early: float = 0.0, split: int = 0) -> None:
        """The substeps of one control period with the spool command ``y_cmd`` held (and
        ``early`` held before it over the first ``split`` substeps)."""
        h = self.h
        k0 = self.k
        m = self.model
        p = self.config
        for i in range(self.substeps):
            t = (k0 * self.substeps + i) * h
            y = self.spool.step(early if i < split else y_cmd)
            if self.paths:
                area = spool_to_paths(y, m.valve_max_area, m.valve_dead_band,
                                      p.valve_area_exponent, p.valve_leakage_area,
                                      self.gain_pos, self.gain_neg)
            else:
                area = spool_to_area(y, m.valve_max_area, m.valve_dead_band)
            self._substep(t, h, area)
            if self.paths:
                self._supply_after(area)
            self.sensors.analog(self.x, t + h)

    def _supply_after(self, paths: tuple[float, float, float, float]) -> None:
        """The supply pressure at the valve for the next substep, from the flow drawn now."""
        if self.drop_per_flow2 == 0.0:
            return
        q = self.model.supply_flow(paths, self.pa, self.pb, self.ps_valve)
        self.ps_valve = max(self.ps - self.drop_per_flow2 * q * abs(q), self.patm)

    def _pressure_rates(self, x: float, v: float, pa: float, pb: float,
                        area) -> tuple[float, float]:
        """Eq. 7: (pa', pb') in Pa/s at position x (m), velocity v (m/s), orifice area (m^2;
        with the valve's realism on, the four path areas of ``valve.spool_to_paths``)."""
        m = self.model
        c = m.cylinder
        va, vb = c.volumes(x)
        if self.paths:
            ma, mb = m.path_mass_flows(area, pa, pb, self.ps_valve)
        else:
            ma, mb = m.mass_flows(area, pa, pb)
        g = m.gamma
        return (g / va * (m.rt * ma - pa * c.area_a * v),
                g / vb * (m.rt * mb + pb * c.area_b * v))

    def _pressures_at_rest(self, x: float, pa: float, pb: float, area: float,
                           h: float) -> tuple[float, float]:
        """Heun's step of the chamber pressures (Pa) over h (s) with the piston held at x."""
        dpa, dpb = self._pressure_rates(x, 0.0, pa, pb, area)
        pa2, pb2 = pa + h * dpa, pb + h * dpb
        dpa2, dpb2 = self._pressure_rates(x, 0.0, pa2, pb2, area)
        return max(pa + 0.5 * h * (dpa + dpa2), 0.0), max(pb + 0.5 * h * (dpb + dpb2), 0.0)

    def _substep(self, t: float, h: float, area) -> None:
        """One physics step of h (s) from t (s) with the orifice area ``area`` (m^2) held.

        Karnopp friction: the stiction logic, then Heun with the friction branch frozen.
        LuGre (``friction_model: lugre``): Heun on (x, v, pa, pb) with the friction of
        :class:`.friction.LuGreFriction` at each stage, the bristle state z advanced by its
        exact transition at the stage's velocity; no stiction logic. The end stops are
        the same for both.
        """
        m = self.mass_at(t)
        fr = self.friction
        cyl = self.cylinder
        pa, pb, x, v = self.pa, self.pb, self.x, self.v
        mg = m * self.g_cos
        if self.clamped:
            self.pa, self.pb = self._pressures_at_rest(x, pa, pb, area, h)
            self.f_friction = cyl.force(self.pa, self.pb, self.patm) + mg  # the clamp holds it all
            self.acc = 0.0
            return
        f_app = cyl.force(pa, pb, self.patm) + mg
        lugre = self.lugre
        if lugre:
            direction = 0.0
            z = self.z
            ff1 = fr.force(v, z)[1]
        else:
            if self.stuck:
                if f_app > fr.breakaway(1.0):
                    direction = 1.0
                elif f_app < -fr.breakaway(-1.0):
                    direction = -1.0
                else:
                    direction = 0.0
            else:
                direction = 1.0 if v > 0.0 else -1.0
            if direction == 0.0:
                # stuck: the piston holds, the chambers still fill or empty
                self.pa, self.pb = self._pressures_at_rest(x, pa, pb, area, h)
                self.f_friction = f_app
                self.acc = 0.0
                self.v = 0.0
                return
            ff1 = fr.sliding(v, direction)
        # sliding (Karnopp: in `direction`, the friction branch frozen): Heun on (x, v, pa, pb)
        inv_m = 1.0 / m
        a1 = (f_app - ff1) * inv_m
        dpa, dpb = self._pressure_rates(x, v, pa, pb, area)
        x2, v2 = x + h * v, v + h * a1
        pa2, pb2 = pa + h * dpa, pb + h * dpb
        f_app2 = cyl.force(pa2, pb2, self.patm) + mg
        if lugre:
            ff2 = fr.force(v2, fr.transition(z, v, h))[1]
        else:
            ff2 = fr.sliding(v2, direction)
        a2 = (f_app2 - ff2) * inv_m
        dpa2, dpb2 = self._pressure_rates(x2, v2, pa2, pb2, area)
        x_new = x + 0.5 * h * (v + v2)
        v_new = v + 0.5 * h * (a1 + a2)
        self.pa = max(pa + 0.5 * h * (dpa + dpa2), 0.0)
        self.pb = max(pb + 0.5 * h * (dpb + dpb2), 0.0)
        self.acc = 0.5 * (a1 + a2)
        self.f_friction = ff2
        self.stuck = False
        if lugre:
            self.z = fr.transition(z, 0.5 * (v + v2), h)
        elif v_new * direction <= 0.0:
            # velocity reversed inside the substep: friction stops the piston here
            v_new = 0.0
            self.stuck = True
        if x_new >= self.half:
            x_new = self.half
            if v_new > 0.0:
                v_new, self.stuck = 0.0, True
        elif x_new <= -self.half:
            x_new = -self.half
            if v_new < 0.0:
                v_new, self.stuck = 0.0, True
        self.x, self.v = x_new, v_new

    # -- outputs
    def truth(self) -> tuple[float, float, float, float, float, float, float, float]:
        """Noise-free (t, x, xdot, xddot, pa, pb, f_friction, spool): s, m, m/s, m/s^2, Pa,
        Pa, N, normalised spool position."""
        return (self.t, self.x, self.v, self.acc, self.pa, self.pb, self.f_friction, self.spool.y)


def dynamics(t: float, state: tuple[float, float, float, float], u: float,
             params: Mapping[str, object]) -> tuple[float, float, float, float]:
    """Continuous right-hand side f(t, state, u, params), python-control style.

    state = (x, v, pa, pb) in m, m/s, Pa, Pa; u = signed orifice area in m^2;
    params = plant_sim parameters. Friction is Eq. 1 (zero at v = 0: the
    stiction logic lives in ``Plant``). Returns (x', v', pa', pb') in m/s, m/s^2,
    Pa/s, Pa/s.
    """
    plant = Plant.__new__(Plant)  # the derived constants only: no integrator, no sensors
    plant.params = dict(params)
    plant.config = typed_params(PlantParams, 'plant_sim', plant.params)
    plant.kernel = None
    plant._derive()
    x, v, pa, pb = state
    m = plant.mass_at(t)
    f = plant.cylinder.force(pa, pb, plant.patm) + m * plant.g_cos - plant.friction(v)
    dpa, dpb = plant._pressure_rates(x, v, pa, pb, u)
    return v, f / m, dpa, dpb
