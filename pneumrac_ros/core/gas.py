"""Compressible flow through the valve orifices (Eq. 8-12), and the pneumatic model around it.

Units: Pa absolute, K, kg/s, m^2. Scalar functions on Python floats: they sit in
the 10 kHz physics loop and in the 1 kHz force law, where ``math`` beats numpy.

:class:`FlowModel` is the area-normalised flow Psi of Eq. 11; :class:`PneumaticModel`
puts it together with the cylinder, the supply and the four-way valve's paths. Both
the true plant and the force controller's model are a ``PneumaticModel``, each built
from its own node's parameters (design.md 5: two models of one axis).
"""

import math
from dataclasses import dataclass

from .cylinder import Cylinder


def flow_constants(k: float, gas_constant: float) -> tuple[float, float]:
    """C1 and C2 of Eq. 12 in SI units (sqrt(K)*s/m), for the ratio of specific heats
    ``k`` and the gas constant in J/(kg*K).

    For k = 1.4, R = 287 J/kg/K: C1 = 0.040418, C2 = 0.15617. Table 1 prints
    4.0418e5 and 1.5617e4, which are these values in mixed units (errata).
    """
    c1 = math.sqrt(k / gas_constant * (2.0 / (k + 1.0)) ** ((k + 1.0) / (k - 1.0)))
    c2 = math.sqrt(2.0 * k / (gas_constant * (k - 1.0)))
    return c1, c2


class FlowModel:
    """Area-normalised mass flow Psi(P_u, P_d) of Eq. 11, in kg/(s*m^2).

    Choked branch (P_d/P_u <= C_r): C_f*C1*P_u/sqrt(T) (Eq. 11 prints C_r where
    Eq. 12's C1 belongs; errata). Unchoked: the C2 branch.

    Two additions keep it physical and integrable, both documented here:
    - Reverse flow: if P_d > P_u the flow runs the other way, Psi(P_u, P_d) =
      -Psi(P_d, P_u). This is what bounds a chamber by the supply pressure.
    - Near P_d/P_u = 1 the unchoked branch has an infinite slope
      (sqrt(1 - r^((k-1)/k))), which makes any explicit integrator ring around
      the equilibrium. Above ``r_lin`` the flow is continued linearly to zero at
      r = 1 (the laminar limit of a real orifice), which keeps the slope finite.
    """

    def __init__(self, discharge_coeff: float, critical_pressure_ratio: float, k: float,
                 gas_constant: float, temperature: float, r_lin: float = 0.995) -> None:
        self.cf = discharge_coeff
        self.cr = critical_pressure_ratio
        self.k = k
        self.c1, self.c2 = flow_constants(k, gas_constant)
        self.sqrt_t = math.sqrt(temperature)
        self.e1 = 1.0 / k
        self.e2 = (k - 1.0) / k
        self.r_lin = r_lin
        # value of the unchoked bracket at r_lin, per unit of (C2*Cf*Pu/sqrt(T))
        self.lin = r_lin ** self.e1 * math.sqrt(1.0 - r_lin ** self.e2) / (1.0 - r_lin)

    def psi_forward(self, pu: float, pd: float) -> float:
        """Psi for pu >= pd >= 0 (Pa abs; no reverse-flow handling), kg/(s*m^2)."""
        if pu <= 0.0:
            return 0.0
        r = pd / pu
        if r <= self.cr:
            return self.cf * self.c1 * pu / self.sqrt_t
        scale = self.c2 * self.cf * pu / self.sqrt_t
        if r >= self.r_lin:
            return scale * self.lin * (1.0 - r)
        return scale * r ** self.e1 * math.sqrt(1.0 - r ** self.e2)

    def psi(self, pu: float, pd: float) -> float:
        """Signed Psi(P_u, P_d) in kg/(s*m^2): negative when the pressure difference is
        reversed."""
        if pd <= pu:
            return self.psi_forward(pu, max(pd, 0.0))
        return -self.psi_forward(pd, max(pu, 0.0))


@dataclass(frozen=True, slots=True)
class PneumaticParams:
    """The parameters of the physical model that ``plant_sim`` and ``force_controller``
    share by name (params.py's gas-and-geometry table, and ``polytropic_exponent``), each
    node with its own values. SI: Pa abs, K, J/(kg*K), m^2, m, m^3."""

    supply_pressure: float
    atmospheric_pressure: float
    temperature: float
    gas_constant: float
    specific_heat_ratio: float
    discharge_coeff: float
    critical_pressure_ratio: float
    area_a: float
    area_b: float
    stroke: float
    dead_volume_a: float
    dead_volume_b: float
    valve_max_area: float
    valve_dead_band: float
    polytropic_exponent: float


@dataclass(frozen=True, slots=True)
class PneumaticModel:
    """Cylinder, valve orifice and air: what Eq. 5-12 need, from one node's parameters.

    ``supply_pressure`` and ``atmospheric_pressure`` in Pa abs, ``rt`` = R T in J/kg,
    ``gamma`` the polytropic exponent of Eq. 7, ``valve_max_area`` in m^2 and
    ``valve_dead_band`` a fraction of spool travel.
    """

    cylinder: Cylinder
    flow: FlowModel
    supply_pressure: float
    atmospheric_pressure: float
    rt: float
    gamma: float
    valve_max_area: float
    valve_dead_band: float

    @classmethod
    def from_params(cls, p: PneumaticParams) -> 'PneumaticModel':
        """From one node's values of the shared entries."""
        flow = FlowModel(p.discharge_coeff, p.critical_pressure_ratio, p.specific_heat_ratio,
                         p.gas_constant, p.temperature)
        return cls(Cylinder.from_params(p), flow, p.supply_pressure, p.atmospheric_pressure,
                   p.gas_constant * p.temperature, p.polytropic_exponent, p.valve_max_area,
                   p.valve_dead_band)

    def branch_psi(self, positive: bool, pa: float, pb: float) -> tuple[float, float]:
        """(Psi_a, Psi_b) in kg/(s*m^2) of the four-way valve's paths for the sign of the
        orifice area (Eq. 10): ``positive`` connects supply -> a and b -> atmosphere, else
        a -> atmosphere and supply -> b. Both >= 0 in normal operation (Eq. 16)."""
        flow = self.flow
        if positive:
            return flow.psi(self.supply_pressure, pa), flow.psi(pb, self.atmospheric_pressure)
        return flow.psi(pa, self.atmospheric_pressure), flow.psi(self.supply_pressure, pb)

    def mass_flows(self, area: float, pa: float, pb: float) -> tuple[float, float]:
        """Eq. 8-10: signed mass flows (m_dot_a, m_dot_b) into the chambers, kg/s, for the
        signed orifice area ``area`` (m^2) at chamber pressures ``pa``, ``pb`` (Pa abs)."""
        if area == 0.0:
            return 0.0, 0.0
        psi_a, psi_b = self.branch_psi(area > 0.0, pa, pb)
        return area * psi_a, -area * psi_b

    def path_mass_flows(self, paths: tuple[float, float, float, float], pa: float, pb: float,
                        ps: float) -> tuple[float, float]:
        """Mass flows (m_dot_a, m_dot_b) into the chambers, kg/s, through the four metering
        areas ``paths`` (m^2: supply -> a, a -> exhaust, supply -> b, b -> exhaust; see
        :func:`.valve.spool_to_paths`) with the supply at ``ps`` (Pa abs) at the valve: each
        chamber gains what its supply path lets in and loses what its exhaust path lets out,
        so a leaking valve at null holds both chambers between supply and atmosphere."""
        flow, patm = self.flow, self.atmospheric_pressure
        a_sa, a_ae, a_sb, a_be = paths
        return (a_sa * flow.psi(ps, pa) - a_ae * flow.psi(pa, patm),
                a_sb * flow.psi(ps, pb) - a_be * flow.psi(pb, patm))

    def supply_flow(self, paths: tuple[float, float, float, float], pa: float, pb: float,
                    ps: float) -> float:
        """Mass flow drawn from the supply (kg/s) through the supply paths of ``paths``."""
        flow = self.flow
        return paths[0] * flow.psi(ps, pa) + paths[2] * flow.psi(ps, pb)
