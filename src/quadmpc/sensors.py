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
from numba import njit

from ._nbvec import NB
from .interfaces import Measurement
from .plant import P, Q, V, W
from .so3 import exp_so3, exp_so3_nb, quat_to_rot

__all__ = ["Measurement", "ObservationNoise", "NO_NOISE", "TABLE6", "SEC41", "Sensor",
           "SampledTorqueNoise", "rng_streams", "measure_nb"]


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

    def amplitudes(self):
        """The five amplitudes as an array, in the order of :data:`quadmpc.interfaces.CHANNELS`."""
        return np.array([self.position, self.velocity, self.acceleration, self.attitude, self.rate],
                        dtype=float)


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
        # 15 uniforms per measured step, in this order; the compiled loop draws the whole
        # flight's block at once from the same generator (row k = step k, C order)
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


# ---------------------------------------------------------------------------------------
# Compiled form (numba): Sensor.measure with the step's 15 uniforms drawn beforehand.
# ---------------------------------------------------------------------------------------
@njit(**NB)
def measure_nb(x, a_true, R, e, noisy, amp, mb):
    """:meth:`Sensor.measure` into the :class:`~quadmpc.interfaces.MeasurementBuffers` ``mb``.

    ``x`` the state (17,), ``a_true`` (3,) its kinematic acceleration, ``R`` (3, 3) its
    attitude, ``e`` (15,) the step's uniforms in [-1, 1] (read only if ``noisy``), ``amp`` (5,)
    the amplitudes of :class:`ObservationNoise`. ``mb.valid`` is left as it is.
    """
    if not noisy:
        for i in range(3):
            mb.p_W[i], mb.v_W[i], mb.a_W[i], mb.w_B[i] = x[i], x[3 + i], a_true[i], x[10 + i]
        mb.R_WB[:, :] = R
        return
    for i in range(3):
        mb.p_W[i] = x[i] + amp[0] * e[i]
        mb.v_W[i] = x[3 + i] + amp[1] * e[3 + i]
        mb.a_W[i] = a_true[i] + amp[2] * e[6 + i]
        mb.w_B[i] = x[10 + i] + amp[4] * e[12 + i]
    Ex = np.empty((3, 3))
    exp_so3_nb(amp[3] * e[9], amp[3] * e[10], amp[3] * e[11], Ex)
    for i in range(3):
        for j in range(3):
            mb.R_WB[i, j] = R[i, 0] * Ex[0, j] + R[i, 1] * Ex[1, j] + R[i, 2] * Ex[2, j]
