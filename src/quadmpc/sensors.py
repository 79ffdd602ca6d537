"""Observation errors and the random torque disturbance of Sec. 4.

* Table 6 (Sec. 4.2.4): position 0.05 m, velocity 0.05 m/s, acceleration 0.03 m/s^2,
  attitude 0.02 rad, angular rate 0.01 rad/s.
* Sec. 4.1: amplitude 0.1 on attitude (rad) and angular rate (rad/s), and a torque
  disturbance of white noise re-sampled every 0.2 s with an amplitude of 20 % of the
  controller's normal operating torque.

Each error is drawn uniformly within +-amplitude, independently per axis and per
sample (docs/design.md "Observation errors"). The attitude error is a rotation
vector in the body frame: ``R_meas = R exp(hat(delta))``. The acceleration the
controller sees is the world-frame kinematic acceleration plus its error.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .plant import P, Q, V, W
from .so3 import exp_so3, quat_to_rot

__all__ = ["Measurement", "ObservationNoise", "NO_NOISE", "TABLE6", "SEC41", "Sensor",
           "SampledTorqueNoise", "rng_streams"]


@dataclass(frozen=True)
class Measurement:
    """What a controller sees at time ``t`` (possibly noisy).

    Attributes
    ----------
    t : float, s
    p, v, a : (3,) world frame, m, m/s, m/s^2
    R : (3, 3) body-to-world rotation
    w : (3,) body rates in the body frame, rad/s
    """

    t: float
    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    R: np.ndarray
    w: np.ndarray


@dataclass(frozen=True)
class ObservationNoise:
    """Amplitudes of uniform observation errors (each field: +-amplitude per axis).

    Attributes
    ----------
    position : float, m
    velocity : float, m/s
    acceleration : float, m/s^2
    attitude : float, rad (rotation vector in the body frame)
    rate : float, rad/s
    """

    position: float = 0.0
    velocity: float = 0.0
    acceleration: float = 0.0
    attitude: float = 0.0
    rate: float = 0.0

    def __post_init__(self):
        for k in ("position", "velocity", "acceleration", "attitude", "rate"):
            val = getattr(self, k)
            if not (np.isfinite(val) and val >= 0):
                raise ValueError(f"noise {k}: must be a finite amplitude >= 0, got {val}")

    @property
    def is_zero(self):
        return not any((self.position, self.velocity, self.acceleration, self.attitude, self.rate))


NO_NOISE = ObservationNoise()
TABLE6 = ObservationNoise(0.05, 0.05, 0.03, 0.02, 0.01)
"""Table 6 (Sec. 4.2.4)."""
SEC41 = ObservationNoise(attitude=0.1, rate=0.1)
"""Sec. 4.1: 'observation errors with an amplitude of 0.1' on attitude and angular rate."""


def rng_streams(seed, n):
    """``n`` independent generators from one seed (a stream per random source, so adding
    one source never shifts the draws of another)."""
    return [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(n)]


class Sensor:
    """Turns the true state into a :class:`Measurement` with seeded uniform errors."""

    def __init__(self, noise=NO_NOISE, rng=None):
        self.noise = noise
        self.rng = rng if rng is not None else np.random.default_rng(0)

    def measure(self, t, x, a_true):
        R = quat_to_rot(x[Q])
        p, v, w, a = x[P].copy(), x[V].copy(), x[W].copy(), np.array(a_true, dtype=float)
        n = self.noise
        if n.is_zero:
            return Measurement(t, p, v, a, R, w)
        e = self.rng.uniform(-1.0, 1.0, size=15)
        return Measurement(
            t,
            p + n.position * e[0:3],
            v + n.velocity * e[3:6],
            a + n.acceleration * e[6:9],
            R @ exp_so3(n.attitude * e[9:12]),
            w + n.rate * e[12:15],
        )


class SampledTorqueNoise:
    """Sec. 4.1's torque disturbance: uniform white noise, held for ``period`` seconds.

    Parameters
    ----------
    amplitude : (3,) N m
        Per-axis amplitude (20 % of the normal operating torque, see
        :func:`quadmpc.scenarios` and docs/design.md "Torque disturbance").
    period : float, s
    t_final : float, s
        Samples are drawn up front for ``[0, t_final]`` so the disturbance is a pure
        function of time (RK4 evaluates it at intermediate times).
    rng : numpy Generator
    """

    def __init__(self, amplitude, period=0.2, t_final=20.0, rng=None):
        rng = rng if rng is not None else np.random.default_rng(0)
        self.amplitude = np.asarray(amplitude, dtype=float)
        self.period = float(period)
        n = int(np.ceil(t_final / period)) + 2
        self.samples = self.amplitude * rng.uniform(-1.0, 1.0, size=(n, 3))

    def __call__(self, t):
        k = min(max(int(t / self.period), 0), len(self.samples) - 1)
        return self.samples[k]
