"""Compressible flow through the valve orifices (Eq. 8-12).

Units: Pa absolute, K, kg/s, m^2. Scalar functions on Python floats: they sit in
the 10 kHz physics loop and in the 1 kHz force law, where ``math`` beats numpy.
"""

import math


def flow_constants(k, gas_constant):
    """C1 and C2 of Eq. 12 in SI units (sqrt(K)*s/m).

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

    def __init__(self, discharge_coeff, critical_pressure_ratio, k, gas_constant, temperature,
                 r_lin=0.995):
        self.cf = discharge_coeff
        self.cr = critical_pressure_ratio
        self.k = k
        self.c1, self.c2 = flow_constants(k, gas_constant)
        self.sqrt_t = math.sqrt(temperature)
        self.e1 = 1.0 / k
        self.e2 = (k - 1.0) / k
        self.r_lin = r_lin
        # value of the unchoked bracket at r_lin, per unit of (C2*Cf*Pu/sqrt(T))
        self._lin = r_lin ** self.e1 * math.sqrt(1.0 - r_lin ** self.e2) / (1.0 - r_lin)

    def psi_forward(self, pu, pd):
        """Psi for pu >= pd >= 0 (no reverse-flow handling)."""
        if pu <= 0.0:
            return 0.0
        r = pd / pu
        if r <= self.cr:
            return self.cf * self.c1 * pu / self.sqrt_t
        scale = self.c2 * self.cf * pu / self.sqrt_t
        if r >= self.r_lin:
            return scale * self._lin * (1.0 - r)
        return scale * r ** self.e1 * math.sqrt(1.0 - r ** self.e2)

    def psi(self, pu, pd):
        """Signed Psi(P_u, P_d): negative when the pressure difference is reversed."""
        if pd <= pu:
            return self.psi_forward(pu, max(pd, 0.0))
        return -self.psi_forward(pd, max(pu, 0.0))

    def chamber_flows(self, area, pa, pb, ps, patm):
        """Signed mass flows (m_dot_a, m_dot_b) into the chambers for a signed area (Eq. 8-10).

        area >= 0 connects supply -> a and b -> atmosphere; area < 0 connects
        a -> atmosphere and supply -> b (the four-way valve's equal and opposite
        paths). Returns flows into each chamber, kg/s.
        """
        if area >= 0.0:
            return area * self.psi(ps, pa), -area * self.psi(pb, patm)
        return area * self.psi(pa, patm), -area * self.psi(ps, pb)

    def branch_psi(self, u_positive, pa, pb, ps, patm):
        """(Psi_a, Psi_b) of Eq. 16 for the branch of sign(u): both >= 0 in normal operation."""
        if u_positive:
            return self.psi(ps, pa), self.psi(pb, patm)
        return self.psi(pa, patm), self.psi(ps, pb)
