"""Friction: the true plant's law (Eq. 1, asymmetric) and the controller's model (Eq. 2-4).

Sign convention: friction is the force opposing motion, so it is subtracted on
the force side of M x'' = F_act + M g cos(theta) - F_friction.
"""

import math


def sat1(v):
    """Eq. 3: 1 for v > 0, else 0."""
    return 1.0 if v > 0.0 else 0.0


def sat2(v):
    """Eq. 4: -1 for v < 0, else 0."""
    return -1.0 if v < 0.0 else 0.0


def model_friction(v, fv, fcpos, fcneg):
    """Eq. 2: F_f = F_v v + F_cpos sat1 + F_cneg sat2 (the controller's model)."""
    return fv * v + fcpos * sat1(v) + fcneg * sat2(v)


class StribeckFriction:
    """Eq. 1 with direction-dependent Coulomb levels, for the true plant.

    F(v) = F_c(dir) sgn(v) + F_s exp(-(v/v_s)^2) sgn(v) + F_v v. The break-away
    (static) level in a direction is F_c(dir) + F_s. Sticking at v = 0 is
    handled by the plant's integrator, which uses ``breakaway``.
    """

    def __init__(self, coulomb_pos, coulomb_neg, stribeck_force, stribeck_velocity, viscous):
        self.fc_pos = coulomb_pos
        self.fc_neg = coulomb_neg
        self.fs = stribeck_force
        self.inv_vs2 = 1.0 / (stribeck_velocity * stribeck_velocity)
        self.fv = viscous

    def sliding(self, v, direction):
        """Friction while sliding in ``direction`` (+1 or -1); continuous in v."""
        fc = self.fc_pos if direction > 0 else self.fc_neg
        return direction * (fc + self.fs * math.exp(-v * v * self.inv_vs2)) + self.fv * v

    def __call__(self, v):
        """Eq. 1 at velocity v (0 at v = 0; sticking is the integrator's business)."""
        if v == 0.0:
            return 0.0
        return self.sliding(v, 1.0 if v > 0.0 else -1.0)

    def breakaway(self, direction):
        """Static friction level to overcome to start moving in ``direction``."""
        return (self.fc_pos if direction > 0 else self.fc_neg) + self.fs
