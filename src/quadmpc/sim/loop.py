"""The closed loop in Python: plant at the physics rate, the controller at its own rates.

The runner owns time. Every ``controller.plan_period`` it calls ``controller.plan`` (the
position level, 20 Hz in Sec. 4.2), every ``dt_attitude`` it calls ``controller.update``
(the attitude level, 200 Hz) and holds the motor command until the next call,
integrating the plant with RK4 at ``dt_physics`` (1 ms). Controllers see only
:class:`~quadmpc.interfaces.Measurement` objects, never the true state.

:func:`simulate` flies a controller that offers a compiled step
(:class:`~quadmpc.interfaces.CompiledStep`) through the compiled loop of
:mod:`quadmpc.sim.compiled` instead, when it can: the same log to round-off, the same status.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..faults import fault_tables, motor_scale_nb, parse_faults
from ..interfaces import STATUS_OK, AllocationError, ControllerStop, controller_stopped
from ..plant import NO_DISTURBANCE, Q, RPM, Plant, make_state
from ..references import TabulatedReference
from ..sensors import NO_NOISE, Sensor, garbage_stream, rng_streams
from ..so3 import quat_to_rot, rot_to_euler_zxy
from . import log as L
from .check import BAD_COMMAND, OK, check_state_nb, flight_status, state_limits
from .log import LOG_COLUMNS, FlightLog, FlightResult
from .schedule import plan_every

__all__ = ["SimConfig", "simulate", "check_state", "plan_every", "start_state", "compiled_step_of"]


@dataclass(frozen=True)
class SimConfig:
    """Rates and limits of a simulated flight.

    Attributes
    ----------
    t_final : float, s; None: the reference's ``duration`` (:func:`simulate`)
    dt_physics : float, s (RK4 step; 1 ms)
    dt_attitude : float, s (attitude level; 1/200 s, Sec. 4.2); the controller's ``dt``
        must equal it (its motor model and integrators assume it)
    envelope : float or None, m
        Radius of the tube around the reference the true position must stay in; a flight
        that leaves it ends with ``lost at t=... s: position error ... m``
        (:func:`~quadmpc.interfaces.lost_status`). None: no tube (attitude references have none).
    max_position : float, m (a run beyond it has diverged)
    max_speed : float, m/s
    max_rate : float, rad/s
    plant_backend : "numba" (compiled) or "numpy" (the plain reference), see Plant
    fast_loop : bool
        Let :func:`simulate` fly a controller with a compiled step through the compiled
        loop (:mod:`quadmpc.sim.compiled`) when it can: a position reference, the built-in
        sensor, the numba plant. False forces the Python loop.
    """

    t_final: float | None = 20.0
    dt_physics: float = 1e-3
    dt_attitude: float = 5e-3
    envelope: float | None = 10.0
    max_position: float = 1e3
    max_speed: float = 100.0
    max_rate: float = 200.0
    plant_backend: str = "numba"
    fast_loop: bool = True

    def __post_init__(self):
        for k in ("dt_physics", "dt_attitude") + (() if self.t_final is None else ("t_final",)):
            val = getattr(self, k)
            if not (np.isfinite(val) and val > 0):
                raise ValueError(f"{k}: must be a positive number, got {val}")
        ratio = self.dt_attitude / self.dt_physics
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError("dt_attitude must be a whole multiple of dt_physics")
        if self.envelope is not None and (isinstance(self.envelope, bool) or not self.envelope > 0):
            raise ValueError(f"envelope: must be a positive distance in metres (or None), got {self.envelope!r}")

    @property
    def envelope_m(self):
        """The envelope's radius, m (inf without one)."""
        return float("inf") if self.envelope is None else float(self.envelope)


def compiled_step_of(controller):
    """The controller's :class:`~quadmpc.interfaces.CompiledStep`, or None if it has none or
    is not ``compiled``. A class that overrides ``update`` below the class that gave the
    compiled step is refused (TypeError): the compiled loop would run the step, not the override."""
    if not getattr(controller, "compiled", False) or not callable(getattr(controller, "compiled_step", None)):
        return None
    mro = type(controller).__mro__
    owner = next(c for c in mro if "compiled_step" in c.__dict__)
    for c in mro[:mro.index(owner)]:
        if "update" in c.__dict__:
            raise TypeError(f"{c.__name__} overrides update: the compiled loop would not call it; give it its own "
                            "compiled_step or fly it with SimConfig(fast_loop=False)")
    return controller.compiled_step()


def start_state(vehicle, reference):
    """At rest, level, motors at hover speed, on the reference's first point."""
    return make_state(p=np.asarray(reference.positions([0.0]), dtype=float)[0], vehicle=vehicle)


def check_state(t, x, cfg, p_ref=None):
    """The reason a flight has diverged or is lost at ``(t, x)``, or None: a non-finite state,
    the true position farther than ``cfg.envelope`` from the reference position ``p_ref`` (m;
    NaN or None: no reference position), then the limits on position, speed and rate (the
    order and the strings of :mod:`quadmpc.sim.check`, which every loop shares)."""
    lim = state_limits(cfg.max_position, cfg.max_speed, cfg.max_rate, cfg.envelope)
    p = np.full(3, np.nan) if p_ref is None else np.ascontiguousarray(p_ref, dtype=float)
    value = np.zeros(1)
    code = check_state_nb(np.ascontiguousarray(x, dtype=float), p, lim, value)
    return None if code == OK else flight_status(code, t, value, lim)


def _row(t, x, a_true, meas, ref_sample, cmd, f_ext, tau_ext, wind, f_aero):
    r = np.empty(len(LOG_COLUMNS))
    r[L.T_] = t
    r[L.STATE:L.STATE + 13] = x[:13]
    r[L.REF:L.REF + 3] = ref_sample[0]
    r[L.REF + 3] = ref_sample[1]
    r[L.RPM:L.RPM + 4] = x[RPM]
    r[L.F_EXT:L.F_EXT + 3] = f_ext
    r[L.TAU_EXT:L.TAU_EXT + 3] = tau_ext
    r[L.ACC:L.ACC + 3] = a_true
    r[L.EULER:L.EULER + 3] = rot_to_euler_zxy(quat_to_rot(x[Q]))
    r[L.P_MEAS:L.P_MEAS + 3], r[L.V_MEAS:L.V_MEAS + 3], r[L.A_MEAS:L.A_MEAS + 3] = meas.p_W, meas.v_W, meas.a_W
    # a measured attitude that is off (NaN) logs NaN angles, not the gimbal-lock branch NaN falls into
    r[L.EULER_MEAS:L.EULER_MEAS + 3] = rot_to_euler_zxy(meas.R_WB) if np.all(np.isfinite(meas.R_WB)) else np.nan
    r[L.W_MEAS:L.W_MEAS + 3] = meas.w_B
    r[L.P_DES:L.P_DES + 3], r[L.V_DES:L.V_DES + 3], r[L.A_DES:L.A_DES + 3] = cmd.p_W_des, cmd.v_W_des, cmd.a_W_des
    r[L.EULER_DES:L.EULER_DES + 3] = rot_to_euler_zxy(cmd.R_WB_des)
    r[L.W_DES:L.W_DES + 3], r[L.DW_DES:L.DW_DES + 3] = cmd.w_B_des, cmd.dw_B_des
    r[L.THRUST_CMD] = cmd.thrust
    r[L.TORQUE_CMD:L.TORQUE_CMD + 3] = cmd.torque_B
    r[L.RPM_CMD:L.RPM_CMD + 4] = cmd.rpm
    r[L.SOLVER_OK], r[L.SOLVE_MS] = cmd.solver_ok, cmd.solve_ms
    r[L.SATURATED], r[L.MPC_FAILURES] = cmd.saturated, cmd.mpc_failures
    r[L.WIND:L.WIND + 3] = wind
    r[L.F_AERO:L.F_AERO + 3] = f_aero
    return r


def _reference_pose(reference, t):
    """(position, yaw) of a position reference, or (nan, attitude-yaw) for an attitude one."""
    s = reference.sample(t)
    if hasattr(s, "p"):
        return s.p, s.yaw
    return np.full(3, np.nan), s.euler[2]


def simulate(vehicle, controller, reference, x0=None, config=None, *, noise=NO_NOISE,
             disturbance=NO_DISTURBANCE, seed=0, sensor=None, faults=(), wind=None):
    """Fly ``controller`` on ``vehicle`` along ``reference``.

    Parameters
    ----------
    vehicle : Vehicle
        The true vehicle (the controller may hold a different, nominal one).
    controller : Controller
        A controller object (:class:`~quadmpc.interfaces.Controller`); the loop knows no
        controller by name (``quadmpc.simulate``, the front door, also takes a registry name).
    reference : a position reference (``sample(t).p``) or an attitude reference
    x0 : (17,) initial state (see :mod:`quadmpc.plant`); default at rest, level, motors at
        hover speed, on the reference's first point
    config : SimConfig; default ``SimConfig()`` to the end of the reference (its ``duration``)
    noise : ObservationNoise
    disturbance : Disturbance
    seed : int
        Seeds the observation errors; the same seed gives the same flight, bit for bit.
    sensor : Sensor, optional
        Overrides ``noise``/``seed`` (e.g. a sensor of one's own); not with sensor faults.
    faults : sequence of str or Fault
        Injected faults, ``UNIT:TYPE[=VALUE]@START[-END]`` (:mod:`quadmpc.faults`): sensor
        faults act on the measurement, motor faults on the plant, the same in both loops.
    wind : callable or None
        ``t -> (3,)`` wind at the vehicle, world frame, m/s (:mod:`quadmpc.wind`; None: still
        air). It acts through the vehicle's aerodynamic terms only; on a vehicle without
        them it has no effect, and a warning says so.

    Returns
    -------
    FlightResult
        Never raises for a flight that goes wrong: the status says what happened.
    """
    if isinstance(controller, str):
        raise TypeError(f"quadmpc.sim.simulate takes a controller object, not the name {controller!r}: build it with "
                        "quadmpc.make_controller(name, vehicle), or call quadmpc.simulate, which takes a name")
    if config is None or config.t_final is None:
        duration = float(getattr(reference, "duration", np.inf))
        if not np.isfinite(duration) or duration <= 0.0:
            raise ValueError("simulate: the reference has no finite duration; pass config=SimConfig(t_final=...)")
        from dataclasses import replace
        config = replace(config or SimConfig(), t_final=duration)
    if x0 is None:
        x0 = start_state(vehicle, reference)
    cfg = config
    faults = parse_faults(faults, cfg.t_final)
    if sensor is not None and any(f.is_sensor for f in faults):
        raise ValueError("simulate: sensor faults act on the built-in sensor; do not pass sensor= with them")
    n_plan = plan_every(controller, cfg)
    if (cfg.fast_loop and sensor is None and cfg.plant_backend == "numba" and hasattr(reference, "sample_many")
            and compiled_step_of(controller) is not None):
        from .compiled import simulate_compiled
        return simulate_compiled(vehicle, controller, reference, x0, cfg, noise, disturbance, seed, faults, wind)
    plant = Plant(vehicle, cfg.dt_physics, disturbance, backend=cfg.plant_backend, wind=wind)
    tables = fault_tables(faults, cfg.dt_attitude)
    scale = np.ones(4)
    if sensor is None:
        sensor = Sensor(noise, rng_streams(seed, 1)[0], faults, cfg.dt_attitude, garbage_stream(seed))
    n_sub = int(round(cfg.dt_attitude / cfg.dt_physics))
    n_steps = int(round(cfg.t_final / cfg.dt_attitude))
    if hasattr(reference, "sample_many"):  # one vectorised evaluation on the attitude grid
        reference = TabulatedReference(reference, 0.0, cfg.dt_attitude, n_steps + 1)
    controller.reset()
    x = np.array(x0, dtype=float)
    rows, status = [], STATUS_OK
    wall0 = time.perf_counter()
    for k in range(n_steps + 1):
        t = k * cfg.dt_attitude
        pose = _reference_pose(reference, t)
        reason = check_state(t, x, cfg, pose[0])
        if reason:
            status = reason
            break
        if len(tables.m_unit):
            motor_scale_nb(k, tables, scale)
            plant.set_motor_scale(scale)
        a_true = plant.acceleration(t, x)
        meas = sensor.measure(t, x, a_true)
        try:
            if n_plan and k % n_plan == 0:
                controller.plan(t, meas, reference)
            cmd = controller.update(t, meas, reference)
        except ControllerStop as e:  # the controller ends the flight on purpose (a fault)
            status = e.status
            break
        except (FloatingPointError, AllocationError) as e:  # a stage detected a non-finite number
            status = controller_stopped(t, e)
            break
        if not np.all(np.isfinite(cmd.rpm)):
            status = flight_status(BAD_COMMAND, t, (), ())
            break
        rows.append(_row(t, x, a_true, meas, pose, cmd, disturbance.force(t), disturbance.torque(t),
                         plant.wind_at(t), plant.aero_force(t, x)))
        if k == n_steps:
            break
        x = plant.advance(t, x, cmd.rpm, n_sub)
    wall = time.perf_counter() - wall0
    return FlightResult(FlightLog(np.array(rows)), status, getattr(controller, "name", ""), wall)
