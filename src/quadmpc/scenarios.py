"""The paper's scenarios (Sec. 4) and a one-call runner for them.

Each scenario fixes what the paper fixes: reference, initial state, duration, the
observation errors and disturbances, the controllers it compares and the windows of
its MSE table, with the paper's numbers for side-by-side reports.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from .metrics import tracking_metrics
from .plant import NO_DISTURBANCE, Disturbance, constant_force_window, make_state
from .references import (AcrobaticLoopReference, AggressiveReference, AttitudeReference,
                         LemniscateReference)
from .sensors import NO_NOISE, SEC41, TABLE6, SampledTorqueNoise, rng_streams
from .sim import SimConfig, simulate
from .so3 import euler_zxy_to_rot, log_so3, quat_to_rot
from .vehicle import PAPER

__all__ = ["Scenario", "SCENARIOS", "get_scenario", "RunResult", "run_scenario",
           "normal_operating_torque"]


def normal_operating_torque(vehicle, reference, t_final, dt=0.01):
    """Largest torque norm (N m) the attitude reference needs without disturbance:
    max over t of ``|J dw^d + w^d x J w^d|`` (docs/design/sensors-and-disturbances.md "Torque disturbance")."""
    J = vehicle.inertia
    best = 0.0
    for t in np.arange(0.0, t_final + 1e-9, dt):
        s = reference.sample(t)
        best = max(best, float(np.linalg.norm(J @ s.dw_B + np.cross(s.w_B, J @ s.w_B))))
    return best


@dataclass(frozen=True)
class Scenario:
    """One of the paper's simulations.

    Attributes
    ----------
    name, title : str
    section : str, the paper's section
    make_reference : callable -> reference
    p0 : (3,) initial position, m (at rest, level, motors at hover speed)
    t_final : float, s
    windows : tuple of (t0, t1), the MSE windows of the paper's table
    controllers : tuple of str, the controllers the paper compares here
    noise : ObservationNoise
    force : (f_W (3,) N, t_on s, t_off s) or None
    torque_noise_share : float, share of the normal operating torque (Sec. 4.1), or 0
    attitude_only : bool, Sec. 4.1's attitude test (Eq. 44)
    initial_pitch_error : float, rad (attitude scenarios)
    mpc_overrides : dict of MPCSettings fields for this scenario
    paper : dict controller -> {window label: [x, y, z]} (the paper's table)
    table : str, the paper's table number
    """

    name: str
    title: str
    section: str
    make_reference: Callable
    p0: tuple
    t_final: float
    windows: tuple
    controllers: tuple
    noise: object = NO_NOISE
    force: tuple | None = None
    torque_noise_share: float = 0.0
    attitude_only: bool = False
    initial_pitch_error: float = 0.0
    mpc_overrides: dict = field(default_factory=dict)
    paper: dict = field(default_factory=dict)
    table: str = ""


_W = lambda *ws: tuple(ws)  # noqa: E731

SCENARIOS = {s.name: s for s in [
    Scenario("attitude", "Attitude tracking, Eq. (44), no disturbance (Fig. 3)", "4.1",
             AttitudeReference, (0.0, 0.0, 1.0), 10.0, _W((0, 2), (2, 10), (0, 10)), ("proposed",),
             attitude_only=True, initial_pitch_error=np.deg2rad(30.0)),
    Scenario("attitude-disturbed", "Attitude tracking, Eq. (44), observation errors 0.1 and torque noise (Fig. 4)",
             "4.1", AttitudeReference, (0.0, 0.0, 1.0), 10.0, _W((0, 2), (2, 10), (0, 10)), ("proposed",),
             noise=SEC41, torque_noise_share=0.2, attitude_only=True, initial_pitch_error=np.deg2rad(30.0)),
    Scenario("aggressive", "Aggressive trajectory, Eq. (45) (Fig. 5, Table 3)", "4.2.1",
             AggressiveReference, (0.0, 0.0, 0.0), 20.0, _W((0, 10), (10, 20), (0, 20)),
             ("proposed", "pid-ff", "mpc-pid"), table="3",
             paper={"proposed": {"0-10": [0.4670, 0.0373, 0.2753], "10-20": [6.507e-6, 2.917e-6, 3.559e-6],
                                 "0-20": [0.2335, 0.0186, 0.1376]},
                    "pid-ff": {"0-10": [0.8527, 0.1652, 0.2536], "10-20": [0.2183, 0.1099, 0.0098],
                               "0-20": [0.5355, 0.135, 0.1317]},
                    "mpc-pid": {"0-10": [0.4632, 0.0507, 0.2781], "10-20": [0.0008, 0.0097, 0.0007],
                                "0-20": [0.2320, 0.0302, 0.1394]}}),
    Scenario("lemniscate", "Lemniscate of Bernoulli, Eq. (46) (Fig. 6, Table 4)", "4.2.2",
             LemniscateReference, (0.0, 4.0, 1.0), 12.0, _W((0, 6), (6, 12), (0, 12)),
             ("proposed", "pid-ff", "mpc-pid"), table="4",
             paper={"proposed": {"0-6": [0.0420, 0.0074, 1.4256e-6], "6-12": [5.027e-5, 5.128e-5, 4.127e-7],
                                 "0-12": [0.0210, 0.0037, 9.191e-7]},
                    "pid-ff": {"0-6": [0.0832, 0.0049, 0.0045], "6-12": [0.0079, 0.0075, 0.0032],
                               "0-12": [0.0455, 0.0062, 0.0038]},
                    "mpc-pid": {"0-6": [0.0451, 0.0070, 0.0008], "6-12": [0.0013, 0.0025, 0.0020],
                                "0-12": [0.0232, 0.0047, 0.0014]}}),
    Scenario("acrobatic", "Acrobatic loop, Eq. (47) (Figs. 7-8, Table 5)", "4.2.3",
             AcrobaticLoopReference, (0.0, 0.0, 1.0), 8.0, _W((0, 4), (4, 8), (0, 8)),
             ("proposed", "mpc-pid"), mpc_overrides={"inverted": True, "box": "adaptive", "thrust_fraction": 1.0,
                                                  "rate_limit": 10.0},
             table="5",
             paper={"proposed": {"0-4": [0.2486, 0.0, 0.3217], "4-8": [2.404e-4, 0.0, 3.26e-4],
                                 "0-8": [0.1244, 0.0, 0.1610]}}),
    Scenario("aggressive-disturbed", "Eq. (45) with Table 6 errors and a [2.5, 2, 1.5] N force, 9-11 s (Fig. 9, Table 7)",
             "4.2.4", AggressiveReference, (0.0, 0.0, 0.0), 20.0, _W((0, 8), (8, 12), (12, 20)), ("proposed",),
             noise=TABLE6, force=((2.5, 2.0, 1.5), 9.0, 11.0), table="7",
             paper={"proposed": {"0-8": [0.5846, 0.0469, 0.3450], "8-12": [0.2929, 0.0951, 0.1592],
                                 "12-20": [1.518e-4, 1.1e-4, 4.923e-5]}}),
]}


def get_scenario(name):
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(f"unknown scenario '{name}' (known: {', '.join(SCENARIOS)})") from None


@dataclass
class RunResult:
    """One controller flown on one scenario.

    Attributes
    ----------
    scenario, controller : str
    status : str ("ok" or the reason)
    mse : dict window label -> (3,) m^2 (attitude scenarios: roll/pitch/yaw error, rad^2)
    rmse, max_error : (3,)
    mpc_solve_ms : (median, p99) or None
    mpc_failures : int or None
        Failed position-level solves of the flight (the log's last ``mpc_failures``); None
        without a flight log.
    log : FlightLog or None (plan-only runs have a small log of their own)
    """

    scenario: str
    controller: str
    status: str
    mse: dict
    rmse: np.ndarray
    max_error: np.ndarray
    mpc_solve_ms: tuple | None
    log: object = None
    wall_time: float = 0.0
    mpc_failures: int | None = None


def _initial_state(sc, vehicle, reference):
    R0 = np.eye(3)
    if sc.attitude_only:
        phi, th, psi = reference.sample(0.0).euler
        R0 = euler_zxy_to_rot(phi, th - sc.initial_pitch_error, psi)
    return make_state(p=sc.p0, R=R0, vehicle=vehicle)


def _disturbance(sc, vehicle, reference, seed):
    force = constant_force_window(*sc.force) if sc.force else None
    torque = None
    if sc.torque_noise_share > 0:
        amp = sc.torque_noise_share * normal_operating_torque(vehicle, reference, sc.t_final)
        torque = SampledTorqueNoise(np.full(3, amp), 0.2, sc.t_final, rng_streams(seed, 2)[1])
    if force is None and torque is None:
        return NO_DISTURBANCE
    return Disturbance(force_W=force, torque_B=torque)


def attitude_errors(log):
    """Per-sample attitude error of a log as a rotation vector (rad), body frame."""
    out = np.empty((len(log), 3))
    q = log[["qw", "qx", "qy", "qz"]]
    des = log[["roll_des", "pitch_des", "yaw_des"]]
    for i in range(len(log)):
        out[i] = log_so3(quat_to_rot(q[i]).T @ euler_zxy_to_rot(*des[i]))
    return out


def scenario_controller(sc, controller, vehicle):
    """The controller :func:`run_scenario` flies on scenario ``sc``: the registered name
    ``controller`` built for ``vehicle`` (the nominal one) with the scenario's MPC settings; on
    an attitude scenario, the attitude law alone with that controller's gains."""
    from .control.controllers import AttitudeOnlyController
    from .control.registry import controller_spec, make_controller
    from .control.attitude import PAPER_LITERAL_GAINS, PROPOSED_GAINS
    sc = get_scenario(sc) if isinstance(sc, str) else sc
    if sc.attitude_only and controller_spec(controller).attitude_only is not None:
        return controller_spec(controller).attitude_only(vehicle)
    if sc.attitude_only:
        gains = PAPER_LITERAL_GAINS if controller == "paper-literal" else PROPOSED_GAINS
        return AttitudeOnlyController(vehicle, gains, name=controller)
    return make_controller(controller, vehicle, mpc_overrides=sc.mpc_overrides)


def run_scenario(sc, controller="proposed", seed=0, *, vehicle=PAPER, windows=None,
                 plan_only=False, controller_vehicle=None, config=None, faults=(), wind=None, disturbance=None):
    """Fly one controller on scenario ``sc`` and measure it as the paper's tables do
    (``faults``: injected faults; ``wind``: the wind, :mod:`quadmpc.wind`; both as
    :func:`quadmpc.sim.simulate` takes them; ``disturbance``: a
    :class:`~quadmpc.plant.Disturbance` that replaces the scenario's force and torque). ``controller`` is a registered
    name, or a controller :func:`scenario_controller` made for this scenario (simulate resets
    it: a campaign worker flies one flight after flight)."""
    sc = get_scenario(sc) if isinstance(sc, str) else sc
    windows = tuple(windows) if windows else sc.windows
    reference = sc.make_reference()
    nominal = controller_vehicle or vehicle
    if plan_only:
        return _run_plan_only(sc, controller, reference, nominal, windows)
    if isinstance(controller, str):
        ctrl = scenario_controller(sc, controller, nominal)
    else:
        ctrl, controller = controller, controller.name
    cfg = config or SimConfig(t_final=sc.t_final)
    res = simulate(vehicle, ctrl, reference, _initial_state(sc, vehicle, reference), cfg,
                   noise=sc.noise, seed=seed, faults=faults,
                   disturbance=_disturbance(sc, vehicle, reference, seed) if disturbance is None else disturbance,
                   wind=wind)
    log = res.log
    if sc.attitude_only:
        err = attitude_errors(log)
        zero = np.zeros_like(err)
        m = tracking_metrics(log.t, err, zero, windows)
    else:
        m = tracking_metrics(log.t, log.position(), log.reference_position(), windows)
    solve = log["solve_ms"]
    k = np.arange(len(log))
    solve = solve[(k % 10 == 0) & np.isfinite(solve)]
    times = (float(np.median(solve)), float(np.percentile(solve, 99))) if len(solve) else None
    fails = log["mpc_failures"]
    failures = int(fails[-1]) if len(fails) and np.isfinite(fails[-1]) else None
    return RunResult(sc.name, controller, res.status, m.mse, m.rmse, m.max_error, times, log, res.wall_time,
                     failures)


def _run_plan_only(sc, controller, reference, vehicle, windows):
    from .control.registry import TUNED_MPC
    from .control.mpc import LinearMPC, MPCSettings, simulate_plan_only
    if sc.attitude_only:
        raise ValueError(f"--plan-only needs a position scenario; '{sc.name}' is an attitude test")
    base = TUNED_MPC if controller == "proposed-tuned" else MPCSettings()
    mpc = LinearMPC(vehicle, replace(base, **sc.mpc_overrides))
    out = simulate_plan_only(mpc, reference, sc.t_final, p0=np.array(sc.p0, float))
    ts, pos = out[0], out[1]
    ref = reference.positions(ts)
    m = tracking_metrics(ts, pos, ref, windows)
    return RunResult(sc.name, controller, "ok", m.mse, m.rmse, m.max_error, None, None)
