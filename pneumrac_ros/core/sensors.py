"""Sensor model: what the position potentiometer and the pressure transducers give.

Position: the potentiometer signal carries mains pick-up (60 Hz and 180 Hz, as
the paper's error spectrum shows) on top of the true position. The velocity is
the paper's *analog* differentiating filter, ``w s / (s + w)`` with w at 33 Hz
(20 dB/decade roll-off), applied to that signal at the physics rate, so the
mains pick-up reaches the velocity as it would on the bench. At each sample the
ADC adds white noise and quantises. The acceleration is the paper's *digital*
differentiating filter (30 Hz) applied to the sampled velocity.

Every noise source is off when ``sensor_noise`` is false; a seed fixes the
random sequence (drawn in blocks, so runs are reproducible and fast).

A bench's sensors also read wrong in ways that are not noise (each off by default, so
the sensors above are unchanged): an offset and a scale error of the potentiometer
(on the signal the velocity filter differentiates too) and of each pressure
transducer, and white noise of the velocity channel itself (``velocity_noise_std``,
drawn from a stream of its own so the other channels' noise is the same with it or
without). The sample delay (``sensor_delay_samples``) is the plant's: it holds whole
samples back.
"""

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .plant import PlantParams

_BLOCK = 4096


class FirstOrderDifferentiator:
    """y = w s/(s + w) x, discretised exactly for x linear over each update (first-order hold).

    State z is the low-passed input, z' = w (x - z), and y = w (x - z). For
    x(t) = x0 + c t over a step: z1 = x1 - c/w + (z0 - x0 + c/w) exp(-w dt),
    so a ramp gives its slope exactly, without the half-step lag of a
    zero-order hold.
    """

    def __init__(self, cutoff_hz: float, dt: float) -> None:
        self.w = 2.0 * math.pi * cutoff_hz
        self.dt = dt
        self.alpha = math.exp(-self.w * dt)
        self.z = 0.0
        self.x_prev = 0.0

    def reset(self, x0: float) -> None:
        """At rest on the input value ``x0``."""
        self.z = x0  # no output transient from a non-zero initial value
        self.x_prev = x0

    def update(self, x: float) -> float:
        """Feed the next input sample; returns the derivative estimate (input unit per s)."""
        lag = (x - self.x_prev) / (self.w * self.dt)
        self.z = x - lag + (self.z - self.x_prev + lag) * self.alpha
        self.x_prev = x
        return self.w * (x - self.z)


def quantize(value: float, step: float) -> float:
    """``value`` rounded to the nearest multiple of ``step`` (ties to even); step 0: as is."""
    return round(value / step) * step if step > 0.0 else value


class SensorModel:
    """Potentiometer with analog velocity filter, digital acceleration filter, pressure transducers.

    ``p`` is the plant's typed parameters (:class:`.plant.PlantParams`); ``dt_physics``
    and ``dt_sample`` are the physics step and the sample period, s.
    """

    def __init__(self, p: 'PlantParams', dt_physics: float, dt_sample: float) -> None:
        on = p.sensor_noise
        self.mains60 = p.mains_noise_60hz if on else 0.0
        self.mains180 = p.mains_noise_180hz if on else 0.0
        self.pos_std = p.position_noise_std if on else 0.0
        self.pos_q = p.position_quantization if on else 0.0
        self.p_std = p.pressure_noise_std if on else 0.0
        self.p_q = p.pressure_quantization if on else 0.0
        self.seed = p.noise_seed
        self.vel_std = p.velocity_noise_std if on else 0.0
        # calibration errors (not noise: on whatever sensor_noise says)
        self.pos_cal = p.position_sensor_offset != 0.0 or p.position_sensor_gain_error != 0.0
        self.pos_gain = 1.0 + p.position_sensor_gain_error
        self.pos_off = p.position_sensor_offset
        self.p_cal = (p.pressure_a_sensor_offset != 0.0 or p.pressure_a_sensor_gain_error != 0.0
                      or p.pressure_b_sensor_offset != 0.0 or p.pressure_b_sensor_gain_error != 0.0)
        self.pa_gain = 1.0 + p.pressure_a_sensor_gain_error
        self.pa_off = p.pressure_a_sensor_offset
        self.pb_gain = 1.0 + p.pressure_b_sensor_gain_error
        self.pb_off = p.pressure_b_sensor_offset
        self.vel = FirstOrderDifferentiator(p.velocity_filter_hz, dt_physics)
        self.acc = FirstOrderDifferentiator(p.acceleration_filter_hz, dt_sample)
        # fixed phases of the mains pick-up, from the seed
        phases = np.random.default_rng(self.seed).uniform(0.0, 2.0 * math.pi, 2)
        self.ph60, self.ph180 = float(phases[0]), float(phases[1])
        self.w60 = 2.0 * math.pi * 60.0
        self.w180 = 2.0 * math.pi * 180.0
        self.reset(0.0, 0.0, 0.0)

    def velocity_noise_peak(self) -> float:
        """The largest velocity (m/s) the sensors report for a piston at rest: the mains
        pick-up through the analog differentiator, w_m A |w / (j w_m + w)| at 60 and 180 Hz
        added, and 3 sigma of the velocity channel's own noise. What a dead zone on e'
        must exceed not to adapt on noise (mrac_controller's e1_dead_zone)."""
        w = self.vel.w
        peak = 0.0
        for amp, wm in ((self.mains60, self.w60), (self.mains180, self.w180)):
            peak += amp * wm * w / math.hypot(wm, w)
        return peak + 3.0 * self.vel_std

    def reset(self, x0: float, t0: float, v0: float = 0.0) -> None:
        """Filters at rest on the signal at position ``x0`` (m) and time ``t0`` (s), velocity
        ``v0`` (m/s); the noise sequence restarts from the seed."""
        self.rng = np.random.default_rng(self.seed)
        self._noise = None
        self._i = _BLOCK
        self.vel_rng = np.random.default_rng([self.seed, 1]) if self.vel_std else None
        self._vel_noise = None
        self._vi = _BLOCK
        self.velocity = v0
        self.vel.reset(self.signal(x0, t0))
        self.acc.reset(v0)
        self.acc_out = 0.0

    def signal(self, x: float, t: float) -> float:
        """The potentiometer signal in metres: the true position (as the miscalibrated
        potentiometer reads it) plus mains pick-up."""
        if self.pos_cal:
            x = x * self.pos_gain + self.pos_off
        if self.mains60 == 0.0 and self.mains180 == 0.0:
            return x
        return (x + self.mains60 * math.sin(self.w60 * t + self.ph60)
                + self.mains180 * math.sin(self.w180 * t + self.ph180))

    def analog(self, x: float, t: float) -> None:
        """Advance the analog velocity filter by one physics step with the true position x at t."""
        self.velocity = self.vel.update(self.signal(x, t))

    def _white(self):
        if self._i >= _BLOCK:
            self._noise = self.rng.standard_normal((_BLOCK, 3)).tolist()
            self._i = 0
        row = self._noise[self._i]
        self._i += 1
        return row

    def _white_velocity(self) -> float:
        if self._vi >= _BLOCK:
            self._vel_noise = self.vel_rng.standard_normal(_BLOCK).tolist()
            self._vi = 0
        value = self._vel_noise[self._vi]
        self._vi += 1
        return value

    def sample(self, x: float, t: float, pa: float, pb: float) -> tuple[float, float, float, float, float]:
        """One sample at time t (s) of the true position x (m) and pressures pa, pb (Pa abs):
        (x, xdot, xddot, pa, pb) as the controller receives them (m, m/s, m/s^2, Pa, Pa)."""
        n = self._white()
        xs = quantize(self.signal(x, t) + self.pos_std * n[0], self.pos_q)
        v = self.velocity
        if self.vel_std:
            v = v + self.vel_std * self._white_velocity()
        a = self.acc.update(v)
        if self.p_cal:
            pa = pa * self.pa_gain + self.pa_off
            pb = pb * self.pb_gain + self.pb_off
        pas = quantize(pa + self.p_std * n[1], self.p_q)
        pbs = quantize(pb + self.p_std * n[2], self.p_q)
        return xs, v, a, pas, pbs
