"""The 4-way proportional valve: voltage -> spool -> signed orifice area, and its inverse.

Spool position ``y`` is normalised to [-1, 1] (full travel); 5 V is the null.
The spool follows its command through a second-order lag (natural frequency
``valve_bandwidth_hz``, damping ``valve_damping``; the MPYE-5-M5 has a cut-off
of roughly 100-125 Hz). Around the null an overlap (``valve_dead_band``, a
fraction of travel) closes both paths; beyond it the area grows linearly to
``valve_max_area``.

The force controller owns the inverse map (area -> voltage) below, which
compensates the dead band so that a commanded area is the area obtained at
steady spool position.
"""

import math

NULL_VOLTAGE = 5.0
VOLTAGE_SPAN = 5.0  # volts from null to full spool travel
V_MIN, V_MAX = 0.0, 10.0


def voltage_to_spool_command(voltage: float) -> float:
    """Normalised spool command in [-1, 1] for an input voltage in V (clipped to 0-10 V)."""
    v = min(max(voltage, V_MIN), V_MAX)
    return (v - NULL_VOLTAGE) / VOLTAGE_SPAN


def spool_to_area(y: float, max_area: float, dead_band: float) -> float:
    """Signed orifice area in m^2 for a normalised spool position ``y`` (dead band as a
    fraction of travel, saturation at ``max_area``, m^2)."""
    a = abs(y)
    if a <= dead_band:
        return 0.0
    frac = min((a - dead_band) / (1.0 - dead_band), 1.0)
    return math.copysign(frac * max_area, y)


def area_to_voltage(u: float, max_area: float, dead_band: float, null_offset: float = 0.0,
                    max_area_neg: float | None = None) -> float:
    """Inverse valve map: the voltage (V) whose steady spool position gives area ``u`` (m^2).

    u is saturated to max_area (u > 0) or -max_area_neg (u < 0; default: max_area, a valve
    whose two directions flow alike); u = 0 gives exactly the null, 5 V + ``null_offset``.
    """
    if u == 0.0:
        return NULL_VOLTAGE + null_offset
    full = max_area if u > 0.0 or max_area_neg is None else max_area_neg
    frac = min(abs(u) / full, 1.0)
    y = dead_band + (1.0 - dead_band) * frac
    return NULL_VOLTAGE + null_offset + math.copysign(y, u) * VOLTAGE_SPAN


class SpoolDynamics:
    """Second-order spool lag y'' + 2 zeta w y' + w^2 y = w^2 y_cmd, discretised exactly.

    The command is held constant over each step (zero-order hold), so the update
    is the exact transition of the linear system; the spool is stopped at its
    mechanical travel, +-1.
    """

    def __init__(self, bandwidth_hz: float, damping: float, dt: float) -> None:
        from .linear import zoh_discretize
        w = 2.0 * math.pi * bandwidth_hz
        a = [[0.0, 1.0], [-w * w, -2.0 * damping * w]]
        b = [0.0, w * w]
        (self.p11, self.p12, self.p21, self.p22), (self.g1, self.g2) = zoh_discretize(a, b, dt)
        self.y = 0.0
        self.yd = 0.0

    def reset(self, y: float = 0.0) -> None:
        """At rest at the normalised position ``y``."""
        self.y = y
        self.yd = 0.0

    def step(self, y_cmd: float) -> float:
        """Advance one step of ``dt`` s with the command ``y_cmd`` held; the new position."""
        y, yd = self.y, self.yd
        y_new = self.p11 * y + self.p12 * yd + self.g1 * y_cmd
        yd_new = self.p21 * y + self.p22 * yd + self.g2 * y_cmd
        if y_new > 1.0:
            y_new, yd_new = 1.0, min(yd_new, 0.0)
        elif y_new < -1.0:
            y_new, yd_new = -1.0, max(yd_new, 0.0)
        self.y, self.yd = y_new, yd_new
        return y_new


def spool_to_paths(y: float, max_area: float, dead_band: float, exponent: float, leak: float,
                   gain_pos: float, gain_neg: float) -> tuple[float, float, float, float]:
    """The four metering areas (m^2) of a real valve at the normalised spool position ``y``:
    (supply -> a, a -> exhaust, supply -> b, b -> exhaust).

    Beyond the dead band a path opens as ``max_area * frac ** exponent`` (``frac``: the
    opening beyond the dead band as a fraction of what is left of the travel, as in
    :func:`spool_to_area`), times ``gain_pos`` for the paths a positive spool opens
    (supply -> a, b -> exhaust) and ``gain_neg`` for the others; every path, open or
    closed, leaks through the spool clearance with the area ``leak``. With exponent 1,
    no leak and unit gains the open pair is :func:`spool_to_area`'s area.
    """
    a = abs(y)
    if a <= dead_band:
        return leak, leak, leak, leak
    frac = min((a - dead_band) / (1.0 - dead_band), 1.0)
    if y > 0.0:
        opening = max_area * frac ** exponent * gain_pos
        return leak + opening, leak, leak, leak + opening
    opening = max_area * frac ** exponent * gain_neg
    return leak, leak + opening, leak + opening, leak
