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
"""

import math

from .friction import StribeckFriction
from .gas import FlowModel
from .sensors import SensorModel
from .valve import SpoolDynamics, spool_to_area, voltage_to_spool_command


class Plant:
    """The true plant, stepped one control period at a time by ``advance(voltage)``."""

    def __init__(self, params):
        p = dict(params)
        self.params = p
        self.dt = 1.0 / p['rate_hz']
        self.substeps = int(p['physics_substeps'])
        self.h = self.dt / self.substeps
        self.spool = SpoolDynamics(p['valve_bandwidth_hz'], p['valve_damping'], self.h)
        self.sensors = SensorModel(p, self.h, self.dt)
        self.reset()

    # -- parameters that may change live (plant_sim forwards accepted changes here)
    def set_params(self, changes):
        self.params.update(changes)
        self._derive()

    def _derive(self):
        """Quantities that follow from the parameters; re-run after a live change."""
        p = self.params
        self.flow = FlowModel(p['discharge_coeff'], p['critical_pressure_ratio'],
                              p['specific_heat_ratio'], p['gas_constant'], p['temperature'])
        self.ps = p['supply_pressure']
        self.patm = p['atmospheric_pressure']
        self.rt = p['gas_constant'] * p['temperature']
        self.gamma = p['polytropic_exponent']
        self.aa = p['area_a']
        self.ab = p['area_b']
        self.ar = self.aa - self.ab
        self.half = 0.5 * p['stroke']
        self.va0 = p['dead_volume_a'] + self.aa * self.half
        self.vb0 = p['dead_volume_b'] + self.ab * self.half
        self.amax = p['valve_max_area']
        self.db = p['valve_dead_band']
        self.g_cos = p['gravity'] * math.cos(p['theta'])
        self.friction = StribeckFriction(p['coulomb_pos'], p['coulomb_neg'], p['stribeck_force'],
                                         p['stribeck_velocity'], p['viscous_friction'])
        self.clamped = p['clamp_rod']

    def mass_at(self, t):
        p = self.params
        extra = p['payload_mass'] if t >= p['payload_time'] - 1e-12 else 0.0
        return p['moving_mass'] + extra

    def reset(self):
        """Back to t = 0 with the configured initial conditions (pressures balance gravity)."""
        self._derive()
        p = self.params
        self.k = 0
        self.t = 0.0
        self.x = p['clamp_position'] if self.clamped else p['initial_position']
        self.v = 0.0
        self.acc = 0.0
        self.stuck = True
        m = self.mass_at(0.0)
        self.pb = p['initial_pressure_b']
        pa = (self.pb * self.ab + self.patm * self.ar - m * self.g_cos) / self.aa
        self.pa = min(max(pa, self.patm), self.ps)
        self.f_friction = 0.0
        self.spool.reset(0.0)
        self.voltage = 5.0
        self.sensors.reset(self.x, 0.0)
        self.measured = (0.0,) + self.sensors.sample(self.x, 0.0, self.pa, self.pb)

    # -- one control period
    def advance(self, voltage):
        """Hold ``voltage`` for one control period, integrate, sample the sensors.

        Returns the measured state tuple (t, x, xdot, xddot, pa, pb) at the new time.
        """
        if not math.isfinite(voltage):
            raise ValueError(f'valve voltage must be finite, got {voltage!r}')
        self.voltage = voltage
        y_cmd = voltage_to_spool_command(voltage)
        h = self.h
        k0 = self.k
        for i in range(self.substeps):
            t = (k0 * self.substeps + i) * h
            area = spool_to_area(self.spool.step(y_cmd), self.amax, self.db)
            self._substep(t, h, area)
            self.sensors.analog(self.x, t + h)
        self.k = k0 + 1
        self.t = self.k * self.dt
        self.measured = (self.t,) + self.sensors.sample(self.x, self.t, self.pa, self.pb)
        return self.measured

    def _pressure_rates(self, x, v, pa, pb, area):
        va = self.va0 + self.aa * x
        vb = self.vb0 - self.ab * x
        flow = self.flow
        if area > 0.0:
            ma = area * flow.psi(self.ps, pa)
            mb = -area * flow.psi(pb, self.patm)
        elif area < 0.0:
            ma = area * flow.psi(pa, self.patm)
            mb = -area * flow.psi(self.ps, pb)
        else:
            ma = mb = 0.0
        g = self.gamma
        return g / va * (self.rt * ma - pa * self.aa * v), g / vb * (self.rt * mb + pb * self.ab * v)

    def _substep(self, t, h, area):
        m = self.mass_at(t)
        fr = self.friction
        pa, pb, x, v = self.pa, self.pb, self.x, self.v
        if self.clamped:
            dpa, dpb = self._pressure_rates(x, 0.0, pa, pb, area)
            pa2, pb2 = pa + h * dpa, pb + h * dpb
            dpa2, dpb2 = self._pressure_rates(x, 0.0, pa2, pb2, area)
            self.pa = max(pa + 0.5 * h * (dpa + dpa2), 0.0)
            self.pb = max(pb + 0.5 * h * (dpb + dpb2), 0.0)
            f_app = self.pa * self.aa - self.pb * self.ab - self.patm * self.ar + m * self.g_cos
            self.f_friction = f_app  # the clamp holds whatever is applied
            self.acc = 0.0
            return
        ar_patm = self.patm * self.ar
        mg = m * self.g_cos
        f_app = pa * self.aa - pb * self.ab - ar_patm + mg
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
            dpa, dpb = self._pressure_rates(x, 0.0, pa, pb, area)
            pa2, pb2 = pa + h * dpa, pb + h * dpb
            dpa2, dpb2 = self._pressure_rates(x, 0.0, pa2, pb2, area)
            self.pa = max(pa + 0.5 * h * (dpa + dpa2), 0.0)
            self.pb = max(pb + 0.5 * h * (dpb + dpb2), 0.0)
            self.f_friction = f_app
            self.acc = 0.0
            self.v = 0.0
            return
        # sliding in `direction`: Heun on (x, v, pa, pb) with the friction branch frozen
        inv_m = 1.0 / m
        a1 = (f_app - fr.sliding(v, direction)) * inv_m
        dpa, dpb = self._pressure_rates(x, v, pa, pb, area)
        x2, v2 = x + h * v, v + h * a1
        pa2, pb2 = pa + h * dpa, pb + h * dpb
        f_app2 = pa2 * self.aa - pb2 * self.ab - ar_patm + mg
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
        if v_new * direction <= 0.0:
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
    def truth(self):
        """Noise-free (t, x, xdot, xddot, pa, pb, f_friction, spool)."""
        return (self.t, self.x, self.v, self.acc, self.pa, self.pb, self.f_friction, self.spool.y)

    def actuation_force(self):
        """Eq. 5 from the true pressures."""
        return self.pa * self.aa - self.pb * self.ab - self.patm * self.ar


def dynamics(t, state, u, params):
    """Continuous right-hand side f(t, state, u, params), python-control style.

    state = (x, v, pa, pb) in m, m/s, Pa, Pa; u = signed orifice area in m^2;
    params = plant_sim parameters. Friction is Eq. 1 (zero at v = 0: the
    stiction logic lives in ``Plant``). Returns (x', v', pa', pb').
    """
    plant = Plant.__new__(Plant)  # the derived constants only: no integrator, no sensors
    plant.params = dict(params)
    plant._derive()
    x, v, pa, pb = state
    m = plant.mass_at(t)
    f = pa * plant.aa - pb * plant.ab - plant.patm * plant.ar + m * plant.g_cos - plant.friction(v)
    dpa, dpb = plant._pressure_rates(x, v, pa, pb, u)
    return v, f / m, dpa, dpb
