"""Observation errors and the random torque disturbance of Sec. 4.

* Table 6 (Sec. 4.2.4): position 0.05 m, velocity 0.05 m/s, acceleration 0.03 m/s^2,
  attitude 0.02 rad, angular rate 0.01 rad/s.
* Sec. 4.1: amplitude 0.1 on attitude (rad) and angular rate (rad/s), and a torque
  disturbance of white noise re-sampled every 0.2 s with an amplitude of 20 % of the
  controller's normal operating torque.

Each error is drawn uniformly within +-amplitude, independently per axis and per
sample (docs/design/sensors-and-disturbances.md "Observation errors"). The attitude error is a rotation
vector in the body frame: ``R_meas = R exp(hat(delta))``. The acceleration the
controller sees is the world-frame kinematic acceleration plus its error.

Sensor faults (:mod:`quadmpc.faults`: stuck, garbage, delayed, off) act on the measurement
after its errors, in :meth:`Sensor.measure` (the readable form) and in
:func:`sensor_faults_nb` (the compiled loop's); docs/design/guard-and-faults.md "What a fault does".
"""
from __future__ import annotations


import numpy as np
from numba import njit

from ._nbvec import NB, copy_into, fill
from .faults import DELAYED, GARBAGE, GARBAGE_DRAWS, GARBAGE_SCALE, OFF, STUCK, fault_tables
from .interfaces import CHANNELS, NO_NOISE, SEC41, TABLE6, Measurement, ObservationNoise
from .plant import P, Q, V, W
from .so3 import exp_so3, exp_so3_tuple, quat_to_rot

__all__ = ["Measurement", "ObservationNoise", "NO_NOISE", "TABLE6", "SEC41", "Sensor",
           "SampledTorqueNoise", "rng_streams", "measure_nb", "sensor_faults_nb", "GARBAGE_DRAWS",
           "garbage_stream", "pack_measurement"]

_WIDTH = 9
"""Values per channel in the packed form (the attitude's 9; the others use 3)."""




def rng_streams(seed, n):
    """``n`` independent generators from one seed (a stream per random source, so adding
    one source never shifts the draws of another)."""
    return [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(n)]


def garbage_stream(seed):
    """The generator of a flight's garbage values: the third stream of ``seed``
    (:func:`rng_streams`; the first is the observation errors', the second the torque noise's)."""
    return rng_streams(seed, 3)[2]


def pack_measurement(p, v, a, R, w, out=None):
    """The five channels as a (5, 9) array (p, v, a and w in the first 3 columns, R row by row)."""
    out = np.zeros((len(CHANNELS), _WIDTH)) if out is None else out
    out[0, :3], out[1, :3], out[2, :3], out[3], out[4, :3] = p, v, a, np.asarray(R).reshape(9), w
    return out


class Sensor:
    """Turns the true state into a :class:`Measurement` with seeded uniform errors and,
    optionally, sensor faults.

    Parameters
    ----------
    noise : ObservationNoise
    rng : numpy Generator of the observation errors
    faults : sequence of Fault or str, optional
        Sensor faults (:mod:`quadmpc.faults`; motor faults are the plant's and ignored here).
    dt : float, s
        The attitude step, which turns fault times into steps (``t = k dt``).
    garbage_rng : numpy Generator, optional
        Of the garbage values (default :func:`garbage_stream` of seed 0).
    """

    def __init__(self, noise=NO_NOISE, rng=None, faults=(), dt=5e-3, garbage_rng=None):
        self.noise = noise
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.dt = float(dt)
        tab = fault_tables([f for f in faults or () if getattr(f, "is_sensor", True)], self.dt)
        self.faults = tab if len(tab.s_unit) else None
        if self.faults is not None:
            self.garbage_rng = garbage_rng if garbage_rng is not None else garbage_stream(0)
            self._hold = np.zeros((len(CHANNELS), _WIDTH))
            self._ring = np.zeros((tab.n_ring, len(CHANNELS), _WIDTH))

    def measure(self, t, x, a_true):
        R = quat_to_rot(x[Q])
        p, v, w, a = x[P].copy(), x[V].copy(), x[W].copy(), np.array(a_true, dtype=float)
        n = self.noise
        if not n.is_zero:
            # 15 uniforms per measured step, in this order; the compiled loop draws the whole
            # flight's block at once from the same generator (row k = step k, C order)
            e = self.rng.uniform(-1.0, 1.0, size=15)
            p, v, a = p + n.position * e[0:3], v + n.velocity * e[3:6], a + n.acceleration * e[6:9]
            R, w = R @ exp_so3(n.attitude * e[9:12]), w + n.rate * e[12:15]
        if self.faults is None:
            return Measurement(t, p, v, a, R, w)
        return self._faulty(int(round(t / self.dt)), t, pack_measurement(p, v, a, R, w))

    def _faulty(self, k, t, vals):
        """The measurement ``vals`` (packed) of step ``k`` with the active faults applied."""
        tab = self.faults
        g = self.garbage_rng.uniform(-1.0, 1.0, size=GARBAGE_DRAWS) if tab.garbage else None
        self._ring[k % tab.n_ring] = vals     # what a delayed channel reads later
        if k == 0:
            self._hold[:] = vals
        out, valid = vals.copy(), np.ones(len(CHANNELS), dtype=bool)
        for c, kind, k0, k1, d in zip(tab.s_unit, tab.s_kind, tab.s_k0, tab.s_k1, tab.s_delay):
            if not k0 <= k < k1:
                continue
            if kind == STUCK:           # the last value it gave
                out[c] = self._hold[c]
            elif kind == DELAYED:       # the value of d steps ago (of step 0 before that)
                out[c] = self._ring[max(k - d, 0) % tab.n_ring, c]
            elif kind == OFF:
                out[c], valid[c] = np.nan, False
            elif kind == GARBAGE:
                u = g[4 * c:4 * c + 4]
                if u[0] < 0.0:
                    out[c] = np.nan
                elif c == 3:            # the attitude: a random rotation
                    out[c] = exp_so3(GARBAGE_SCALE[c] * u[1:4]).reshape(9)
                else:
                    out[c, :3] = GARBAGE_SCALE[c] * u[1:4]
        self._hold[:] = out
        return Measurement(t, out[0, :3].copy(), out[1, :3].copy(), out[2, :3].copy(), out[3].reshape(3, 3).copy(),
                           out[4, :3].copy(), valid)


class SampledTorqueNoise:
    """Sec. 4.1's torque disturbance: uniform white noise, held for ``period`` seconds.

    Parameters
    ----------
    amplitude : (3,) N m
        Per-axis amplitude (20 % of the normal operating torque, see
        :func:`quadmpc.scenarios` and docs/design/sensors-and-disturbances.md "Torque disturbance").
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

    def many(self, ts):
        """The torque at each time of the array ``ts`` (..., 3): ``__call__`` elementwise."""
        ts = np.asarray(ts, dtype=float)
        k = np.clip(np.trunc(ts / self.period), 0, len(self.samples) - 1).astype(np.int64)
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
        copy_into(mb.R_WB, R)
        return
    for i in range(3):
        mb.p_W[i] = x[i] + amp[0] * e[i]
        mb.v_W[i] = x[3 + i] + amp[1] * e[3 + i]
        mb.a_W[i] = a_true[i] + amp[2] * e[6 + i]
        mb.w_B[i] = x[10 + i] + amp[4] * e[12 + i]
    Ex = exp_so3_tuple(amp[3] * e[9], amp[3] * e[10], amp[3] * e[11])     # row by row
    for i in range(3):
        for j in range(3):
            mb.R_WB[i, j] = R[i, 0] * Ex[j] + R[i, 1] * Ex[3 + j] + R[i, 2] * Ex[6 + j]


@njit(**NB)
def sensor_faults_nb(k, mb, tab, hold, ring, g, work):
    """:meth:`Sensor._faulty` in place on the :class:`~quadmpc.interfaces.MeasurementBuffers`
    ``mb`` (step ``k``'s measurement with its errors; ``mb.valid`` is set): ``tab`` the
    :class:`~quadmpc.faults.FaultTables`, ``hold`` (5, 9) the last values given, ``ring``
    (n_ring, 5, 9) the past measurements, ``g`` (20,) the step's garbage uniforms, ``work``
    (2, 5, 9) scratch."""
    vals = work[0]
    for i in range(3):
        vals[0, i], vals[1, i], vals[2, i], vals[4, i] = mb.p_W[i], mb.v_W[i], mb.a_W[i], mb.w_B[i]
        for j in range(3):
            vals[3, 3 * i + j] = mb.R_WB[i, j]
    for c in (0, 1, 2, 4):
        for i in range(3, 9):
            vals[c, i] = 0.0
    copy_into(ring[k % tab.n_ring], vals)
    if k == 0:
        copy_into(hold, vals)
    out = work[1]
    copy_into(out, vals)
    for c in range(5):
        mb.valid[c] = 1.0
    for f in range(len(tab.s_unit)):
        if not (tab.s_k0[f] <= k < tab.s_k1[f]):
            continue
        c, kind = tab.s_unit[f], tab.s_kind[f]
        if kind == STUCK:
            copy_into(out[c], hold[c])
        elif kind == DELAYED:
            copy_into(out[c], ring[max(k - tab.s_delay[f], 0) % tab.n_ring, c])
        elif kind == OFF:
            fill(out[c], np.nan)
            mb.valid[c] = 0.0
        elif kind == GARBAGE:
            if g[4 * c] < 0.0:
                fill(out[c], np.nan)
            elif c == 3:
                s = GARBAGE_SCALE[3]
                E = exp_so3_tuple(s * g[13], s * g[14], s * g[15])
                for i in range(9):
                    out[3, i] = E[i]
            else:
                for i in range(3):
                    out[c, i] = GARBAGE_SCALE[c] * g[4 * c + 1 + i]
    copy_into(hold, out)
    for i in range(3):
        mb.p_W[i], mb.v_W[i], mb.a_W[i], mb.w_B[i] = out[0, i], out[1, i], out[2, i], out[4, i]
        for j in range(3):
            mb.R_WB[i, j] = out[3, 3 * i + j]
