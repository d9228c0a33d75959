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
"""

import math

import numpy as np

_BLOCK = 4096


class FirstOrderDifferentiator:
    """y = w s/(s + w) x, discretised exactly for x linear over each update (first-order hold).

    State z is the low-passed input, z' = w (x - z), and y = w (x - z). For
    x(t) = x0 + c t over a step: z1 = x1 - c/w + (z0 - x0 + c/w) exp(-w dt),
    so a ramp gives its slope exactly, without the half-step lag of a
    zero-order hold.
    """

    def __init__(self, cutoff_hz, dt):
        self.w = 2.0 * math.pi * cutoff_hz
        self.dt = dt
        self.alpha = math.exp(-self.w * dt)
        self.z = 0.0
        self.x_prev = 0.0

    def reset(self, x0):
        self.z = x0  # no output transient from a non-zero initial value
        self.x_prev = x0

    def update(self, x):
        lag = (x - self.x_prev) / (self.w * self.dt)
        self.z = x - lag + (self.z - self.x_prev + lag) * self.alpha
        self.x_prev = x
        return self.w * (x - self.z)


def quantize(value, step):
    return round(value / step) * step if step > 0.0 else value


class SensorModel:
    """Potentiometer with analog velocity filter, digital acceleration filter, pressure transducers."""

    def __init__(self, p, dt_physics, dt_sample):
        on = p['sensor_noise']
        self.mains60 = p['mains_noise_60hz'] if on else 0.0
        self.mains180 = p['mains_noise_180hz'] if on else 0.0
        self.pos_std = p['position_noise_std'] if on else 0.0
        self.pos_q = p['position_quantization'] if on else 0.0
        self.p_std = p['pressure_noise_std'] if on else 0.0
        self.p_q = p['pressure_quantization'] if on else 0.0
        self.seed = p['noise_seed']
        self.vel = FirstOrderDifferentiator(p['velocity_filter_hz'], dt_physics)
        self.acc = FirstOrderDifferentiator(p['acceleration_filter_hz'], dt_sample)
        # fixed phases of the mains pick-up, from the seed
        phases = np.random.default_rng(self.seed).uniform(0.0, 2.0 * math.pi, 2)
        self.ph60, self.ph180 = float(phases[0]), float(phases[1])
        self.w60 = 2.0 * math.pi * 60.0
        self.w180 = 2.0 * math.pi * 180.0
        self.reset(0.0, 0.0, 0.0)

    def reset(self, x0, t0, v0=0.0):
        self.rng = np.random.default_rng(self.seed)
        self._noise = None
        self._i = _BLOCK
        self.velocity = v0
        self.vel.reset(self.signal(x0, t0))
        self.acc.reset(v0)
        self.acc_out = 0.0

    def signal(self, x, t):
        """The potentiometer signal in metres: true position plus mains pick-up."""
        if self.mains60 == 0.0 and self.mains180 == 0.0:
            return x
        return (x + self.mains60 * math.sin(self.w60 * t + self.ph60)
                + self.mains180 * math.sin(self.w180 * t + self.ph180))

    def analog(self, x, t):
        """Advance the analog velocity filter by one physics step with the true position x at t."""
        self.velocity = self.vel.update(self.signal(x, t))

    def _white(self):
        if self._i >= _BLOCK:
            self._noise = self.rng.standard_normal((_BLOCK, 3)).tolist()
            self._i = 0
        row = self._noise[self._i]
        self._i += 1
        return row

    def sample(self, x, t, pa, pb):
        """One sample at time t: (x, xdot, xddot, pa, pb) as the controller receives them."""
        n = self._white()
        xs = quantize(self.signal(x, t) + self.pos_std * n[0], self.pos_q)
        v = self.velocity
        a = self.acc.update(v)
        pas = quantize(pa + self.p_std * n[1], self.p_q)
        pbs = quantize(pb + self.p_std * n[2], self.p_q)
        return xs, v, a, pas, pbs
