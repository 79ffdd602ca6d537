"""The closed loop: plant at the physics rate, controllers at their own rates, a flight log.

The runner owns time. Every ``dt_position`` it calls ``controller.plan`` (the
position level, 20 Hz in Sec. 4.2), every ``dt_attitude`` it calls
``controller.update`` (the attitude level, 200 Hz) and holds the motor command
until the next call, integrating the plant with RK4 at ``dt_physics`` (1 ms).
Controllers see only :class:`~quadmpc.sensors.Measurement` objects, never the
true state.
"""
from __future__ import annotations

import csv
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .plant import NO_DISTURBANCE, P, Plant, Q, RPM, V, W
from .control.allocation import AllocationError
from .references import TabulatedReference
from .sensors import NO_NOISE, Sensor, rng_streams
from .so3 import quat_to_rot, rot_to_euler_zxy

__all__ = ["Command", "Controller", "SimConfig", "FlightLog", "FlightResult", "simulate",
           "LOG_COLUMNS", "read_log_csv"]


@dataclass(frozen=True)
class Command:
    """What the attitude level returns (held until its next call).

    Attributes
    ----------
    rpm : (4,) commanded motor speeds, RPM
    thrust : float, desired total thrust, N
    torque : (3,) desired body torque, N m
    R_des : (3, 3) desired attitude; w_des, dw_des : (3,) rad/s, rad/s^2 (body frame)
    p_des, v_des, a_des : (3,) the position level's plan at this time (world frame)
    solver_ok : bool, whether the last position-level solve succeeded
    solve_ms : float, wall time of the last position-level solve, ms (NaN if none)
    saturated : bool, whether the allocation hit a motor limit
    mpc_failures : int, failed position-level solves so far
    """

    rpm: np.ndarray
    thrust: float
    torque: np.ndarray
    R_des: np.ndarray
    w_des: np.ndarray
    dw_des: np.ndarray
    p_des: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    v_des: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    a_des: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    solver_ok: bool = True
    solve_ms: float = float("nan")
    saturated: bool = False
    mpc_failures: int = 0


class Controller:
    """The interface every controller implements (the paper's, the baselines, adapters).

    ``plan`` runs at the position rate, ``update`` at the attitude rate; both receive
    the measured state and the reference. State a controller keeps is cleared by
    ``reset``.
    """

    name = "controller"

    def reset(self):
        pass

    def plan(self, t, meas, reference):
        pass

    def update(self, t, meas, reference) -> Command:  # pragma: no cover - interface
        raise NotImplementedError


@dataclass(frozen=True)
class SimConfig:
    """Rates and limits of a simulated flight.

    Attributes
    ----------
    t_final : float, s
    dt_physics : float, s (RK4 step; 1 ms)
    dt_attitude : float, s (attitude level; 1/200 s, Sec. 4.2)
    dt_position : float, s (position level; 1/20 s, Sec. 4.2)
    max_position : float, m (a run beyond it has diverged)
    max_speed : float, m/s
    max_rate : float, rad/s
    plant_backend : "numba" (compiled) or "numpy" (the plain reference), see Plant
    fast_loop : bool
        Let :func:`simulate` fly a compiled ``MPCController`` through the compiled loop of
        :mod:`quadmpc._loop` (the same log to round-off and the same status, about 5x
        faster, benchmarks/closed_loop.py) when it can: a position reference, the built-in
        sensor, the numba plant. False forces the Python loop below.
    """

    t_final: float = 20.0
    dt_physics: float = 1e-3
    dt_attitude: float = 5e-3
    dt_position: float = 5e-2
    max_position: float = 1e3
    max_speed: float = 100.0
    max_rate: float = 200.0
    plant_backend: str = "numba"
    fast_loop: bool = True

    def __post_init__(self):
        for k in ("t_final", "dt_physics", "dt_attitude", "dt_position"):
            val = getattr(self, k)
            if not (np.isfinite(val) and val > 0):
                raise ValueError(f"{k}: must be a positive number, got {val}")
        for fast, slow in (("dt_physics", "dt_attitude"), ("dt_attitude", "dt_position")):
            ratio = getattr(self, slow) / getattr(self, fast)
            if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
                raise ValueError(f"{slow} must be a whole multiple of {fast}")


LOG_COLUMNS = (
    "t", "x", "y", "z", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "wx", "wy", "wz",
    "x_ref", "y_ref", "z_ref", "yaw_ref",
    "motor1_rpm", "motor2_rpm", "motor3_rpm", "motor4_rpm",
    "f_ext_x", "f_ext_y", "f_ext_z", "tau_ext_x", "tau_ext_y", "tau_ext_z",
    "ax", "ay", "az", "roll", "pitch", "yaw",
    "x_meas", "y_meas", "z_meas", "vx_meas", "vy_meas", "vz_meas", "ax_meas", "ay_meas", "az_meas",
    "roll_meas", "pitch_meas", "yaw_meas", "wx_meas", "wy_meas", "wz_meas",
    "x_des", "y_des", "z_des", "vx_des", "vy_des", "vz_des", "ax_des", "ay_des", "az_des",
    "roll_des", "pitch_des", "yaw_des", "wx_des", "wy_des", "wz_des", "dwx_des", "dwy_des", "dwz_des",
    "thrust_cmd", "tau_x_cmd", "tau_y_cmd", "tau_z_cmd",
    "motor1_cmd_rpm", "motor2_cmd_rpm", "motor3_cmd_rpm", "motor4_cmd_rpm",
    "solver_ok", "solve_ms", "saturated", "mpc_failures",
)


class FlightLog:
    """A flight log: one row per attitude-rate step, columns of :data:`LOG_COLUMNS`.

    ``log["x"]`` is a column (time first); ``log.data`` the (n, k) array.
    """

    def __init__(self, data, columns=LOG_COLUMNS):
        self.data = np.asarray(data, dtype=float).reshape(-1, len(columns))
        self.columns = tuple(columns)
        self._index = {c: i for i, c in enumerate(self.columns)}

    def __getitem__(self, name):
        if isinstance(name, (list, tuple)):
            return self.data[:, [self._index[n] for n in name]]
        return self.data[:, self._index[name]]

    def __len__(self):
        return len(self.data)

    @property
    def t(self):
        return self["t"]

    def position(self):
        return self[["x", "y", "z"]]

    def reference_position(self):
        return self[["x_ref", "y_ref", "z_ref"]]

    def to_csv(self, path):
        """Write the log as CSV with one header line (written to a temporary file, then
        renamed, so an interrupted write never leaves a half file under the final name)."""
        path = Path(path)
        tmp = path.with_name(path.name + ".part")
        with open(tmp, "w", newline="") as f:
            f.write(",".join(self.columns) + "\n")
            np.savetxt(f, self.data, delimiter=",", fmt="%.9g")
        tmp.replace(path)


def read_log_csv(path):
    """Load a log written by :meth:`FlightLog.to_csv`."""
    with open(path, newline="") as f:
        header = next(csv.reader(f))
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return FlightLog(data, header)


@dataclass
class FlightResult:
    """The result of one flight.

    Attributes
    ----------
    log : FlightLog
    status : str
        ``"ok"``, or a readable reason the run stopped (e.g. ``"diverged at t=3.215 s:
        speed 104 m/s above 100"``).
    controller : str
    wall_time : float, s
    """

    log: FlightLog
    status: str
    controller: str = ""
    wall_time: float = 0.0

    @property
    def ok(self):
        return self.status == "ok"


def _check_state(t, x, cfg):
    if not np.all(np.isfinite(x)):
        return f"non-finite state at t={t:.3f} s"
    if np.max(np.abs(x[P])) > cfg.max_position:
        return f"diverged at t={t:.3f} s: position beyond {cfg.max_position:g} m"
    speed = float(np.linalg.norm(x[V]))
    if speed > cfg.max_speed:
        return f"diverged at t={t:.3f} s: speed {speed:.3g} m/s above {cfg.max_speed:g}"
    rate = float(np.linalg.norm(x[W]))
    if rate > cfg.max_rate:
        return f"diverged at t={t:.3f} s: body rate {rate:.3g} rad/s above {cfg.max_rate:g}"
    return None


def _row(t, x, a_true, meas, ref_sample, cmd, f_ext, tau_ext):
    r = np.empty(len(LOG_COLUMNS))
    r[0] = t
    r[1:14] = x[:13]
    r[14:17] = ref_sample[0]
    r[17] = ref_sample[1]
    r[18:22] = x[RPM]
    r[22:25] = f_ext
    r[25:28] = tau_ext
    r[28:31] = a_true
    r[31:34] = rot_to_euler_zxy(quat_to_rot(x[Q]))
    r[34:37], r[37:40], r[40:43] = meas.p, meas.v, meas.a
    r[43:46] = rot_to_euler_zxy(meas.R)
    r[46:49] = meas.w
    r[49:52], r[52:55], r[55:58] = cmd.p_des, cmd.v_des, cmd.a_des
    r[58:61] = rot_to_euler_zxy(cmd.R_des)
    r[61:64], r[64:67] = cmd.w_des, cmd.dw_des
    r[67] = cmd.thrust
    r[68:71] = cmd.torque
    r[71:75] = cmd.rpm
    r[75], r[76], r[77], r[78] = cmd.solver_ok, cmd.solve_ms, cmd.saturated, cmd.mpc_failures
    return r


def _reference_pose(reference, t):
    """(position, yaw) of a position reference, or (nan, attitude-yaw) for an attitude one."""
    s = reference.sample(t)
    if hasattr(s, "p"):
        return s.p, s.yaw
    return np.full(3, np.nan), s.euler[2]


def simulate(vehicle, controller, reference, x0, config=SimConfig(), noise=NO_NOISE,
             disturbance=NO_DISTURBANCE, seed=0, sensor=None):
    """Fly ``controller`` on ``vehicle`` along ``reference`` from state ``x0``.

    Parameters
    ----------
    vehicle : Vehicle
        The true vehicle (the controller may hold a different, nominal one).
    controller : Controller
    reference : a position reference (``sample(t).p``) or an attitude reference
    x0 : (17,) initial state (see :mod:`quadmpc.plant`)
    config : SimConfig
    noise : ObservationNoise
    disturbance : Disturbance
    seed : int
        Seeds the observation errors; the same seed gives the same flight, bit for bit.
    sensor : Sensor, optional
        Overrides ``noise``/``seed`` (e.g. a faulty sensor).

    Returns
    -------
    FlightResult
        Never raises for a flight that goes wrong: the status says what happened.
    """
    cfg = config
    if (cfg.fast_loop and getattr(controller, "compiled", False) and sensor is None
            and cfg.plant_backend == "numba" and hasattr(reference, "sample_many")):
        from ._loop import simulate_compiled  # the 200 Hz level compiled (issue 5)
        return simulate_compiled(vehicle, controller, reference, x0, cfg, noise, disturbance, seed)
    plant = Plant(vehicle, cfg.dt_physics, disturbance, backend=cfg.plant_backend)
    if sensor is None:
        sensor = Sensor(noise, rng_streams(seed, 1)[0])
    n_sub = int(round(cfg.dt_attitude / cfg.dt_physics))
    n_plan = int(round(cfg.dt_position / cfg.dt_attitude))
    n_steps = int(round(cfg.t_final / cfg.dt_attitude))
    if hasattr(reference, "sample_many"):  # one vectorised evaluation on the attitude grid
        reference = TabulatedReference(reference, 0.0, cfg.dt_attitude, n_steps + 1)
    controller.reset()
    x = np.array(x0, dtype=float)
    rows, status = [], "ok"
    wall0 = time.perf_counter()
    for k in range(n_steps + 1):
        t = k * cfg.dt_attitude
        reason = _check_state(t, x, cfg)
        if reason:
            status = reason
            break
        a_true = plant.acceleration(t, x)
        meas = sensor.measure(t, x, a_true)
        try:
            if k % n_plan == 0:
                controller.plan(t, meas, reference)
            cmd = controller.update(t, meas, reference)
        except (FloatingPointError, AllocationError) as e:  # a stage detected a non-finite number
            status = f"controller stopped at t={t:.3f} s: {e}"
            break
        if not np.all(np.isfinite(cmd.rpm)):
            status = f"controller stopped at t={t:.3f} s: non-finite motor command"
            break
        rows.append(_row(t, x, a_true, meas, _reference_pose(reference, t), cmd,
                         disturbance.force(t), disturbance.torque(t)))
        if k == n_steps:
            break
        x = plant.advance(t, x, cmd.rpm, n_sub)
    wall = time.perf_counter() - wall0
    return FlightResult(FlightLog(np.array(rows)), status, getattr(controller, "name", ""), wall)
