"""Sliding-mode force controller (Eq. 13-17): desired force -> valve orifice area -> voltage.

s = e_F = F_act - F_d (Eq. 14). Setting ds/dt = 0 (Eq. 15; the paper says "Eq. 14",
errata) with the polytropic gamma of Eq. 7 kept gives the equivalent control

    u_eq = [Va Vb dFd/gamma + xdot (Pa Aa^2 Vb + Pb Ab^2 Va)] / [R T (Aa Vb Psi_a + Ab Va Psi_b)]

which is Eq. 16 at gamma = 1, and the law u = u_eq - kappa sat(s/phi) (Eq. 17).
Psi_a and Psi_b depend on the sign of u (Eq. 10); the branch is chosen so that
the sign of the final u and the branch agree (see ``ForceController.step``).
"""

import math
from dataclasses import dataclass

from .errors import NonFiniteInputError
from .gas import FlowModel
from .valve import area_to_voltage


def sat(z):
    return -1.0 if z < -1.0 else 1.0 if z > 1.0 else z


@dataclass
class ForceOutput:
    f_act: float     # Eq. 5 from the measured pressures, N
    e_f: float       # F_act - F_d, N
    u_eq: float      # Eq. 16 (with gamma), m^2
    u: float         # Eq. 17, unsaturated, m^2
    u_sat: float     # saturated to the valve's area, m^2
    voltage: float   # valve input, V (inverse valve map)


class ForceController:
    """Eq. 13-17 with the controller's own model of the plant (force_controller parameters)."""

    def __init__(self, params):
        self.params = dict(params)
        self._derive()
        self.last = None

    def set_params(self, changes):
        self.params.update(changes)
        self._derive()

    def _derive(self):
        p = self.params
        self.flow = FlowModel(p['discharge_coeff'], p['critical_pressure_ratio'],
                              p['specific_heat_ratio'], p['gas_constant'], p['temperature'])
        self.ps = p['supply_pressure']
        self.patm = p['atmospheric_pressure']
        self.rt = p['gas_constant'] * p['temperature']
        self.gamma = p['polytropic_exponent']
        self.aa, self.ab = p['area_a'], p['area_b']
        self.ar = self.aa - self.ab
        half = 0.5 * p['stroke']
        self.va0 = p['dead_volume_a'] + self.aa * half
        self.vb0 = p['dead_volume_b'] + self.ab * half
        self.amax = p['valve_max_area']
        self.db = p['valve_dead_band']
        self.kappa = p['kappa']
        self.phi = p['phi']

    def reset(self):
        self.last = None

    def actuation_force(self, pa, pb):
        """Eq. 5."""
        return pa * self.aa - pb * self.ab - self.patm * self.ar

    def equivalent_control(self, pa, pb, x, xdot, fd_dot, positive):
        """u_eq for the Psi branch ``positive`` (u >= 0) or not; None if that branch has no flow."""
        va = self.va0 + self.aa * x
        vb = self.vb0 - self.ab * x
        psi_a, psi_b = self.flow.branch_psi(positive, pa, pb, self.ps, self.patm)
        den = self.rt * (self.aa * vb * psi_a + self.ab * va * psi_b)
        if den <= 0.0:
            return None
        num = va * vb * fd_dot / self.gamma + xdot * (pa * self.aa ** 2 * vb + pb * self.ab ** 2 * va)
        return num / den

    def step(self, pa, pb, x, xdot, fd, fd_dot):
        """One control step. Raises NonFiniteInputError (state unchanged) on NaN/inf input."""
        for name, value in (('pa', pa), ('pb', pb), ('x', x), ('xdot', xdot), ('fd', fd),
                            ('fd_dot', fd_dot)):
            if not math.isfinite(value):
                raise NonFiniteInputError(f'force controller input {name} is not finite: {value!r}')
        f_act = self.actuation_force(pa, pb)
        e_f = f_act - fd
        robust = -self.kappa * sat(e_f / self.phi)
        # Choose the Psi branch consistent with the sign of the resulting u.
        up = self.equivalent_control(pa, pb, x, xdot, fd_dot, True)
        un = self.equivalent_control(pa, pb, x, xdot, fd_dot, False)
        if up is not None and up + robust >= 0.0:
            u_eq = up
        elif un is not None and un + robust < 0.0:
            u_eq = un
        else:
            # neither branch is self-consistent (u changes sign across the null):
            # the consistent command is the null itself
            u_eq = -robust
        u = u_eq + robust
        if not math.isfinite(u):
            u_eq, u = 0.0, 0.0
        u_sat = min(max(u, -self.amax), self.amax)
        voltage = area_to_voltage(u_sat, self.amax, self.db)
        self.last = ForceOutput(f_act, e_f, u_eq, u, u_sat, voltage)
        return self.last
