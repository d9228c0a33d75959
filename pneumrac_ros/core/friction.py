"""Friction of the true plant: Eq. 1 with asymmetric Coulomb levels and stiction.

Sign convention: friction is the force opposing motion, so it is subtracted on
the force side of M x'' = F_act + M g cos(theta) - F_friction. The controller's
model of friction (Eq. 2-4) is its regressor, in :mod:`.mrac`.
"""

import math
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .plant import PlantParams


class StribeckFriction:
    """Eq. 1 with direction-dependent Coulomb levels, for the true plant.

    F(v) = F_c(dir) sgn(v) + F_s exp(-(v/v_s)^2) sgn(v) + F_v v, in N for v in m/s
    (Coulomb and Stribeck levels in N, v_s in m/s, F_v in N*s/m). The break-away
    (static) level in a direction is F_c(dir) + F_s. Sticking at v = 0 is
    handled by the plant's integrator, which uses ``breakaway``.
    """

    def __init__(self, coulomb_pos: float, coulomb_neg: float, stribeck_force: float,
                 stribeck_velocity: float, viscous: float) -> None:
        self.fc_pos = coulomb_pos
        self.fc_neg = coulomb_neg
        self.fs = stribeck_force
        self.inv_vs2 = 1.0 / (stribeck_velocity * stribeck_velocity)
        self.fv = viscous

    @classmethod
    def from_params(cls, p: 'PlantParams') -> 'StribeckFriction':
        """From the plant's ``coulomb_pos``, ``coulomb_neg``, ``stribeck_force``,
        ``stribeck_velocity`` and ``viscous_friction`` (a :class:`LuGreFriction` with its
        ``lugre_*`` values where ``friction_model`` is 'lugre')."""
        if cls is StribeckFriction and p.friction_model == 'lugre':
            return LuGreFriction(p.coulomb_pos, p.coulomb_neg, p.stribeck_force,
                                 p.stribeck_velocity, p.viscous_friction, p.lugre_stiffness,
                                 p.lugre_damping)
        return cls(p.coulomb_pos, p.coulomb_neg, p.stribeck_force, p.stribeck_velocity,
                   p.viscous_friction)

    def sliding(self, v: float, direction: float) -> float:
        """Friction in N while sliding at ``v`` (m/s) in ``direction`` (+1 or -1);
        continuous in v."""
        fc = self.fc_pos if direction > 0 else self.fc_neg
        return direction * (fc + self.fs * math.exp(-v * v * self.inv_vs2)) + self.fv * v

    def __call__(self, v: float) -> float:
        """Eq. 1 at velocity v in m/s, N (0 at v = 0: sticking is the integrator's business)."""
        if v == 0.0:
            return 0.0
        return self.sliding(v, 1.0 if v > 0.0 else -1.0)

    def breakaway(self, direction: float) -> float:
        """Static friction level in N to overcome to start moving in ``direction`` (+1, -1)."""
        return (self.fc_pos if direction > 0 else self.fc_neg) + self.fs


class LuGreFriction(StribeckFriction):
    """The LuGre model (Canudas de Wit et al. 1995) over the same Stribeck curve.

    A bristle deflection z (m) carries the friction: z' = v - sigma_0 |v| z / g(v), with
    g(v) = F_c(dir) + F_s exp(-(v/v_s)^2) the Stribeck level of the direction of v, and
    F = sigma_0 z + sigma_1 exp(-(v/v_s)^2) z' + F_v v (N). At a constant velocity z settles
    at g(v) sgn(v) / sigma_0, so F is Eq. 1 there (:meth:`steady`); at rest the bristles are
    a spring of stiffness sigma_0 (N/m) damped by sigma_1 (N*s/m): a force below the
    break-away level deflects them (pre-sliding) instead of sticking the piston outright,
    and a slowly rising force breaks away at about F_c + F_s. The damping fades with
    speed (the exp factor) so that it dissipates only in pre-sliding.
    """

    def __init__(self, coulomb_pos: float, coulomb_neg: float, stribeck_force: float,
                 stribeck_velocity: float, viscous: float, stiffness: float,
                 damping: float) -> None:
        super().__init__(coulomb_pos, coulomb_neg, stribeck_force, stribeck_velocity, viscous)
        self.sigma0 = stiffness
        self.sigma1 = damping

    def force(self, v: float, z: float) -> tuple[float, float]:
        """(z' in m/s, friction force in N) at velocity v (m/s) and deflection z (m)."""
        e = math.exp(-v * v * self.inv_vs2)
        g = (self.fc_pos if v > 0.0 else self.fc_neg) + self.fs * e
        zd = v - self.sigma0 * abs(v) * z / g
        return zd, self.sigma0 * z + self.sigma1 * e * zd + self.fv * v

    def transition(self, z: float, v: float, h: float) -> float:
        """z after h (s) at the velocity v (m/s) held: the exact solution of the linear
        z' = v - a z (a = sigma_0 |v| / g(v)), stable for any step and stiffness."""
        if v == 0.0:
            return z
        g = (self.fc_pos if v > 0.0 else self.fc_neg) + self.fs * math.exp(-v * v * self.inv_vs2)
        a = self.sigma0 * abs(v) / g
        zss = math.copysign(g, v) / self.sigma0
        return zss + (z - zss) * math.exp(-a * h)

    def steady(self, v: float) -> float:
        """The friction force (N) once z has settled at the velocity v (m/s): Eq. 1."""
        if v == 0.0:
            return 0.0
        return self.sliding(v, 1.0 if v > 0.0 else -1.0)
