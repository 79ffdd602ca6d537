"""The two baselines of Sec. 4.2: ``pid-ff`` and ``mpc-pid``.

* ``pid-ff`` -- "a differential flatness-based cascaded PID controller with velocity and
  acceleration feedforward [24]" (Sec. 4.2.1), in the Mellinger/Faessler form: at the
  attitude rate a position PID with the reference's velocity and acceleration as
  feed-forward gives a desired acceleration, Eq. (35) maps it to a thrust and R^d, and a
  cascaded attitude PID (angle P -> rate PID) gives the torque. As Sec. 4.2.2 says, it
  gives the attitude loop *no* angular-rate or angular-acceleration feed-forward.
* ``mpc-pid`` -- "MPC for position control with PID for attitude control": the
  ``proposed`` controller (same LMPC, Table 2 weights, same flatness incl. w^d) with
  Eq. (27) replaced by :class:`CascadedPIDAttitude`, which takes w^d as a rate
  feed-forward but not dw^d (docs/design/tuning-and-baselines.md "Feed-forward").

Both end in the same allocation (Eq. 43) and motor lead as ``proposed``. Their gains are
data, ``quadmpc/data/baseline_gains.toml``, written by :mod:`quadmpc.tuning`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from importlib import resources
from typing import NamedTuple

import numpy as np
from numba import njit

from .._nbvec import NB, NB_LOOP, cross, mat_vec, norm, vec3, write3, write_cols
from ..interfaces import KERNEL_OK, CompiledStep
from ..so3 import angle_log_nb, log_so3, rotation_error_nb
from ..vehicle import G
from .allocation import AllocatorArrays
from .controllers import (HAVE_PREV, CascadeState, LeadParams, MPCController, _CascadeBase, desired_attitude_nb,
                          finish_nb)
from .flatness import FlatParams, flat_core, flat_params
from .guard import GuardParams, GuardSettings, GuardState, guard_nb
from .mpc import MPCSettings

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = ["PIDGains", "PositionPIDGains", "CascadedPIDAttitude", "PIDFFController", "MPCPIDController",
           "make_mpc_pid", "make_pid_ff", "load_baseline_gains", "BaselineGainsError",
           "GAINS_RESOURCE", "BASELINE_NAMES", "PIDParams", "PIDState", "pid_torque_core", "pid_ff_step",
           "mpc_pid_step"]

_E3 = np.array([0.0, 0.0, 1.0])
_ZERO3 = np.zeros(3)

GAINS_RESOURCE = "data/baseline_gains.toml"
"""The gains file, relative to the ``quadmpc`` package."""

BASELINE_NAMES = ("pid-ff", "mpc-pid")


def _vec3(name, value, positive=False):
    """``value`` (a number or three numbers) as a tuple of three finite floats >= 0."""
    try:
        arr = np.broadcast_to(np.asarray(value, dtype=float), (3,))
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a number or three numbers, got {value!r}") from None
    if not np.all(np.isfinite(arr)) or np.any(arr < 0.0) or (positive and np.any(arr <= 0.0)):
        sign = "> 0" if positive else ">= 0"
        raise ValueError(f"{name}: must be finite and {sign}, got {value!r}")
    return tuple(float(x) for x in arr)


def _number(name, value, lo=0.0, hi=math.inf, open_lo=True):
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ValueError(f"{name}: expected a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v) or v > hi or (v <= lo if open_lo else v < lo):
        raise ValueError(f"{name}: must be in {'(' if open_lo else '['}{lo:g}, {hi:g}], got {value!r}")
    return v


@dataclass(frozen=True)
class PIDGains:
    """Gains of the cascaded attitude PID, per body axis [x, y, z].

    Gains act on angular accelerations, so they do not depend on the inertia: the torque
    is J times the rate loop's output.

    Attributes
    ----------
    k_angle : (3,) 1/s. Angle loop: rate setpoint per rad of the error log(R^T R^d).
    kp_rate : (3,) 1/s. Rate loop P: angular acceleration per rad/s of rate error.
    ki_rate : (3,) 1/s^2. Rate loop I, on the integral of the rate error (rad).
    kd_rate : (3,) dimensionless. Rate loop D, on the filtered measured angular
        acceleration (derivative on measurement: no kick when the setpoint steps).
    i_limit : (3,) rad/s^2. Anti-windup: |ki_rate * integral| is clamped to this.
    d_tau : float, s. Time constant of the first-order filter of the D term.
    max_rate : float, rad/s. Bound on |k_angle e_R|, the angle loop's feedback share of
        the rate setpoint (as PX4's rate limits): a large attitude error is closed at this
        rate instead of saturating the motors. The feed-forward w^d is not limited.
    """

    k_angle: tuple = (10.0, 10.0, 5.0)
    kp_rate: tuple = (60.0, 60.0, 30.0)
    ki_rate: tuple = (20.0, 20.0, 10.0)
    kd_rate: tuple = (0.0, 0.0, 0.0)
    i_limit: tuple = (5.0, 5.0, 2.0)
    d_tau: float = 0.01
    max_rate: float = 10.0

    def __post_init__(self):
        for name in ("k_angle", "kp_rate"):
            object.__setattr__(self, name, _vec3(name, getattr(self, name), positive=True))
        for name in ("ki_rate", "kd_rate", "i_limit"):
            object.__setattr__(self, name, _vec3(name, getattr(self, name)))
        object.__setattr__(self, "d_tau", _number("d_tau", self.d_tau))
        object.__setattr__(self, "max_rate", _number("max_rate", self.max_rate))


@dataclass(frozen=True)
class PositionPIDGains:
    """Gains and limits of the position PID of ``pid-ff``, per world axis [x, y, z].

    Attributes
    ----------
    kp : (3,) 1/s^2. Acceleration per m of position error.
    kd : (3,) 1/s. Acceleration per m/s of velocity error.
    ki : (3,) 1/s^3. Acceleration per m s of integrated position error.
    i_limit : (3,) m/s^2. Anti-windup: |ki * integral| is clamped to this.
    max_tilt_deg : float, degrees. Largest angle between the commanded thrust and z_w
        (upright flight; not applied on the continuous, inverted-flight branch).
    thrust_fraction : float in (0, 1]. |a_des + g z_w| <= thrust_fraction T_max / m, the
        same share the MPC's acceleration box leaves for torque authority.
    c_z_min : float, m/s^2. Smallest vertical thrust acceleration (upright flight).
    """

    kp: tuple = (6.0, 6.0, 8.0)
    kd: tuple = (4.0, 4.0, 5.0)
    ki: tuple = (0.5, 0.5, 1.0)
    i_limit: tuple = (2.0, 2.0, 2.0)
    max_tilt_deg: float = 60.0
    thrust_fraction: float = 0.9
    c_z_min: float = 1.0

    def __post_init__(self):
        for name in ("kp", "kd"):
            object.__setattr__(self, name, _vec3(name, getattr(self, name), positive=True))
        for name in ("ki", "i_limit"):
            object.__setattr__(self, name, _vec3(name, getattr(self, name)))
        object.__setattr__(self, "max_tilt_deg", _number("max_tilt_deg", self.max_tilt_deg, hi=89.0))
        object.__setattr__(self, "thrust_fraction", _number("thrust_fraction", self.thrust_fraction, hi=1.0))
        object.__setattr__(self, "c_z_min", _number("c_z_min", self.c_z_min))


class CascadedPIDAttitude:
    """Cascaded attitude PID with the :class:`~quadmpc.control.attitude.AttitudeLaw` call.

    Angle loop (P, at the attitude rate)::

        e_R  = log(R^T R^d)                      # rotation vector, body frame
        w_sp = sat(k_angle e_R, max_rate) (+ R^T R^d w^d   if rate_feedforward)

    Rate loop (PID, same rate)::

        e_w = w_sp - w
        u   = J (kp e_w + ki int(e_w) - kd filt(dw/dt) (+ dw^d if accel_feedforward))
              + w x J w

    ``R^T R^d w^d`` carries w^d (given in the desired body frame) into the current body
    frame. The gyroscopic term w x J w cancels the rigid-body coupling of Eq. (22), as the
    body-rate loops of Lee et al. (2010) and Faessler et al. (2017) do: it is a known
    model term, and cancelling it keeps the gains axis-separable.

    Parameters
    ----------
    J : (3, 3) inertia, kg m^2
    gains : PIDGains
    dt : float, s. The attitude rate (integrator and derivative step).
    rate_feedforward, accel_feedforward : bool. Whether w^d and dw^d are used.
    """

    def __init__(self, J, gains=PIDGains(), dt=5e-3, rate_feedforward=False,
                 accel_feedforward=False):
        self.J = np.asarray(J, dtype=float)
        self.gains = gains
        self.dt = _number("dt", dt)
        self.rate_feedforward, self.accel_feedforward = bool(rate_feedforward), bool(accel_feedforward)
        g = gains
        self._kR, self._kp = np.array(g.k_angle), np.array(g.kp_rate)
        self._ki, self._kd = np.array(g.ki_rate), np.array(g.kd_rate)
        # bound on the integral itself, so that |ki * integral| <= i_limit (0 where ki = 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            self._i_max = np.where(self._ki > 0.0, np.array(g.i_limit) / self._ki, 0.0)
        self._alpha = self.dt / (g.d_tau + self.dt)
        self.state = PIDState(np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(1))
        self.params = PIDParams(np.array(self.J), self._kR.copy(), self._kp.copy(), self._ki.copy(),
                                self._kd.copy(), self._i_max.copy(), float(g.max_rate), float(self.dt),
                                float(self._alpha), self.rate_feedforward, self.accel_feedforward)
        self.reset()

    @property
    def integral(self):
        return self.state.integral

    @property
    def dw_filt(self):
        return self.state.dw_filt

    def reset(self):
        """Clear the integrators and the derivative filter."""
        self.state.integral[:] = 0.0
        self.state.dw_filt[:] = 0.0
        self.state.w_prev[:] = 0.0
        self.state.flags[0] = 0.0

    def torque(self, R, w, R_des, w_des, dw_des):
        """Body torque (N m) from the measured R and w (rad/s) and the desired state."""
        st = self.state
        R_e = R.T @ R_des
        w_sp = self._kR * log_so3(R_e)
        n = float(np.linalg.norm(w_sp))
        if n > self.gains.max_rate:           # keeps the direction of the correction
            w_sp *= self.gains.max_rate / n
        if self.rate_feedforward:
            w_sp = w_sp + R_e @ w_des
        e_w = w_sp - w
        st.integral[:] = np.clip(st.integral + e_w * self.dt, -self._i_max, self._i_max)
        if st.flags[0]:
            st.dw_filt[:] = st.dw_filt + self._alpha * ((w - st.w_prev) / self.dt - st.dw_filt)
        st.w_prev[:] = w
        st.flags[0] = 1.0
        dw_cmd = self._kp * e_w + self._ki * st.integral - self._kd * st.dw_filt
        if self.accel_feedforward:
            dw_cmd = dw_cmd + dw_des
        return self.J @ dw_cmd + np.cross(w, self.J @ w)


class PIDParams(NamedTuple):
    """Constants of the compiled attitude PID (:func:`pid_torque_core`): inertia ``J``, the
    per-axis gains ``k_angle``, ``kp``, ``ki``, ``kd`` and integral bound ``i_max`` (3,),
    ``max_rate`` (rad/s), ``dt`` (s), the D filter's ``alpha`` and the feed-forward switches."""

    J: np.ndarray
    k_angle: np.ndarray
    kp: np.ndarray
    ki: np.ndarray
    kd: np.ndarray
    i_max: np.ndarray
    max_rate: float
    dt: float
    alpha: float
    rate_feedforward: bool
    accel_feedforward: bool


class PIDState(NamedTuple):
    """The attitude PID's state: rate-error ``integral`` (rad), filtered ``dw_filt``
    (rad/s^2), the previous measured rate ``w_prev`` and ``flags[0]`` = 1 once it holds one."""

    integral: np.ndarray
    dw_filt: np.ndarray
    w_prev: np.ndarray
    flags: np.ndarray


class PIDFFController(_CascadeBase):
    """``pid-ff``: position PID with velocity and acceleration feed-forward -> Eq. (35) ->
    cascaded attitude PID -> allocation (Eq. 43) -> motor lead, all at the attitude rate.

    ::

        a_des = a_ref + kp (p_ref - p) + kd (v_ref - v) + ki int(p_ref - p)    # then clamped
        T, R^d = Eq. (35) of a_des and yaw_ref;  w^d = dw^d = 0

    The clamp keeps the thrust producible, vertical first: c = a_des + g z_w has
    c_z in [c_z_min, c_max] and its horizontal part at most min(c_z tan(max_tilt),
    sqrt(c_max^2 - c_z^2)), with c_max = thrust_fraction T_max / m. On the continuous
    (inverted) branch only |c| <= c_max is applied. It has no slow-rate part; its compiled
    step (:func:`pid_ff_step`) flies a whole flight in one call of the compiled loop.
    """

    name = "pid-ff"
    guard_settings = GuardSettings(uses=(True, True, False, True, True))
    """The measurement guard (docs/design/guard-and-faults.md "The guard"): it never reads the measured acceleration;
    the rate loop's integral takes a weak motor's missing torque, so only an off motor stops it."""

    def __init__(self, vehicle, position_gains=PositionPIDGains(), attitude_gains=PIDGains(),
                 dt_attitude=5e-3, continuous_branch=False, name="pid-ff", compiled=True, **kw):
        law = CascadedPIDAttitude(vehicle.inertia, attitude_gains, dt_attitude)
        super().__init__(vehicle, law, dt_attitude=dt_attitude, **kw)
        self.gains = position_gains
        self.continuous_branch = bool(continuous_branch)
        self.name = name
        self.compiled = bool(compiled)
        pg = position_gains
        self._kp, self._kd, self._ki = np.array(pg.kp), np.array(pg.kd), np.array(pg.ki)
        with np.errstate(divide="ignore", invalid="ignore"):
            self._i_max = np.where(self._ki > 0.0, np.array(pg.i_limit) / self._ki, 0.0)
        self.c_max = pg.thrust_fraction * vehicle.thrust_max / vehicle.mass
        if self.c_max <= G:
            raise ValueError(f"thrust_fraction: {pg.thrust_fraction:g} of {vehicle.name}'s thrust gives at most "
                             f"{self.c_max:.3g} m/s^2, below g: pid-ff could not hold the vehicle up")
        self._tan_tilt = math.tan(math.radians(pg.max_tilt_deg))
        self.integral = np.zeros(3)
        self._step = None

    def reset(self):
        super().reset()
        self.attitude.reset()
        self.integral[:] = 0.0

    def clamp(self, a_des):
        """The producible acceleration closest to ``a_des`` in the vertical-first sense."""
        c = np.asarray(a_des, dtype=float) + G * _E3
        if self.continuous_branch:
            n = float(np.linalg.norm(c))
            return c - G * _E3 if n <= self.c_max else c * (self.c_max / n) - G * _E3
        pg = self.gains
        cz = min(max(c[2], pg.c_z_min), self.c_max)
        h = c[:2]
        h_norm = float(np.linalg.norm(h))
        h_max = min(cz * self._tan_tilt, math.sqrt(max(self.c_max ** 2 - cz ** 2, 0.0)))
        if h_norm > h_max:
            h = h * (h_max / h_norm)
        return np.array([h[0], h[1], cz - G])

    def update(self, t, meas, reference):
        if self.compiled:
            return self._run_compiled(t, meas, reference)
        meas = self.guard(t, meas, self.motors.rpm)
        ref = reference.sample(t)
        e_p = ref.p - meas.p_W
        self.integral[:] = np.clip(self.integral + e_p * self.dt, -self._i_max, self._i_max)
        a_fb = self._kp * e_p + self._kd * (ref.v - meas.v_W) + self._ki * self.integral
        a_des = self.clamp(ref.a + a_fb)
        # Eq. (35) from a_des alone: no jerk, snap or yaw derivatives, so w^d = dw^d = 0
        flat = self._flat(a_des, _ZERO3, _ZERO3, ref.yaw, 0.0, 0.0)
        return self._finish(meas, flat, p_W_des=ref.p, v_W_des=ref.v, a_W_des=a_des)

    def compiled_step(self):
        """The :class:`~quadmpc.interfaces.CompiledStep` of ``pid-ff`` (no slow-rate part)."""
        if self._step is None:
            pg = self.gains
            pos = PositionPIDParams(self._kp.copy(), self._kd.copy(), self._ki.copy(), self._i_max.copy(),
                                    float(self.c_max), float(pg.c_z_min), float(self._tan_tilt), float(self.dt))
            consts = PIDFFConstants(flat_params(self.vehicle.mass), self.attitude.params, pos,
                                    self.allocator.arrays, self.motors.params, bool(self.continuous_branch),
                                    self.guard.params)
            state = PIDFFState(self.state, self.attitude.state, self.integral)
            self._step = CompiledStep(pid_ff_step, consts, state, None, None, self.dt)
        return self._step


class MPCPIDController(MPCController):
    """``mpc-pid``: :class:`~quadmpc.control.controllers.MPCController` with the attitude PID
    (:class:`CascadedPIDAttitude`) in place of Eq. (27); its compiled step is
    :func:`mpc_pid_step`."""

    guard_settings = GuardSettings(uses=(True, True, False, True, True))
    """As ``proposed``'s, but the rate loop's integral takes a weak motor's missing torque, so
    only an off motor stops it (docs/design/guard-and-faults.md "The guard")."""

    def _kernel(self):
        return mpc_pid_step

    def _constants(self):
        base = super()._constants()
        return MPCPIDConstants(base.flat, self.attitude.params, base.alloc, base.lead, base.lead_time,
                               base.continuous_branch, base.guard)

    def compiled_step(self):
        if self._step is None:
            st = self.mpc.settings
            state = MPCPIDState(*self.state, *self.attitude.state)
            self._step = CompiledStep(self._kernel(), self._constants(), state, self.plan, self.plan_period,
                                      self.dt, float(self.lead_time), st.Ts * np.arange(1, st.N + 1),
                                      **self._plan_fields())
        return self._step


# ---------------------------------------------------------------------------
# Gains file
# ---------------------------------------------------------------------------

class BaselineGainsError(ValueError):
    """An invalid baseline-gains file; the message names the table and key."""


_SECTIONS = {"pid-ff": {"position": PositionPIDGains, "attitude": PIDGains},
             "mpc-pid": {"attitude": PIDGains}}
_TUNING_KEYS = {"objective", "evaluations", "t_final", "trajectory", "start_objective", "noise", "seed",
                "start_offset"}


def _build(cls, data, where):
    known = {f.name for f in fields(cls)}
    for key in data:
        if key not in known:
            raise BaselineGainsError(f"{where}: unknown key '{key}' (known: {', '.join(sorted(known))})")
    try:
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})
    except ValueError as e:
        raise BaselineGainsError(f"{where}: {e}") from None


def parse_baseline_gains(data, source=GAINS_RESOURCE):
    """Gains of every baseline from a parsed TOML mapping.

    Returns
    -------
    dict
        ``{"pid-ff": {"position": PositionPIDGains, "attitude": PIDGains, "tuning": dict},
        "mpc-pid": {"attitude": PIDGains, "tuning": dict}}``; ``tuning`` holds the
        figures of the search that produced them (may be empty).
    """
    out = {}
    for name in data:
        if name not in _SECTIONS:
            raise BaselineGainsError(f"{source}: unknown table '{name}' (known: {', '.join(_SECTIONS)})")
    for name, sections in _SECTIONS.items():
        if name not in data:
            raise BaselineGainsError(f"{source}: missing table [{name}]")
        table = dict(data[name])
        entry = {}
        for key in table:
            if key not in sections and key != "tuning":
                raise BaselineGainsError(f"{source}: [{name}]: unknown key '{key}' "
                                         f"(known: {', '.join(list(sections) + ['tuning'])})")
        for sec, cls in sections.items():
            if sec not in table:
                raise BaselineGainsError(f"{source}: missing table [{name}.{sec}]")
            entry[sec] = _build(cls, table[sec], f"{source}: [{name}.{sec}]")
        tuning = dict(table.get("tuning", {}))
        for key in tuning:
            if key not in _TUNING_KEYS:
                raise BaselineGainsError(f"{source}: [{name}.tuning]: unknown key '{key}' "
                                         f"(known: {', '.join(sorted(_TUNING_KEYS))})")
        entry["tuning"] = tuning
        out[name] = entry
    return out


def load_baseline_gains(path=None):
    """Read the baseline gains: the packaged file, or the TOML file at ``path``."""
    if path is None:
        text = resources.files("quadmpc").joinpath(GAINS_RESOURCE).read_text(encoding="utf-8")
        source = f"quadmpc/{GAINS_RESOURCE}"
    else:
        with open(path, encoding="utf-8") as f:
            text = f.read()
        source = str(path)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise BaselineGainsError(f"{source}: not valid TOML ({e})") from None
    return parse_baseline_gains(data, source)


# ---------------------------------------------------------------------------
# Factories (used by make_controller)
# ---------------------------------------------------------------------------

def make_pid_ff(vehicle, mpc_overrides=None, gains=None, dt_attitude=5e-3, **kw):
    """``pid-ff`` with the stored gains (or ``gains``: the ``"pid-ff"`` entry's shape).

    ``mpc_overrides`` has no MPC to act on and is ignored, except ``inverted``: a
    scenario that plans inverted flight gets the continuous flatness branch.
    """
    g = gains if gains is not None else load_baseline_gains()["pid-ff"]
    inverted = bool((mpc_overrides or {}).get("inverted", False))
    return PIDFFController(vehicle, g["position"], g["attitude"], dt_attitude=dt_attitude,
                           continuous_branch=inverted, **kw)


def make_mpc_pid(vehicle, mpc_overrides=None, gains=None, dt_attitude=5e-3, **kw):
    """``mpc-pid``: ``proposed`` (Table 2 MPC, flatness with w^d) with the attitude PID,
    which takes w^d as a rate feed-forward and ignores dw^d (docs/design/tuning-and-baselines.md "Feed-forward")."""
    g = gains if gains is not None else load_baseline_gains()["mpc-pid"]
    law = CascadedPIDAttitude(vehicle.inertia, g["attitude"], dt_attitude, rate_feedforward=True,
                              accel_feedforward=False)
    settings = replace(MPCSettings(), **dict(mpc_overrides or {}))
    return MPCPIDController(vehicle, settings, attitude_law=law, name="mpc-pid",
                            dt_attitude=dt_attitude, **kw)


# ---------------------------------------------------------------------------------------
# Compiled form (numba)
# ---------------------------------------------------------------------------------------
class PositionPIDParams(NamedTuple):
    """Constants of pid-ff's position PID and clamp (per-axis kp, kd, ki, i_max; c_max,
    c_z_min (m/s^2), tan of the tilt limit, dt (s))."""

    kp: np.ndarray
    kd: np.ndarray
    ki: np.ndarray
    i_max: np.ndarray
    c_max: float
    c_z_min: float
    tan_tilt: float
    dt: float


class PIDFFConstants(NamedTuple):
    flat: FlatParams
    pid: PIDParams
    pos: PositionPIDParams
    alloc: AllocatorArrays
    lead: LeadParams
    continuous_branch: bool
    guard: GuardParams


class PIDFFState(NamedTuple):
    cascade: CascadeState
    pid: PIDState
    integral: np.ndarray


class MPCPIDConstants(NamedTuple):
    flat: FlatParams
    law: PIDParams
    alloc: AllocatorArrays
    lead: LeadParams
    lead_time: float
    continuous_branch: bool
    guard: GuardParams


class MPCPIDState(NamedTuple):
    """:class:`~quadmpc.control.controllers.CascadeState`'s fields, then :class:`PIDState`'s."""

    y_prev: np.ndarray
    flags: np.ndarray
    rpm_pred: np.ndarray
    rpm_rate: np.ndarray
    plan_t: np.ndarray
    plan_states: np.ndarray
    plan_snaps: np.ndarray
    info: np.ndarray
    guard: GuardState
    integral: np.ndarray
    dw_filt: np.ndarray
    w_prev: np.ndarray
    pid_flags: np.ndarray


@njit(**NB)
def pid_torque_core(R, w, d0, d1, d2, w_d, dw_d, k, integral, dw_filt, w_prev, flags):
    """CascadedPIDAttitude.torque: the body torque (N m) as a 3-tuple; updates the integral,
    the D filter and the previous rate in place."""
    e = rotation_error_nb(R, d0, d1, d2)                      # R_e = R^T R^d
    _, lg = angle_log_nb(e)
    w_sp = (k.k_angle[0] * lg[0], k.k_angle[1] * lg[1], k.k_angle[2] * lg[2])
    n = norm(w_sp)
    if n > k.max_rate:                                        # keeps the direction of the correction
        f = k.max_rate / n
        w_sp = (w_sp[0] * f, w_sp[1] * f, w_sp[2] * f)
    if k.rate_feedforward:                                    # R_e w^d
        w_sp = (w_sp[0] + (e[0] * w_d[0] + e[1] * w_d[1] + e[2] * w_d[2]),
                w_sp[1] + (e[3] * w_d[0] + e[4] * w_d[1] + e[5] * w_d[2]),
                w_sp[2] + (e[6] * w_d[0] + e[7] * w_d[1] + e[8] * w_d[2]))
    e_w = (w_sp[0] - w[0], w_sp[1] - w[1], w_sp[2] - w[2])
    for i in range(3):
        v = integral[i] + e_w[i] * k.dt
        integral[i] = min(max(v, -k.i_max[i]), k.i_max[i])
    if flags[0] != 0.0:
        for i in range(3):
            dw_filt[i] = dw_filt[i] + k.alpha * ((w[i] - w_prev[i]) / k.dt - dw_filt[i])
    for i in range(3):
        w_prev[i] = w[i]
    flags[0] = 1.0
    dw_cmd = (k.kp[0] * e_w[0] + k.ki[0] * integral[0] - k.kd[0] * dw_filt[0],
              k.kp[1] * e_w[1] + k.ki[1] * integral[1] - k.kd[1] * dw_filt[1],
              k.kp[2] * e_w[2] + k.ki[2] * integral[2] - k.kd[2] * dw_filt[2])
    if k.accel_feedforward:
        dw_cmd = (dw_cmd[0] + dw_d[0], dw_cmd[1] + dw_d[1], dw_cmd[2] + dw_d[2])
    Jd = mat_vec(k.J, dw_cmd)
    g = cross(w, mat_vec(k.J, w))
    return (Jd[0] + g[0], Jd[1] + g[1], Jd[2] + g[2])


@njit(**NB)
def clamp_nb(a, pos, continuous_branch, g):
    """PIDFFController.clamp of the 3-tuple ``a``."""
    c = (a[0], a[1], a[2] + g)
    if continuous_branch:
        n = norm(c)
        if n <= pos.c_max:
            return (c[0], c[1], c[2] - g)
        f = pos.c_max / n
        return (c[0] * f, c[1] * f, c[2] * f - g)
    cz = min(max(c[2], pos.c_z_min), pos.c_max)
    h0, h1 = c[0], c[1]
    h_norm = math.sqrt(h0 * h0 + h1 * h1)
    h_max = min(cz * pos.tan_tilt, math.sqrt(max(pos.c_max * pos.c_max - cz * cz, 0.0)))
    if h_norm > h_max:
        h0, h1 = h0 * (h_max / h_norm), h1 * (h_max / h_norm)
    return (h0, h1, cz - g)


@njit(**NB_LOOP)
def pid_ff_step(t, meas, ref, k, s, out):
    """One attitude step of ``pid-ff`` (the CompiledStep calling convention), after the
    measurement guard."""
    pos, cs = k.pos, s.cascade
    code = guard_nb(t, meas, k.guard, cs.guard, cs.rpm_pred, out.scalars)
    if code != KERNEL_OK:
        return code
    meas = cs.guard.meas
    D = ref.D
    e_p = (D[0, 0] - meas.p_W[0], D[0, 1] - meas.p_W[1], D[0, 2] - meas.p_W[2])
    for i in range(3):
        v = s.integral[i] + e_p[i] * pos.dt
        s.integral[i] = min(max(v, -pos.i_max[i]), pos.i_max[i])
    a_ref = (D[2, 0] + pos.kp[0] * e_p[0] + pos.kd[0] * (D[1, 0] - meas.v_W[0]) + pos.ki[0] * s.integral[0],
             D[2, 1] + pos.kp[1] * e_p[1] + pos.kd[1] * (D[1, 1] - meas.v_W[1]) + pos.ki[1] * s.integral[1],
             D[2, 2] + pos.kp[2] * e_p[2] + pos.kd[2] * (D[1, 2] - meas.v_W[2]) + pos.ki[2] * s.integral[2])
    f = k.flat
    a_des = clamp_nb(a_ref, pos, k.continuous_branch, f.g)
    zero = (0.0, 0.0, 0.0)
    T, _, _, x_b, y_b, z_b, w_d, dw_d, _ = flat_core(
        a_des, zero, zero, ref.Y[0], 0.0, 0.0, f.mass, f.g, vec3(cs.y_prev),
        k.continuous_branch and cs.flags[HAVE_PREV] != 0.0, f.eps_axis, f.eps_cos, f.c_min, True)
    write_cols(out.R_WB_des, x_b, y_b, z_b)
    write3(out.w_B_des, w_d)
    write3(out.dw_B_des, dw_d)
    write3(cs.y_prev, y_b)
    cs.flags[HAVE_PREV] = 1.0
    for i in range(3):
        out.p_W_des[i], out.v_W_des[i], out.a_W_des[i] = D[0, i], D[1, i], a_des[i]
    p = s.pid
    tq = pid_torque_core(meas.R_WB, vec3(meas.w_B), x_b, y_b, z_b, w_d, dw_d, k.pid, p.integral, p.dw_filt,
                         p.w_prev, p.flags)
    return finish_nb(tq, T, k.alloc, k.lead, cs.rpm_pred, cs.rpm_rate, out)


@njit(**NB_LOOP)
def mpc_pid_step(t, meas, ref, k, s, out):
    """One attitude step of ``mpc-pid``: the MPC's plan -> flatness -> the attitude PID ->
    Eq. (43) -> motor lead, after the measurement guard."""
    code = guard_nb(t, meas, k.guard, s.guard, s.rpm_pred, out.scalars)
    if code != KERNEL_OK:
        return code
    meas = s.guard.meas
    zero = (0.0, 0.0, 0.0)
    T, x_b, y_b, z_b, w_d, dw_d = desired_attitude_nb(t, ref, k, s, zero, zero, out)
    tq = pid_torque_core(meas.R_WB, vec3(meas.w_B), x_b, y_b, z_b, w_d, dw_d, k.law, s.integral, s.dw_filt,
                         s.w_prev, s.pid_flags)
    return finish_nb(tq, T, k.alloc, k.lead, s.rpm_pred, s.rpm_rate, out)
