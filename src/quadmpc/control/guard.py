"""Beyond the paper: every controller checks its measurements before it uses them.

The paper's controllers take Table 6's channels as they come. A faulty sensor (stuck, garbage,
off, :mod:`quadmpc.faults`) would feed them a wrong or missing value. The guard, run by every
controller at the attitude rate before anything else, decides per channel whether the value
is usable and, if not, replaces it by a prediction; it stops the flight (a named status,
:func:`~quadmpc.interfaces.sensor_fault_status`) once a channel the controller needs has been
predicted too long. docs/design/guard-and-faults.md "The guard" gives the choices and their measurements.

Per step and channel, in this order (each prediction uses the values already decided):

* rate: w_pred = w_prev + dt J^-1 (tau - w_prev x J w_prev), Eq. (22) with the torque of the
  motor speeds the controller's motor model predicts (trapezoid over the step);
* attitude: R_pred = R_prev exp(dt (w_prev + w) / 2) (the gyro carries the attitude);
* acceleration: a_pred = a_prev + (a_model - a_model_prev), a_model = T R z_b / m - g z_w of
  the predicted motor speeds (the thrust model, the last measured residual such as an external
  force held);
* velocity: v_pred = v_prev + dt (a_prev + a) / 2;  position: p_pred = p_prev + dt (v_prev + v) / 2.

A value is **rejected** when it did not arrive (``valid`` False: "off"), is not finite
("garbage"), repeats the previous raw value bit for bit although the prediction moved
("stuck"), or lies farther from the prediction than its gate ("garbage"); the gate grows with
the time the channel has been predicted (``gate + gate_rate * t_predicted``), so a channel
that comes back after a long outage is taken again. A delayed channel is not detected: it
is smooth and plausible, so the controller flies on with it ("degrade").

A rejection is not always a sensor's fault: a vehicle out of control leaves every prediction
behind. The guard therefore follows the motors' saturation too: a step at which a motor's
predicted speed is within ``saturation_share`` of its range from omega_max or omega_min is
saturated (the speed itself, not the command: with the motor lead a command often sits on a limit
to reach a speed sooner); gaps shorter than ``saturation_gap`` do not end a saturation. A
stop for a channel whose rejection began when the motors had been saturated for
``saturation_lost`` or more names the first cause, ``lost tracking: motors saturated since T s``
(:func:`~quadmpc.interfaces.lost_tracking_status`), not the sensor.

The guard is one compiled function (:func:`guard_nb`), called by the compiled steps and,
from Python, by the readable paths (a numba function is callable from Python; a second
numpy copy would add nothing but a chance to differ). It is idempotent per time: the plan
(20 Hz) and the attitude step of the same instant see the same decision.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit, typeof, types
from numba.experimental import structref

from .._nbvec import NB
from ..interfaces import (CHANNELS, DEFAULT_WEAK, FAULT_KINDS, FAULT_SINCE, KERNEL_OK, MOTOR_FAULT_BASE,
                          SENSOR_FAULT_BASE, ControllerStop, FaultResponse, Measurement, MeasurementBuffers, kernel_status,
                          measurement_buffers)
from ..so3 import exp_so3_nb
from ..vehicle import G
from ..interfaces import LOST_TRACKING_BASE

__all__ = ["GuardSettings", "GuardParams", "GuardState", "MeasurementGuard", "guard_nb", "guard_responses",
           "REASON_OFF", "REASON_GARBAGE", "REASON_STUCK"]

REASON_OFF, REASON_GARBAGE, REASON_STUCK = range(3)
"""Indices of :data:`~quadmpc.interfaces.SENSOR_REASONS`."""

POSITION, VELOCITY, ACCELERATION, ATTITUDE, RATE = range(5)
_INF = math.inf


@dataclass(frozen=True)
class GuardSettings:
    """Gates and prediction limits of the measurement guard, per channel of
    :data:`~quadmpc.interfaces.CHANNELS` (position m, velocity m/s, acceleration m/s^2,
    attitude rad, rate rad/s).

    Attributes
    ----------
    gate : (5,)
        Largest distance from the prediction a value may have (norm; attitude: the angle).
        Twice the noise of Table 6 at 1.5 times its amplitude (a campaign's largest) is
        0.26 m, 0.26 m/s, 0.16 m/s^2, 0.1 rad, 0.05 rad/s; an external force's onset adds
        7 m/s^2 (a campaign's largest force); the gates are 2-6 times these. The rate's gate
        is at least 1.5 times the rate one motor's full torque adds in a step (a failed
        motor the model still counts on: 7.8 rad/s for Table 1's vehicle), so that a motor
        fault is seen as one (below), not as garbage rates.
    gate_rate : (5,)
        Growth of the gate per second of prediction (unit/s).
    max_predict : (5,) s
        How long the controller flies on a prediction of a channel it uses before it stops
        (``inf``: never).
    uses : (5,) bool
        Whether the controller uses the channel after its first step; a channel it does not
        use is still checked and predicted (for the log) but never stops it.
    reaccept_steps : int
        A rejected channel is taken again after this many plausible values in a row (a
        garbage value that happens to fall inside the gate does not end the rejection).
    motor_gain : float, 1/s
        Bandwidth of the momentum observer of the torque residual (0: no motor check).
    motor_stop_share, motor_off_share, motor_fit, motor_min_share, motor_confirm
        The controller stops for a motor fault when the residual is one motor's torque
        missing to at least ``motor_stop_share`` of it (``inf``: never), explains at least
        ``motor_fit`` of the residual's square (cosine^2), with the motor predicted at
        ``motor_min_share`` of its hover thrust or more, for ``motor_confirm`` seconds; the
        status calls the motor "off" from ``motor_off_share`` missing, "weak" below.
    motor_thrust_agree : float
        A motor is also judged by its thrust: the thrust residual (measured acceleration against
        the thrust model, filtered like the torque residual, less its ``motor_thrust_baseline``
        mean) must say the same share of that motor missing as the torque residual, within this
        fraction of it (``inf``: the torque alone decides). A weak motor loses thrust and torque
        together; the air's rotor drag gives a torque residual (mostly a damping of the body
        rates) with a thrust residual several motors' shares large, or none (docs/design/air.md).
    motor_thrust_baseline : float, s
        Time constant of the thrust residual's baseline: an error of the thrust model that
        lasts (a mass or ``k_f`` off by some per cent) is not a motor's.
    weak_share : float
        The share of its thrust the motor faults this controller is described against keep
        (:attr:`fault_responses`: a motor that keeps it is "weak"); by default the fault
        grammar's :data:`~quadmpc.interfaces.DEFAULT_WEAK`.
    saturation_lost : float, s
        A stop for a channel whose rejection began after the motors had been saturated this long
        is named ``lost tracking: motors saturated since T s`` (module docstring; ``inf``: never).
    saturation_gap : float, s
        Steps off the speed limits shorter than this do not end a saturation.
    saturation_share : float
        A motor is saturated within this share of its speed range from a limit.
    """

    gate: tuple = (0.5, 0.5, 12.0, 0.3, 3.0)
    gate_rate: tuple = (0.5, 1.0, 2.0, 0.2, 3.0)
    max_predict: tuple = (2.0, 2.0, 2.0, 2.0, 2.0)
    uses: tuple = (True, True, True, True, True)
    reaccept_steps: int = 3
    motor_gain: float = 20.0
    motor_stop_share: float = 0.6
    motor_off_share: float = 0.6
    motor_fit: float = 0.8
    motor_min_share: float = 0.25
    motor_confirm: float = 0.1
    motor_thrust_agree: float = 0.5
    motor_thrust_baseline: float = 1.0
    weak_share: float = DEFAULT_WEAK
    saturation_lost: float = 1.0
    saturation_gap: float = 0.1
    saturation_share: float = 0.02

    def __post_init__(self):
        for name in ("gate", "gate_rate", "max_predict", "uses"):
            v = getattr(self, name)
            if len(v) != len(CHANNELS):
                raise ValueError(f"guard {name}: expected {len(CHANNELS)} values (one per channel), got {v!r}")
        for name, lo in (("gate", 0.0), ("gate_rate", -1.0), ("max_predict", -1.0)):
            for x in getattr(self, name):
                if not (x > lo) or math.isnan(x):
                    raise ValueError(f"guard {name}: must be {'> 0' if lo == 0 else '>= 0'}, got {getattr(self, name)!r}")
        if not 0.0 < self.weak_share < 1.0:
            raise ValueError(f"guard weak_share: must be a share of thrust between 0 and 1, got {self.weak_share!r}")
        for name in ("saturation_lost", "saturation_gap", "saturation_share", "motor_thrust_agree",
                     "motor_thrust_baseline"):
            x = getattr(self, name)
            if isinstance(x, bool) or not isinstance(x, (int, float)) or not x > 0:
                raise ValueError(f"guard {name}: must be a positive number, got {x!r}")


class GuardParams(NamedTuple):
    """Constants of :func:`guard_nb`: the step ``dt`` (s), mass (kg), g, J and its inverse,
    the nominal mixer D (4, 4), :class:`GuardSettings` as arrays (``uses`` as 0/1), and the
    motor check's settings (``motor_min_u`` the squared speed, RPM^2, below which a motor is
    not judged; ``motor_thrust_alpha`` and ``motor_baseline_alpha`` the per-step gains of the thrust
    residual's filter and of its baseline, ``motor_thrust_agree``), and the saturation check's: the speeds ``omega_lo`` and ``omega_hi`` (RPM) beyond
    which a motor is saturated, ``saturation_lost`` and ``saturation_gap`` (s)."""

    dt: float
    mass: float
    g: float
    J: np.ndarray
    J_inv: np.ndarray
    D: np.ndarray
    gate: np.ndarray
    gate_rate: np.ndarray
    max_predict: np.ndarray
    uses: np.ndarray
    reaccept_steps: float
    motor_gain: float
    motor_stop_share: float
    motor_off_share: float
    motor_fit: float
    motor_min_u: float
    motor_confirm: float
    motor_thrust_alpha: float
    motor_baseline_alpha: float
    motor_thrust_agree: float
    omega_lo: float
    omega_hi: float
    saturation_lost: float
    saturation_gap: float


class GuardState(NamedTuple):
    """The guard's state.

    Attributes
    ----------
    meas : MeasurementBuffers
        The values the controller uses at the current step (measured or predicted).
    prev : MeasurementBuffers
        Those of the previous step.
    raw_prev : MeasurementBuffers
        The previous step's raw measurement (stuck detection).
    since : (5,) s
        Per channel, when its current rejection began (NaN while accepted).
    reason : (5,)
        Per channel, the reason of the current rejection (an index of SENSOR_REASONS).
    good : (5,)
        Per rejected channel, how many plausible values in a row it has given since.
    t_ok : (5,) s
        Per channel, when it was last accepted.
    tau_prev : (3,) N m
        The previous step's predicted torque; ``a_model`` (3,) its thrust acceleration.
    residual, L0, integral, drive : (3,)
        The momentum observer of the torque residual (N m; N m s; N m s; N m).
    thrust_residual : (2,) N
        The thrust residual along the body z axis, filtered, and its baseline.
    motor_since : (4,) s
        Per motor, since when the residual points at it (NaN: it does not).
    t_last : (1,) s
        The time of the last step decided (NaN before the first).
    code : (2,)
        That step's kernel code and its fault's first time (s).
    work, E, R_pred : scratch (12,), (3, 3), (3, 3)
    saturation : (2,) s
        When the current saturation began (NaN: the motors are not saturated) and its last
        saturated step.
    saturated_before : (5,) s
        Per rejected channel, when the saturation in progress at its rejection's start began, if
        it had lasted ``saturation_lost`` by then (NaN otherwise).
    """

    meas: MeasurementBuffers
    prev: MeasurementBuffers
    raw_prev: MeasurementBuffers
    since: np.ndarray
    reason: np.ndarray
    good: np.ndarray
    t_ok: np.ndarray
    tau_prev: np.ndarray
    a_model: np.ndarray
    residual: np.ndarray
    L0: np.ndarray
    integral: np.ndarray
    drive: np.ndarray
    thrust_residual: np.ndarray
    motor_since: np.ndarray
    t_last: np.ndarray
    code: np.ndarray
    work: np.ndarray
    E: np.ndarray
    R_pred: np.ndarray
    saturation: np.ndarray
    saturated_before: np.ndarray


def _state():
    return GuardState(measurement_buffers(), measurement_buffers(), measurement_buffers(), np.full(5, np.nan),
                      np.zeros(5), np.zeros(5), np.zeros(5), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3),
                      np.zeros(3), np.zeros(2), np.full(4, np.nan), np.full(1, np.nan), np.zeros(2), np.zeros(12),
                      np.zeros((3, 3)), np.zeros((3, 3)), np.full(2, np.nan), np.full(5, np.nan))


def guard_responses(settings):
    """The :class:`~quadmpc.interfaces.FaultResponse` of every kind of
    :data:`~quadmpc.interfaces.FAULT_KINDS` for a controller with these guard settings."""
    how = ("dead reckoning from the velocity", "the acceleration integrated",
           "the thrust model with the last measured residual", "the gyro integrated",
           "Eq. (22) with the predicted motor torque")
    out = {}
    for c, k in FAULT_KINDS:
        if c == "motor":
            continue
        i = CHANNELS.index(c)
        if k == "delayed":
            out[(c, k)] = FaultResponse("degrade", _INF, "not detected (late values are smooth and plausible): "
                                        "flies on them")
            continue
        seen = {"off": "no value", "garbage": "not finite or beyond its gate", "stuck": "repeats while the "
                "vehicle moves"}[k]
        if settings.uses[i]:
            out[(c, k)] = FaultResponse("predict", float(settings.max_predict[i]),
                                        f"rejected ({seen}), predicted by {how[i]}; stops after "
                                        f"{settings.max_predict[i]:g} s of prediction")
        else:
            out[(c, k)] = FaultResponse("predict", _INF, f"rejected ({seen}), predicted by {how[i]}; not used "
                                        "after the first step, so never a reason to stop")
    if settings.motor_gain > 0 and settings.motor_stop_share < 1.0 - settings.weak_share:
        out[("motor", "weak")] = FaultResponse(
            "stop", 0.25, f"the torque residual points at the motor ({settings.motor_stop_share:.0%} or more of it "
            "missing): stops with 'motor fault: motorN weak since T s' (its attitude law has no integral action or "
            "torque estimate; at 20 % missing it would leave its reference)")
    else:
        out[("motor", "weak")] = FaultResponse("degrade", _INF, "the attitude loop's integral action or torque "
                                               "estimate takes the missing torque")
    if settings.motor_gain > 0 and settings.motor_stop_share <= 1.0:   # an off motor misses all of its share
        out[("motor", "off")] = FaultResponse("stop", 0.25, "the torque residual points at the motor: stops with "
                                              "'motor fault: motorN off since T s' (no controller here flies on three "
                                              "motors)")
    else:
        out[("motor", "off")] = FaultResponse("degrade", _INF, "no motor check (or no share of a motor stops the "
                                              "flight): flies on until lost")
    return out


class MeasurementGuard:
    """The guard of one controller: its constants (:attr:`params`), its state (:attr:`state`,
    arrays updated in place, part of the controller's compiled state) and the Python call."""

    def __init__(self, vehicle, dt, settings=GuardSettings()):
        self.settings = settings
        gate = np.array(settings.gate, dtype=float)
        D = np.array(vehicle.mixer, dtype=float)
        one_motor = np.linalg.norm(D[:3], axis=0).max() * vehicle.omega_max ** 2     # N m
        gate[4] = max(gate[4], 1.5 * dt * one_motor / np.linalg.eigvalsh(vehicle.inertia).min())
        self.gates = gate
        speed_range = vehicle.omega_max - vehicle.omega_min
        self.params = GuardParams(float(dt), float(vehicle.mass), float(G), np.array(vehicle.inertia, dtype=float),
                                  np.array(vehicle.inertia_inv, dtype=float), D,
                                  gate, np.array(settings.gate_rate, dtype=float),
                                  np.array(settings.max_predict, dtype=float),
                                  np.array([1.0 if u else 0.0 for u in settings.uses]),
                                  float(settings.reaccept_steps),
                                  float(settings.motor_gain), float(settings.motor_stop_share),
                                  float(settings.motor_off_share),
                                  float(settings.motor_fit), float(settings.motor_min_share * vehicle.hover_rpm ** 2),
                                  float(settings.motor_confirm),
                                  float(1.0 - math.exp(-settings.motor_gain * dt)),
                                  float(min(1.0, dt / settings.motor_thrust_baseline)),
                                  float(settings.motor_thrust_agree),
                                  float(vehicle.omega_min + settings.saturation_share * speed_range),
                                  float(vehicle.omega_max - settings.saturation_share * speed_range),
                                  float(settings.saturation_lost), float(settings.saturation_gap))
        self.state = _state()
        self._raw = measurement_buffers()
        self._scalars = np.full(6, np.nan)
        self._handle = None
        self.reset()

    def _entry(self):
        """The compiled :func:`guard_handle_call` and this guard's handle, made at the first call
        (a handle is one pointer across the border: handing the named tuples to guard_nb from
        Python unboxes each of their 50 arrays at every call, which costs more than the guard's
        own work; docs/design/guard-and-faults.md gives the figures)."""
        if self._handle is None:
            self._handle = make_guard_handle(self.params, self.state, self._raw, self._scalars)
            sig = (types.float64, typeof(self._handle), typeof(np.zeros(4)))
            guard_handle_call.compile(sig)
            self._call = guard_handle_call.overloads[sig].entry_point
        return self._call, self._handle

    def reset(self):
        st = self.state
        for mb in (st.meas, st.prev, st.raw_prev):
            for a in mb:
                a[...] = 0.0
        st.since[:] = np.nan
        st.reason[:] = 0.0
        st.good[:] = 0.0
        st.t_ok[:] = 0.0
        for a in (st.tau_prev, st.a_model, st.residual, st.L0, st.integral, st.drive, st.thrust_residual, st.code,
                  st.work):
            a[:] = 0.0
        st.motor_since[:] = np.nan
        st.t_last[:] = np.nan
        st.saturation[:] = np.nan
        st.saturated_before[:] = np.nan

    def __call__(self, t, meas, rpm_pred):
        """The measurement the controller uses at ``t`` (s), from ``meas`` and the predicted
        motor speeds ``rpm_pred`` (RPM); raises :class:`~quadmpc.interfaces.ControllerStop`
        when the guard stops the flight."""
        raw = self._raw
        raw.p_W[:], raw.v_W[:], raw.a_W[:] = meas.p_W, meas.v_W, meas.a_W
        raw.R_WB[:, :], raw.w_B[:] = meas.R_WB, meas.w_B
        raw.valid[:] = meas.valid
        call, handle = self._entry()
        code = call(float(t), handle, np.ascontiguousarray(rpm_pred, dtype=float))
        if code != KERNEL_OK:
            raise ControllerStop(kernel_status(code, t, self._scalars[FAULT_SINCE]))
        m = self.state.meas
        return Measurement(meas.t, m.p_W.copy(), m.v_W.copy(), m.a_W.copy(), m.R_WB.copy(), m.w_B.copy(),
                           meas.valid)


# ---------------------------------------------------------------------------------------
# Compiled form (numba), also the Python path's
# ---------------------------------------------------------------------------------------
@njit(**NB)
def sensor_fault_code(channel, reason):
    """:func:`quadmpc.interfaces.sensor_fault_code`, compiled."""
    return SENSOR_FAULT_BASE + 4 * channel + reason


@njit(**NB)
def motor_fault_code(motor, reason):
    """:func:`quadmpc.interfaces.motor_fault_code`, compiled."""
    return MOTOR_FAULT_BASE + 2 * motor + reason


@njit(**NB)
def _finite(x):
    for v in x:
        if not math.isfinite(v):
            return False
    return True


@njit(**NB)
def _same(a, b):
    for i in range(a.size):
        if a[i] != b[i]:
            return False
    return True


@njit(**NB)
def _moved(pred, prev):
    """Whether the prediction moved from the previous value by more than round-off."""
    top = 0.0
    for i in range(pred.size):
        top = max(top, abs(prev[i]))
    for i in range(pred.size):
        if abs(pred[i] - prev[i]) > 1e-12 * (1.0 + top):
            return True
    return False


@njit(**NB)
def _distance(c, raw, pred):
    """|raw - pred| of flat values; the attitude (row-major R): the angle of pred^T raw."""
    if c == ATTITUDE:
        tr = 0.0
        for i in range(9):
            tr += pred[i] * raw[i]
        return math.acos(min(1.0, max(-1.0, 0.5 * (tr - 1.0))))
    s = 0.0
    for i in range(3):
        d = raw[i] - pred[i]
        s += d * d
    return math.sqrt(s)


@njit(**NB)
def _verdict(c, raw, raw_prev, pred, prev, valid, gate):
    """Why channel ``c``'s value ``raw`` is rejected (a REASON_ index), or -1 if it is accepted
    (flat arrays; ``gate`` the distance allowed from the prediction)."""
    if valid == 0.0:
        return REASON_OFF
    if not _finite(raw):
        return REASON_GARBAGE
    if _same(raw, raw_prev) and _moved(pred, prev):
        return REASON_STUCK
    if _distance(c, raw, pred) > gate:
        return REASON_GARBAGE
    return -1


@njit(**NB)
def _decide(c, t, raw, raw_prev, pred, prev, valid, gate, reaccept, since, good, t_ok, reason_, dst):
    """Channel ``c`` (flat arrays): ``dst`` gets ``raw`` if accepted, else ``pred``; ``gate`` the
    distance allowed from the prediction; ``since``, ``good``, ``t_ok``, ``reason_`` the
    :class:`GuardState` arrays of that name. (It takes arrays, not the guard's named tuples:
    handing those to a function costs a reference count per array, ~0.8 us a call here.)"""
    reason = _verdict(c, raw, raw_prev, pred, prev, valid, gate)
    if reason < 0:
        if not math.isnan(since[c]):      # rejected so far: taken again after a few good values
            good[c] += 1.0
            if good[c] < reaccept:
                _set(dst, pred)
                return
        since[c] = np.nan
        good[c] = 0.0
        t_ok[c] = t
        _set(dst, raw)
        return
    good[c] = 0.0
    if math.isnan(since[c]):
        since[c] = t
        reason_[c] = reason
    _set(dst, pred)


@njit(**NB)
def _set(dst, src):
    """``dst[:] = src`` for small 1-D arrays, as a loop: numba's slice assignment checks the
    two for overlap, which on vectors this short costs more than the copy itself."""
    for i in range(dst.size):
        dst[i] = src[i]


@njit(**NB)
def _copy(src, dst):
    _set(dst.p_W, src.p_W)
    _set(dst.v_W, src.v_W)
    _set(dst.a_W, src.a_W)
    for i in range(3):
        for j in range(3):
            dst.R_WB[i, j] = src.R_WB[i, j]
    _set(dst.w_B, src.w_B)
    _set(dst.valid, src.valid)


@njit(inline="always", **NB)   # inlined: returning an array it did not get needs numba's runtime
def _flat(mb, c):
    """Channel ``c`` of a MeasurementBuffers as a flat view."""
    if c == POSITION:
        return mb.p_W
    if c == VELOCITY:
        return mb.v_W
    if c == ACCELERATION:
        return mb.a_W
    if c == RATE:
        return mb.w_B
    return mb.R_WB.reshape(9)


@njit(inline="always", **NB)
def _sensor_stop(t, k, s, scalars):
    """The stop code of the first used channel predicted for its ``max_predict``, or OK."""
    for c in range(5):
        if not math.isnan(s.since[c]) and k.uses[c] != 0.0 and t - s.since[c] >= k.max_predict[c]:
            if not math.isnan(s.saturated_before[c]):   # out of control first: the first cause
                scalars[FAULT_SINCE] = s.saturated_before[c]
                return LOST_TRACKING_BASE + c
            scalars[FAULT_SINCE] = s.since[c]
            return sensor_fault_code(c, int(s.reason[c]))
    return KERNEL_OK


@njit(inline="always", **NB)
def _saturation(t, rpm_pred, k, s):
    """Follow the motors' saturation (module docstring) from the predicted speeds ``rpm_pred``,
    and note, for each channel whose rejection begins now, the saturation that came before it."""
    on = False
    for i in range(4):
        if rpm_pred[i] >= k.omega_hi or rpm_pred[i] <= k.omega_lo:
            on = True
    sat = s.saturation
    if on:
        if math.isnan(sat[0]) or t - sat[1] > k.saturation_gap:
            sat[0] = t
        sat[1] = t
    elif not math.isnan(sat[0]) and t - sat[1] > k.saturation_gap:
        sat[0] = np.nan
    long_enough = not math.isnan(sat[0]) and t - sat[0] >= k.saturation_lost
    for c in range(5):
        if s.since[c] == t:
            s.saturated_before[c] = sat[0] if long_enough else np.nan


@njit(inline="always", **NB)
def _motors(t, first, u, tau, thrust, k, s, scalars):
    """The momentum observer of the torque residual (Eq. 22 with the rate in use), the thrust
    residual (Eq. 5 with the acceleration and attitude in use) and the motor both point at:
    returns a motor-fault stop code, or OK."""
    m = s.meas
    w = m.w_B
    J = k.J
    L = (J[0, 0] * w[0] + J[0, 1] * w[1] + J[0, 2] * w[2], J[1, 0] * w[0] + J[1, 1] * w[1] + J[1, 2] * w[2],
         J[2, 0] * w[0] + J[2, 1] * w[1] + J[2, 2] * w[2])
    drive = (tau[0] - (w[1] * L[2] - w[2] * L[1]), tau[1] - (w[2] * L[0] - w[0] * L[2]),
             tau[2] - (w[0] * L[1] - w[1] * L[0]))
    r = s.residual
    if first:
        for i in range(3):
            s.L0[i] = L[i]
    else:
        for i in range(3):
            s.integral[i] += k.dt * (0.5 * (s.drive[i] + drive[i]) + r[i])
    for i in range(3):
        s.drive[i] = drive[i]
        r[i] = k.motor_gain * (L[i] - s.L0[i] - s.integral[i])
    rr = r[0] * r[0] + r[1] * r[1] + r[2] * r[2]
    # thrust residual along z_b: m (a + g z_w) . z_b - T, filtered as the torque residual is
    # (first order at motor_gain), less its slow baseline (a lasting error of the thrust model)
    tr = s.thrust_residual
    if not first:
        Rm, a = m.R_WB, m.a_W
        seen = k.mass * (a[0] * Rm[0, 2] + a[1] * Rm[1, 2] + (a[2] + k.g) * Rm[2, 2]) - thrust
        tr[0] += k.motor_thrust_alpha * (seen - tr[0])
        tr[1] += k.motor_baseline_alpha * (tr[0] - tr[1])
    thrust_change = tr[0] - tr[1]
    D = k.D
    for j in range(4):
        d0, d1, d2 = u[j] * D[0, j], u[j] * D[1, j], u[j] * D[2, j]   # motor j's torque
        dd = d0 * d0 + d1 * d1 + d2 * d2
        rd = r[0] * d0 + r[1] * d1 + r[2] * d2
        lost = -rd / dd if dd > 0.0 else 0.0           # the share of motor j the residual says is missing
        fits = rr > 0.0 and rd * rd >= k.motor_fit * dd * rr
        if fits and k.motor_thrust_agree < _INF:    # the thrust says the same share missing
            tj = D[3, j] * u[j]
            fits = tj > 0.0 and abs(-thrust_change / tj - lost) <= k.motor_thrust_agree * lost
        if u[j] >= k.motor_min_u and lost >= k.motor_stop_share and fits:
            if math.isnan(s.motor_since[j]):
                s.motor_since[j] = t
            elif t - s.motor_since[j] >= k.motor_confirm:
                scalars[FAULT_SINCE] = s.motor_since[j]
                return motor_fault_code(j, 1 if lost >= k.motor_off_share else 0)
        else:
            s.motor_since[j] = np.nan
    return KERNEL_OK


@njit(inline="always", **NB)   # inlined in each kernel: called, it cost 6 us more a step
def guard_nb(t, raw, k, s, rpm_pred, scalars):
    """One step of the guard at ``t`` (s): ``raw`` the measurement
    (:class:`~quadmpc.interfaces.MeasurementBuffers`), ``k`` :class:`GuardParams`, ``s``
    :class:`GuardState` (``s.meas`` gets the values to use), ``rpm_pred`` (4,) the predicted
    motor speeds (RPM). Returns KERNEL_OK or a stop code, with ``scalars[FAULT_SINCE]`` the
    time the fault was first seen. Idempotent per ``t``."""
    if s.t_last[0] == t:
        scalars[FAULT_SINCE] = s.code[1]
        return int(s.code[0])
    first = math.isnan(s.t_last[0])
    s.t_last[0] = t
    D = k.D
    u = (rpm_pred[0] * rpm_pred[0], rpm_pred[1] * rpm_pred[1], rpm_pred[2] * rpm_pred[2], rpm_pred[3] * rpm_pred[3])
    tau = (D[0, 0] * u[0] + D[0, 1] * u[1] + D[0, 2] * u[2] + D[0, 3] * u[3],
           D[1, 0] * u[0] + D[1, 1] * u[1] + D[1, 2] * u[2] + D[1, 3] * u[3],
           D[2, 0] * u[0] + D[2, 1] * u[1] + D[2, 2] * u[2] + D[2, 3] * u[3])
    thrust = D[3, 0] * u[0] + D[3, 1] * u[1] + D[3, 2] * u[2] + D[3, 3] * u[3]
    m, p, q = s.meas, s.prev, s.raw_prev
    code = KERNEL_OK
    if first:
        _copy(raw, m)
        for i in range(3):
            s.a_model[i] = thrust * raw.R_WB[i, 2] / k.mass - (k.g if i == 2 else 0.0)
        for c in range(5):
            s.t_ok[c] = t
            if raw.valid[c] != 0.0 and _finite(_flat(raw, c)):
                continue
            s.since[c] = t
            s.reason[c] = REASON_OFF if raw.valid[c] == 0.0 else REASON_GARBAGE
            if c == ACCELERATION:     # the thrust model stands in
                _set(m.a_W, s.a_model)
            elif code == KERNEL_OK and k.uses[c] != 0.0:   # nothing to predict from
                code = sensor_fault_code(c, int(s.reason[c]))
                scalars[FAULT_SINCE] = t
    else:
        dt, h = k.dt, 0.5 * k.dt
        pred = s.work
        rs, si, go, tk, rn, gt, gr = k.reaccept_steps, s.since, s.good, s.t_ok, s.reason, k.gate, k.gate_rate
        # rate: Eq. (22) with the predicted torque, trapezoid over the step
        w = p.w_B
        J, Ji = k.J, k.J_inv
        L = (J[0, 0] * w[0] + J[0, 1] * w[1] + J[0, 2] * w[2], J[1, 0] * w[0] + J[1, 1] * w[1] + J[1, 2] * w[2],
             J[2, 0] * w[0] + J[2, 1] * w[1] + J[2, 2] * w[2])
        dr = (0.5 * (s.tau_prev[0] + tau[0]) - (w[1] * L[2] - w[2] * L[1]),
              0.5 * (s.tau_prev[1] + tau[1]) - (w[2] * L[0] - w[0] * L[2]),
              0.5 * (s.tau_prev[2] + tau[2]) - (w[0] * L[1] - w[1] * L[0]))
        for i in range(3):
            pred[i] = w[i] + dt * (Ji[i, 0] * dr[0] + Ji[i, 1] * dr[1] + Ji[i, 2] * dr[2])
        # int64 channels, not literals: numba compiles a callee once per literal argument
        _decide(np.int64(RATE), t, raw.w_B, q.w_B, pred[:3], p.w_B, raw.valid[RATE], gt[RATE] + gr[RATE] * (t - tk[RATE]),
                rs, si, go, tk, rn, m.w_B)
        # attitude: the rate integrated over the step
        E, Rp = s.E, s.R_pred
        exp_so3_nb(h * (w[0] + m.w_B[0]), h * (w[1] + m.w_B[1]), h * (w[2] + m.w_B[2]), E)
        R0 = p.R_WB
        for i in range(3):
            for j in range(3):
                Rp[i, j] = R0[i, 0] * E[0, j] + R0[i, 1] * E[1, j] + R0[i, 2] * E[2, j]
        _decide(np.int64(ATTITUDE), t, raw.R_WB.reshape(9), q.R_WB.reshape(9), Rp.reshape(9), R0.reshape(9),
                raw.valid[ATTITUDE], gt[ATTITUDE] + gr[ATTITUDE] * (t - tk[ATTITUDE]), rs, si, go, tk, rn,
                m.R_WB.reshape(9))
        # acceleration: the thrust model, the last residual held
        for i in range(3):
            a_model = thrust * m.R_WB[i, 2] / k.mass - (k.g if i == 2 else 0.0)
            pred[3 + i] = p.a_W[i] + (a_model - s.a_model[i])
            s.a_model[i] = a_model
        _decide(np.int64(ACCELERATION), t, raw.a_W, q.a_W, pred[3:6], p.a_W, raw.valid[ACCELERATION],
                gt[ACCELERATION] + gr[ACCELERATION] * (t - tk[ACCELERATION]), rs, si, go, tk, rn, m.a_W)
        for i in range(3):
            pred[6 + i] = p.v_W[i] + h * (p.a_W[i] + m.a_W[i])
        _decide(np.int64(VELOCITY), t, raw.v_W, q.v_W, pred[6:9], p.v_W, raw.valid[VELOCITY],
                gt[VELOCITY] + gr[VELOCITY] * (t - tk[VELOCITY]), rs, si, go, tk, rn, m.v_W)
        for i in range(3):
            pred[9 + i] = p.p_W[i] + h * (p.v_W[i] + m.v_W[i])
        _decide(np.int64(POSITION), t, raw.p_W, q.p_W, pred[9:12], p.p_W, raw.valid[POSITION],
                gt[POSITION] + gr[POSITION] * (t - tk[POSITION]), rs, si, go, tk, rn, m.p_W)
        _set(m.valid, raw.valid)
        _saturation(t, rpm_pred, k, s)
        code = _sensor_stop(t, k, s, scalars)
    if code == KERNEL_OK and k.motor_gain > 0.0:
        code = _motors(t, first, u, tau, thrust, k, s, scalars)
    _copy(m, p)
    _copy(raw, q)
    for i in range(3):
        s.tau_prev[i] = tau[i]
    s.code[0] = code
    s.code[1] = scalars[FAULT_SINCE] if code != KERNEL_OK else np.nan
    return code


# ---------------------------------------------------------------------------------------
# The handle the Python path holds: one pointer across the Python/numba border per call
# ---------------------------------------------------------------------------------------
@structref.register
class GuardHandleType(types.StructRef):
    """numba type of :class:`GuardHandle`."""

    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class GuardHandle(structref.StructRefProxy):
    """A guard's :class:`GuardParams`, :class:`GuardState`, raw measurement buffers and scalars
    behind one reference (the arrays shared, not copied: what guard_nb writes Python reads)."""


structref.define_proxy(GuardHandle, GuardHandleType, ["params", "state", "raw", "scalars"])


@njit(**NB)
def make_guard_handle(params, state, raw, scalars):
    """A :class:`GuardHandle` of a guard's parts."""
    return GuardHandle(params, state, raw, scalars)


@njit(**NB)
def guard_handle_call(t, h, rpm_pred):
    """:func:`guard_nb` through a handle."""
    return guard_nb(t, h.raw, h.params, h.state, rpm_pred, h.scalars)
