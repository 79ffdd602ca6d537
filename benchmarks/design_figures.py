"""Reproduce the measurements of the design notes (docs/design/*.md) that no CLI command gives.

Each subcommand flies (or plans, or times) the variants one paragraph of a design note compares and
prints the figures it quotes, next to the default they are compared with::

    python benchmarks/design_figures.py motor-lead         # allocation-and-motors.md, lead=True
    python benchmarks/design_figures.py pid-feedforward    # tuning-and-baselines.md, w^d and dw^d
    python benchmarks/design_figures.py dob-sliding        # disturbance-observer.md, replace_sliding
    python benchmarks/design_figures.py reachable          # allocation-and-motors.md, status-against-the-paper.md
    python benchmarks/design_figures.py acrobatic-floors   # mpc.md, the adaptive box's floor
    python benchmarks/design_figures.py segment-times      # references-and-paths.md, the split of a path's time
    python benchmarks/design_figures.py initial-accel      # status-against-the-paper.md, accel_source
    python benchmarks/design_figures.py saturation         # guard-and-faults.md, the longest saturation
    python benchmarks/design_figures.py arena-hovers       # arena.md, the thrust-coefficient brackets
    python benchmarks/design_figures.py motor-agree        # air.md, the guard's motor_thrust_agree
    python benchmarks/design_figures.py jerk-box-cost      # mpc.md, the jerk box's MPC step time
    python benchmarks/design_figures.py shaper-cost        # robust.md, the reference shaper's CPU
    python benchmarks/design_figures.py build-cost         # campaigns.md, building a controller
    python benchmarks/design_figures.py gym-ctbr           # gymnasium.md, the ctbr expert's gain (needs [gym])
    python benchmarks/design_figures.py dask-closure       # packaging-and-layers.md, the campaign extra's size
    python benchmarks/design_figures.py clipped-transient  # allocation-and-motors.md, the clipped lead's torque
    python benchmarks/design_figures.py side-by-side       # campaigns.md, two processes at once
    python benchmarks/design_figures.py profile-flights    # campaigns.md, where a flight's time goes
    python benchmarks/design_figures.py gym-info           # gymnasium.md, the vector env's info aggregation
    python benchmarks/design_figures.py yaw-weight         # status-against-the-paper.md, the allocation's Q_yaw
    python benchmarks/design_figures.py snap-box           # mpc.md, the isotropic and thrust-aligned snap boxes
    python benchmarks/design_figures.py pid-hover          # tuning-and-baselines.md, pid-ff's slow tail
    python benchmarks/design_figures.py pid-rate-limit     # tuning-and-baselines.md, the k_angle cliff
    python benchmarks/design_figures.py robust-weights     # robust.md, plan-only floors of faster weights
    python benchmarks/design_figures.py robust-variants    # robust.md, the shaper's weights in closed loop
    python benchmarks/design_figures.py rotorpy-rates      # rotorpy.md, RotorPy's step rate (needs [rotorpy])
    python benchmarks/design_figures.py rotorpy-horizon    # rotorpy.md, the horizon reference table
    python benchmarks/design_figures.py rotorpy-se3        # rotorpy.md, against SE3Control, aerodynamics on/off
    python benchmarks/design_figures.py rotorpy-lemniscate # rotorpy.md, Eq. (46) in RotorPy's Environment
    python benchmarks/design_figures.py torque-step        # robust.md, roll and pitch before the thrust

MSE in m^2 per window, seed 0, the paper's vehicle (Table 1), as ``quadmpc run`` measures them.
Run with the package importable (``pip install -e .`` or ``PYTHONPATH=src``).
"""
from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np


def _fmt(v):
    v = np.atleast_1d(np.asarray(v if v is not None else np.nan, float))
    return "[" + ", ".join(f"{x:.3g}" for x in v) + "]"


def _fly(scenario, controller, window):
    """MSE of ``controller`` (a name, or a controller object) on ``scenario`` in ``window``."""
    from quadmpc.scenarios import run_scenario
    r = run_scenario(scenario, controller)
    return r.status, r.mse[window]


def _print(label, scenario, controller, window):
    status, mse = _fly(scenario, controller, window)
    print(f"  {label:<38} {scenario:<21} {window:>6} s  {_fmt(mse)}  ({status})", flush=True)


def motor_lead(_):
    """Eq. (45) 10-20 s with the plan evaluated one attitude step ahead (``lead=True``) and without."""
    from quadmpc.control.registry import make_controller
    from quadmpc.scenarios import get_scenario, scenario_controller
    from quadmpc.vehicle import PAPER
    sc = get_scenario("aggressive")
    print("proposed, plan one attitude step ahead (MPCController(lead=...)):")
    _print("lead=True", "aggressive", make_controller("proposed", PAPER, mpc_overrides=sc.mpc_overrides, lead=True),
           "10-20")
    _print("lead=False (the default)", "aggressive", scenario_controller(sc, "proposed", PAPER), "10-20")


def pid_feedforward(_):
    """mpc-pid with the rate feed-forward w^d alone (the default), with w^d and dw^d, with neither."""
    from quadmpc.control.pid import CascadedPIDAttitude, MPCPIDController, load_baseline_gains
    from quadmpc.control.mpc import MPCSettings
    from quadmpc.vehicle import PAPER
    g = load_baseline_gains()["mpc-pid"]
    print("mpc-pid, CascadedPIDAttitude(rate_feedforward=, accel_feedforward=):")
    for rate, accel, label in ((True, False, "w^d (the default)"), (True, True, "w^d and dw^d"),
                               (False, False, "neither")):
        for scenario, window in (("aggressive", "10-20"), ("lemniscate", "6-12")):
            law = CascadedPIDAttitude(PAPER.inertia, g["attitude"], 5e-3, rate_feedforward=rate,
                                      accel_feedforward=accel)
            ctrl = MPCPIDController(PAPER, MPCSettings(), attitude_law=law, name="mpc-pid", dt_attitude=5e-3)
            _print(label, scenario, ctrl, window)


def dob_sliding(_):
    """proposed-dob with the sliding-mode term (the default), without it (``replace_sliding=True``),
    and without it but its slope h_max / b moved into K1 (K1 = 20); the rejection is Table 7's 8-12 s."""
    from quadmpc.control.attitude import PROPOSED_GAINS
    from quadmpc.control.dob import DOBAttitudeLaw, DOBController
    from quadmpc.scenarios import run_scenario
    from quadmpc.vehicle import PAPER
    variants = (("sliding term kept", PROPOSED_GAINS, False),
                ("replace_sliding=True", PROPOSED_GAINS, True),
                ("replace_sliding=True, K1 = 20", replace(PROPOSED_GAINS, K1=20.0), True))
    print("proposed-dob, DOBAttitudeLaw(gains, replace_sliding=):")
    for scenario, windows in (("aggressive", ("10-20",)), ("lemniscate", ("6-12",)),
                              ("aggressive-disturbed", ("0-8", "8-12"))):
        for label, gains, drop in variants:
            ctrl = DOBController(PAPER)
            ctrl.attitude = DOBAttitudeLaw(PAPER.inertia, gains, replace_sliding=drop)
            r = run_scenario(scenario, ctrl)
            print(f"  {label:<30} {scenario:<21} " + "  ".join(f"{w} s {_fmt(r.mse[w])}" for w in windows)
                  + f"  ({r.status})", flush=True)
    r = run_scenario("aggressive-disturbed", "proposed")
    print(f"  {'proposed':<30} {'aggressive-disturbed':<21} 8-12 s {_fmt(r.mse['8-12'])}  ({r.status})")


def reachable(_):
    """``reachable_allocation`` on proposed (Eq. 47 4-8 s) and proposed-dob (Table 7 0-8 s)."""
    from quadmpc.control.controllers import MPCController
    from quadmpc.control.dob import DOBController
    from quadmpc.control.mpc import MPCSettings
    from quadmpc.scenarios import get_scenario
    from quadmpc.vehicle import PAPER
    ov = get_scenario("acrobatic").mpc_overrides
    print("allocation within the reachable speeds (reachable_allocation=True) against [omega_min, omega_max]:")
    for flag in (False, True):
        ctrl = MPCController(PAPER, replace(MPCSettings(), **ov), reachable_allocation=flag)
        _print(f"proposed, reachable_allocation={flag}", "acrobatic", ctrl, "4-8")
    _print("proposed", "aggressive-disturbed", "proposed", "0-8")
    for flag in (False, True):
        ctrl = DOBController(PAPER, reachable_allocation=flag)
        _print(f"proposed-dob, reachable_allocation={flag}", "aggressive-disturbed", ctrl, "0-8")


def acrobatic_floors(_):
    """Plan-only floors of Eq. (47) 4-8 s: the scenario's settings, the fixed box, no thrust-rate rows."""
    from quadmpc.scenarios import get_scenario, run_scenario
    sc = get_scenario("acrobatic")
    print("plan-only floor of Eq. (47) (MSE, m^2), MPCSettings overrides on top of the scenario's:")
    for label, ov in (("the scenario's (box adaptive, rate_limit 10)", {}),
                      ("box='fixed'", {"box": "fixed"}),
                      ("rate_limit=0 (no thrust-rate rows)", {"rate_limit": 0.0})):
        for name in ("proposed", "proposed-tuned"):
            s = replace(sc, mpc_overrides={**sc.mpc_overrides, **ov})
            r = run_scenario(s, name, plan_only=True)
            print(f"  {name:<15} {label:<46} 0-4 s {_fmt(r.mse['0-4'])}  4-8 s {_fmt(r.mse['4-8'])}",
                  flush=True)


def _distance_to_polyline(q, pts):
    """Distance (m) of each point of ``q`` (n, 3) from the polyline through ``pts``."""
    best = np.full(len(q), np.inf)
    for a, b in zip(pts[:-1], pts[1:]):
        d = b - a
        s = np.clip((q - a) @ d / (d @ d), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(q - (a + s[:, None] * d), axis=1))
    return best


def segment_times(_):
    """Segment times in proportion to the lengths and to their square roots (mean speed 1 m/s)."""
    from quadmpc.references.paths import path_reference
    paths = {  # the two paths of tests/test_paths.py
        "square 2 m, 5 points": [[0.0, 0.0, 1.0], [2.0, 0.0, 1.0], [2.0, 2.0, 1.5], [0.0, 2.0, 1.0], [0.0, 0.0, 1.0]],
        "zigzag": [[0.0, 0.0, 1.0], [0.5, 0.3, 1.0], [3.0, 0.0, 2.0], [3.2, 1.5, 2.0], [1.0, 2.0, 0.5],
                   [0.2, 0.1, 1.0]],
    }
    print("flown length / polyline length, largest distance from the polyline (m), peak |a| (m/s^2);"
          " 20001 samples:")
    for name, pts in paths.items():
        pts = np.asarray(pts, float)
        poly = np.linalg.norm(np.diff(pts, axis=0), axis=1).sum()
        for split in ("length", "sqrt-length"):
            ref = path_reference(pts, speed=1.0, time_split=split)
            ts = np.linspace(0.0, ref.duration, 20001)
            samples = [ref.sample(t) for t in ts]
            q = np.array([s.p for s in samples])
            acc = max(float(np.linalg.norm(s.a)) for s in samples)
            print(f"  {name:<22} T_i ~ {split:<12} {ref.length / poly:.2f}, "
                  f"{_distance_to_polyline(q, pts).max():.2f} m, {acc:.2f}", flush=True)


def pid_hover(_):
    """pid-ff's hover recovery: the error 3-4 s and after 12 s into a 0.54 m offset at rest."""
    from quadmpc.control.registry import make_controller
    from quadmpc.plant import make_state
    from quadmpc.references import ReferenceSample
    from quadmpc.references.base import Reference
    from quadmpc.sim import SimConfig, simulate
    from quadmpc.vehicle import PAPER

    class Point(Reference):
        def __init__(self, p):
            object.__setattr__(self, "duration", 16.0)
            object.__setattr__(self, "p", np.asarray(p, float))

        def sample(self, t):
            z = np.zeros(3)
            return ReferenceSample(t, self.p, z, z, z, z, 0.0, 0.0, 0.0)

        def positions(self, ts):
            return np.tile(self.p, (len(ts), 1))

        def yaws(self, ts):
            return np.zeros(len(ts))

    target = np.array([0.5, -1.0, 2.0])  # tests/test_pid.py's hover recovery
    x0 = make_state(p=target + [0.3, -0.2, -0.4], vehicle=PAPER)
    res = simulate(PAPER, make_controller("pid-ff", PAPER), Point(target), x0, SimConfig(t_final=16.0))
    err = np.linalg.norm(res.log.position() - target, axis=1)
    t = res.log.t
    print(f"pid-ff, hover recovery from {np.linalg.norm([0.3, -0.2, -0.4]):.2f} m ({res.status}):")
    print(f"  largest error 3-4 s: {100 * err[(t >= 3.0) & (t <= 4.0)].max():.2f} cm;"
          f" at 12 s: {100 * err[np.argmin(abs(t - 12.0))]:.2f} cm;"
          f" largest after 12 s: {100 * err[t >= 12.0].max():.2f} cm")


def pid_rate_limit(_):
    """pid-ff on the tuning flight with k_angle 28 (roll/pitch), with and without the 10 rad/s rate limit."""
    from quadmpc.control.pid import load_baseline_gains
    from quadmpc.metrics import tracking_metrics
    from quadmpc.tuning import TUNING_T_FINAL, flight_objective, tuning_flight
    g = load_baseline_gains()["pid-ff"]
    att = g["attitude"]
    print("pid-ff, tuning flight (python -m quadmpc.tuning's): status, MSE summed over axes up to the stop"
          " (m^2), objective:")
    for label, k, rate in (("stored gains", att.k_angle, att.max_rate),
                           ("k_angle 28, rate limit 10 rad/s", (28.0, 28.0, att.k_angle[2]), att.max_rate),
                           ("k_angle 28, no rate limit (1e9 rad/s)", (28.0, 28.0, att.k_angle[2]), 1e9)):
        gains = {**g, "attitude": replace(att, k_angle=tuple(k), max_rate=rate)}
        res = tuning_flight("pid-ff", gains)
        log = res.log
        t_end = float(log.t[-1])
        m = tracking_metrics(log.t, log.position(), log.reference_position(), [(0.0, t_end)])
        mse = float(np.sum(next(iter(m.mse.values()))))
        print(f"  {label:<40} {res.status} (flown to {t_end:.2f} s), MSE {mse:.3g},"
              f" objective {flight_objective(res, TUNING_T_FINAL):.4g}", flush=True)


def robust_weights(_):
    """Plan-only floors of robust's MPC on Eq. (47) with faster weights (RobustSettings fields)."""
    from quadmpc.control.mpc import LinearMPC, simulate_plan_only
    from quadmpc.control.robust import RobustSettings, robust_mpc_settings
    from quadmpc.metrics import tracking_metrics
    from quadmpc.scenarios import get_scenario
    from quadmpc.vehicle import PAPER
    sc = get_scenario("acrobatic")
    ref = sc.make_reference()
    print("robust's MPC, plan-only on Eq. (47), 4-8 s (MSE, m^2):")
    for fields in ({}, {"bandwidth": 12.5, "g2_share": 1e-5}, {"bandwidth": 20.0, "g2_share": 1e-6, "horizon": 50}):
        st = robust_mpc_settings(PAPER, RobustSettings(**fields), sc.mpc_overrides)
        out = simulate_plan_only(LinearMPC(PAPER, st), ref, sc.t_final, p0=np.array(sc.p0, float))
        m = tracking_metrics(out[0], out[1], ref.positions(out[0]), sc.windows)
        label = ", ".join(f"{k}={v:g}" for k, v in fields.items()) or "RobustSettings()"
        print(f"  {label:<40} {_fmt(m.mse['4-8'])}", flush=True)


def initial_accel(_):
    """proposed with the MPC's initial acceleration planned (the default) or measured (``accel_source``)."""
    from quadmpc.control.registry import make_controller
    from quadmpc.scenarios import get_scenario
    from quadmpc.vehicle import PAPER
    print("proposed, MPCController(accel_source=):")
    for scenario, window in (("acrobatic", "4-8"), ("aggressive", "10-20"), ("aggressive-disturbed", "12-20")):
        for source in ("plan", "measured"):
            ctrl = make_controller("proposed", PAPER, mpc_overrides=get_scenario(scenario).mpc_overrides,
                                   accel_source=source)
            _print(f"accel_source={source!r}", scenario, ctrl, window)


# --- RotorPy (the [rotorpy] extra): docs/design/rotorpy.md -------------------------------------
def _rotorpy_fly(params, traj, ctrl, t_final, sim_rate=100, aero=True, windows=None):
    """RMS position error (m) of one flight in RotorPy's Environment, from the trajectory's start
    point and velocity at hover, level; with ``windows``, also the RMS over each (t0, t1)."""
    from rotorpy.environments import Environment
    from rotorpy.vehicles.multirotor import Multirotor
    f0 = traj.update(0.0)
    hover = np.sqrt(params["mass"] * 9.81 / (4.0 * params["k_eta"]))
    x0 = {"x": np.array(f0["x"], float), "v": np.array(f0["x_dot"], float), "q": np.array([0.0, 0.0, 0.0, 1.0]),
          "w": np.zeros(3), "wind": np.zeros(3), "rotor_speeds": np.full(4, hover)}
    env = Environment(vehicle=Multirotor(params, initial_state=x0, aero=aero), controller=ctrl, trajectory=traj,
                      sim_rate=sim_rate)
    res = env.run(t_final=t_final, terminate=False, plot=False, animate_bool=False, verbose=False)
    err = np.linalg.norm(res["state"]["x"] - res["flat"]["x"], axis=1)
    rms = float(np.sqrt(np.mean(err ** 2)))
    if windows is None:
        return rms
    t = res["time"]
    return rms, [float(np.sqrt(np.mean(err[(t >= a) & (t < b)] ** 2))) for a, b in windows]


def _rotorpy_trajectories():
    from rotorpy.trajectories.circular_traj import ThreeDCircularTraj
    from rotorpy.trajectories.lissajous_traj import TwoDLissajous
    return {  # tests/test_rotorpy.py's circle and Lissajous curve, RotorPy's default 3D circle, a faster circle
        "circle r 1 m 0.2 Hz": lambda: ThreeDCircularTraj(center=np.array([0.0, 0.0, 1.0]),
                                                          radius=np.array([1.0, 1.0, 0.0]),
                                                          freq=np.array([0.2, 0.2, 0.0])),
        "Lissajous a=1 b=2": lambda: TwoDLissajous(A=1.0, B=1.0, a=1.0, b=2.0, height=1.0),
        "3D circle": lambda: ThreeDCircularTraj(),
        "circle 0.3 Hz": lambda: ThreeDCircularTraj(center=np.array([0.0, 0.0, 1.0]),
                                                    radius=np.array([1.0, 1.0, 0.0]),
                                                    freq=np.array([0.3, 0.3, 0.0])),
    }


def rotorpy_rates(_):
    """proposed in RotorPy on the circle (5 s) at RotorPy step rates 50, 100, 200 Hz; and with
    ``accel_source="measured"`` at 100 Hz."""
    from rotorpy.vehicles.crazyflie_params import quad_params as cf
    from quadmpc.integrations.rotorpy import RotorPyController
    make = _rotorpy_trajectories()["circle r 1 m 0.2 Hz"]
    print("RotorPyController proposed, Crazyflie, aerodynamics on, circle, 5 s, RMS position error (m):")
    for rate in (50, 100, 200):
        traj = make()
        rms = _rotorpy_fly(cf, traj, RotorPyController(cf, trajectory=traj, dt=1.0 / rate), 5.0, sim_rate=rate)
        print(f"  {rate:>3} Hz: {rms:.4f}", flush=True)
    traj = make()
    rms = _rotorpy_fly(cf, traj, RotorPyController(cf, trajectory=traj, dt=0.01, accel_source="measured"), 5.0)
    print(f"  100 Hz, accel_source='measured': {rms:.4f}")


def rotorpy_horizon(_):
    """proposed in RotorPy (5 s): the horizon from the trajectory object or extrapolated."""
    from rotorpy.vehicles.crazyflie_params import quad_params as cf
    from quadmpc.integrations.rotorpy import RotorPyController
    rows = (("trajectory object", None), ("order 3, whole horizon (default)", (3, None)),
            ("order 2, whole horizon", (2, None)), ("order 4, whole horizon", (4, None)),
            ("order 4, held after 1 s", (4, 1.0)), ("order 3, held after 1 s", (3, 1.0)),
            ("order 2, held after 0.5 s", (2, 0.5)), ("order 0 (hold the position)", (0, None)))
    trajs = _rotorpy_trajectories()
    print("RotorPyController proposed, Crazyflie, aerodynamics on, 5 s, RMS position error (m):")
    print("| horizon reference | " + " | ".join(trajs) + " |")
    for label, ext in rows:
        cells = []
        for make in trajs.values():
            traj = make()
            if ext is None:
                ctrl = RotorPyController(cf, trajectory=traj, dt=0.01)
            else:
                ctrl = RotorPyController(cf, dt=0.01, extrapolation_order=ext[0], extrapolation_horizon=ext[1])
            cells.append(f"{_rotorpy_fly(cf, traj, ctrl, 5.0):.3f}")
        print(f"| {label} | " + " | ".join(cells) + " |", flush=True)


def rotorpy_se3(_):
    """proposed and proposed-dob against RotorPy's SE3Control: aerodynamics on (4 s) and off (5 s)."""
    from rotorpy.controllers.quadrotor_control import SE3Control
    from rotorpy.vehicles.crazyflie_params import quad_params as cf
    from quadmpc.integrations.rotorpy import RotorPyController
    trajs = _rotorpy_trajectories()
    print("Crazyflie in RotorPy's Environment, 100 Hz, RMS position error (m):")
    for name in ("circle r 1 m 0.2 Hz", "Lissajous a=1 b=2"):
        for aero, t_final in ((True, 4.0), (False, 5.0)):
            cells = []
            for label in ("proposed", "proposed-dob", "SE3Control"):
                traj = trajs[name]()
                ctrl = SE3Control(cf) if label == "SE3Control" else RotorPyController(cf, controller=label,
                                                                                       trajectory=traj, dt=0.01)
                cells.append(f"{label} {_rotorpy_fly(cf, traj, ctrl, t_final, aero=aero):.3f}")
            print(f"  {name:<20} aerodynamics {'on ' if aero else 'off'} {t_final:g} s: " + ", ".join(cells),
                  flush=True)


def rotorpy_lemniscate(_):
    """Eq. (46) for 12 s in RotorPy's Environment: SE3Control, proposed, proposed-tuned."""
    from rotorpy.controllers.quadrotor_control import SE3Control
    from rotorpy.vehicles.crazyflie_params import quad_params as cf
    from rotorpy.vehicles.hummingbird_params import quad_params as hb
    from quadmpc.integrations.rotorpy import RotorPyController, as_rotorpy_trajectory
    from quadmpc.references import LemniscateReference
    print("RMS position error (m) over 0-12 s (0-2 s, 2-6 s, 6-12 s), 100 Hz:")
    for vname, params in (("Crazyflie", cf), ("Hummingbird", hb)):
        for aero in (True, False):
            cells = []
            for label in ("SE3Control", "proposed", "proposed-tuned"):
                traj = as_rotorpy_trajectory(LemniscateReference())
                try:
                    ctrl = SE3Control(params) if label == "SE3Control" else RotorPyController(
                        params, controller=label, trajectory=traj, dt=0.01)
                except ValueError as e:
                    cells.append(f"{label} refused ({str(e).split(':')[0]})")
                    continue
                rms, w = _rotorpy_fly(params, traj, ctrl, 12.0, aero=aero, windows=((0, 2), (2, 6), (6, 12.001)))
                cells.append(f"{label} {rms:.3g} ({', '.join(f'{x:.2f}' for x in w)})")
            print(f"  {vname}, aerodynamics {'on' if aero else 'off'}: " + "; ".join(cells), flush=True)


def robust_variants(_):
    """robust closed loop on Eq. (47) with other weights of its reference shaper (RobustSettings fields)."""
    from quadmpc.control.robust import RobustController, RobustSettings
    from quadmpc.scenarios import get_scenario, run_scenario
    from quadmpc.vehicle import PAPER
    sc = get_scenario("acrobatic")
    print("robust, closed loop on Eq. (47) (MSE, m^2):")
    for fields in ({}, {"shaping_bandwidth": 12.5, "shaping_g2_share": 1e-5},
                   {"shaping_bandwidth": 20.0, "shaping_g2_share": 1e-5},
                   {"shaping_bandwidth": 20.0, "shaping_g2_share": 1e-6, "horizon": 50}):
        ctrl = RobustController(PAPER, mpc_overrides=sc.mpc_overrides, settings=RobustSettings(**fields))
        r = run_scenario(sc, ctrl)
        label = ", ".join(f"{k}={v:g}" for k, v in fields.items()) or "RobustSettings()"
        print(f"  {label:<60} 0-4 s {_fmt(r.mse['0-4'])}  4-8 s {_fmt(r.mse['4-8'])}  ({r.status})", flush=True)


def saturation(_):
    """The longest motor saturation in the fault-free flights of the paper's scenarios, seed 0: a
    step is saturated when a true motor speed is within ``saturation_share`` of its range from a
    limit, and gaps shorter than ``saturation_gap`` are joined (the guard's definitions)."""
    from quadmpc.control.guard import GuardSettings
    from quadmpc.scenarios import run_scenario
    from quadmpc.vehicle import PAPER
    gs = GuardSettings()
    lo, hi = PAPER.omega_min, PAPER.omega_max
    band = gs.saturation_share * (hi - lo)
    print(f"longest saturation (s; speeds within {gs.saturation_share} of their range from a limit, gaps under"
          f" {gs.saturation_gap} s joined):")
    for name in ("robust", "proposed", "proposed-tuned", "proposed-dob", "mpc-pid", "pid-ff"):
        cells = []
        for scenario in ("aggressive", "aggressive-disturbed", "lemniscate", "acrobatic"):
            r = run_scenario(scenario, name)
            t = r.log.t
            rpm = np.asarray(r.log[["motor1_rpm", "motor2_rpm", "motor3_rpm", "motor4_rpm"]])
            sat = np.any((rpm >= hi - band) | (rpm <= lo + band), axis=1)
            longest, start, last = 0.0, None, None
            for tk, sk in zip(t, sat):
                if not sk:
                    continue
                if start is None or tk - last > gs.saturation_gap:
                    start = tk
                last = tk
                longest = max(longest, last - start)
            cells.append(f"{scenario} {longest:.2f}" if sat.any() else f"{scenario} none")
            cells[-1] += "" if r.status == "ok" else f" ({r.status})"
        print(f"  {name:<15} " + ", ".join(cells), flush=True)


def arena_hovers(_):
    """The thrust-coefficient threshold of each controller by bisection on real 3 s hovers in a 0.3 m
    tube (tests/test_arena.py's search for robust, here for pid-ff and proposed too)."""
    import tempfile
    from quadmpc.arena import Cell, bisect_threshold
    from quadmpc.arena.run import _Runner
    print("thrust-coefficient error: bracket [lo, hi] of the 90 % success threshold (6 bisections of [0, 0.95]):")
    for name in ("robust", "pid-ff", "proposed"):
        with tempfile.TemporaryDirectory() as tmp, _Runner(tmp, inprocess=True, envelope=0.3) as runner:
            def rate(x, name=name, runner=runner):
                rs = runner.rows(Cell("thrust-coefficient", float(x), "hover", "paper", t_final=3.0), (name,), 1)
                return sum(r["success"] for r in rs) / len(rs)
            r = bisect_threshold(rate, 0.0, 0.95, 6)
        print(f"  {name:<10} [{r['lo']:.3f}, {r['hi']:.3f}]", flush=True)


def motor_agree(_):
    """The guard's ``motor_thrust_agree`` on the Hummingbird with its aerodynamics: the flights'
    statuses without a fault (a stop is a false one) and with ``motor2:weak@1.5`` on Eq. (46)."""
    from quadmpc.control.registry import make_controller
    from quadmpc.faults import parse_faults
    from quadmpc.scenarios import get_scenario, run_scenario
    from quadmpc.vehicle import get_vehicle
    V = get_vehicle("hummingbird")
    print("Hummingbird, GuardSettings(motor_thrust_agree=): status of each flight")
    for agree in (0.5, 0.75, 0.9):
        for name in ("proposed", "paper-literal", "proposed-tuned"):
            cells = []
            for scenario, faults in (("aggressive", ()), ("lemniscate", ()), ("lemniscate", ("motor2:weak@1.5",))):
                sc = get_scenario(scenario)
                base = make_controller(name, V, mpc_overrides=sc.mpc_overrides)
                ctrl = make_controller(name, V, mpc_overrides=sc.mpc_overrides,
                                       guard=replace(base.guard.settings, motor_thrust_agree=agree))
                r = run_scenario(sc, ctrl, vehicle=V, faults=parse_faults(faults, sc.t_final))
                cells.append(f"{scenario}{' ' + faults[0] if faults else ''}: {r.status}")
            print(f"  {agree:<5} {name:<15} " + "; ".join(cells), flush=True)


def _cpu(fn, repeats):
    """Median CPU time (s) of ``fn()`` over ``repeats`` calls."""
    out = []
    for _ in range(repeats):
        t0 = time.process_time()
        fn()
        out.append(time.process_time() - t0)
    return float(np.median(out))


def jerk_box_cost(_):
    """The acrobatic flight's MPC step (median, p99 ms) with the jerk box (``rate_limit`` 10 1/s, the
    scenario's) and without it, alternated in one process."""
    from quadmpc.scenarios import get_scenario, run_scenario
    sc = get_scenario("acrobatic")
    variants = {"rate_limit 10 (the scenario's)": sc,
                "rate_limit 0": replace(sc, mpc_overrides={**sc.mpc_overrides, "rate_limit": 0.0})}
    run_scenario(sc, "proposed")  # compiled and warm
    times = {k: [] for k in variants}
    for _ in range(3):
        for k, v in variants.items():
            times[k].append(run_scenario(v, "proposed").mpc_solve_ms)
    print("proposed on Eq. (47), MPC step (ms), the median over 3 alternated flights of each flight's median and p99:")
    for k, v in times.items():
        med, p99 = np.median([x[0] for x in v]), np.median([x[1] for x in v])
        print(f"  {k:<32} median {med:.3f}  p99 {p99:.3f}")


def shaper_cost(_):
    """CPU of a robust flight with its reference shaper and without (``RobustSettings(shaping=False)``),
    median of 7 alternated, on Eq. (45) (20 s) and Eq. (47) (8 s)."""
    from quadmpc.control.robust import RobustController, RobustSettings
    from quadmpc.scenarios import get_scenario, run_scenario
    from quadmpc.vehicle import PAPER
    print("robust, CPU of one flight (ms, median of 7, alternated):")
    for scenario in ("aggressive", "acrobatic"):
        sc = get_scenario(scenario)
        ctrls = {shaping: RobustController(PAPER, mpc_overrides=sc.mpc_overrides,
                                           settings=RobustSettings(shaping=shaping)) for shaping in (True, False)}
        for c in ctrls.values():
            run_scenario(sc, c)  # compiled and warm
        cpu = {k: [] for k in ctrls}
        for _ in range(7):
            for k, c in ctrls.items():
                cpu[k].append(_cpu(lambda c=c: run_scenario(sc, c), 1))
        on, off = np.median(cpu[True]), np.median(cpu[False])
        print(f"  {scenario:<11} shaping on {1e3 * on:.0f}, off {1e3 * off:.0f} (ratio {on / off:.2f})", flush=True)


def build_cost(_):
    """CPU of building a controller against flying it (proposed, Eq. 45, 20 s), median of 7."""
    from quadmpc.scenarios import get_scenario, run_scenario, scenario_controller
    from quadmpc.vehicle import PAPER
    sc = get_scenario("aggressive")
    run_scenario(sc, "proposed")  # compiled and warm
    build = _cpu(lambda: scenario_controller(sc, "proposed", PAPER), 7)
    ctrl = scenario_controller(sc, "proposed", PAPER)
    fly = _cpu(lambda: run_scenario(sc, ctrl), 7)
    print(f"proposed on Eq. (45): building the controller {1e3 * build:.1f} ms of CPU, flying it {1e3 * fly:.1f} ms;"
          f" building is {100 * build / (build + fly):.1f} % of a flight that builds its controller")


def gym_ctbr(_):
    """The ``ctbr`` expert's attitude gain k: second-half RMS position error (m) of each scenario's
    whole episode in ``quadmpc/Track-v0`` (needs the [gym] extra)."""
    import gymnasium
    import quadmpc.gym as qg
    print("ctbr, rate gain K = (40, 40, 20); Eq. (45) / Eq. (46) / Eq. (47), second-half RMS (m) or the stop:")
    print("| k (1/s) | proposed | pid-ff |")
    for k in (0.0, 5.0, 10.0, 20.0):
        cells = []
        for controller in ("proposed", "pid-ff"):
            parts = []
            for scenario in ("aggressive", "lemniscate", "acrobatic"):
                env = gymnasium.make(qg.ENV_IDS[0], action_mode="ctbr")
                expert = qg.ExpertPolicy(env, controller, attitude_gain=k)
                obs, info = env.reset(seed=0, options={"scenario": scenario})
                infos = [info]
                while True:
                    obs, _, terminated, truncated, info = env.step(expert(obs, info))
                    infos.append(info)
                    if terminated or truncated:
                        break
                err = np.array([np.linalg.norm(np.asarray(i["p"]) - np.asarray(i["p_ref"])) for i in infos])
                t = np.array([i["t"] for i in infos])
                status = info["termination_reason"]
                if status != "ok" and not truncated:
                    parts.append(f"{status} at {t[-1]:.1f} s")
                else:
                    parts.append(f"{np.sqrt(np.mean(err[t >= t[-1] / 2] ** 2)):.3g}")
            cells.append(" / ".join(parts))
        print(f"| {k:g} | " + " | ".join(cells) + " |", flush=True)


def _closure(reqs):
    """Installed distributions (canonical names) that the requirement strings ``reqs`` pull in."""
    from importlib import metadata
    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name
    seen, todo = set(), [(r, ()) for r in reqs]
    while todo:
        text, extras = todo.pop()
        req = Requirement(text)
        if req.marker is not None and not any(req.marker.evaluate({"extra": e}) for e in (extras or ("",))):
            continue
        name = canonicalize_name(req.name)
        try:
            dist = metadata.distribution(name)
        except metadata.PackageNotFoundError:
            continue
        key = (name, tuple(sorted(req.extras)))
        if key in seen:
            continue
        seen.add(key)
        todo.extend((r, tuple(req.extras)) for r in (dist.requires or ()))
    return {n for n, _ in seen}


def _size_mb(name):
    from importlib import metadata
    files = metadata.distribution(name).files or ()
    total = 0
    for f in files:
        try:
            total += f.locate().stat().st_size
        except OSError:
            pass
    return total / 1e6


def dask_closure(_):
    """The ``dask[distributed]`` closure in this environment against quadmpc's core dependencies
    (pyproject.toml's ``dependencies``), and the time of ``import dask.distributed``."""
    import subprocess
    import sys
    import tomllib
    from pathlib import Path
    core = tomllib.loads((Path(__file__).resolve().parent.parent / "pyproject.toml").read_text())["project"]
    core_closure = _closure(core["dependencies"])
    dask = _closure(["dask[distributed]"])
    only = sorted(dask - core_closure, key=_size_mb, reverse=True)
    print(f"dask[distributed]: {len(dask)} distributions, {len(only)} needed by nothing of the core,"
          f" {sum(map(_size_mb, only)):.0f} MB: " + ", ".join(f"{n} {_size_mb(n):.2g}" for n in only))
    print(f"the core's closure: {len(core_closure)} distributions, {sum(map(_size_mb, core_closure)):.0f} MB")
    times = []
    for _ in range(5):
        out = subprocess.run([sys.executable, "-c", "import time; t = time.perf_counter(); import dask.distributed;"
                              " print(time.perf_counter() - t)"], capture_output=True, text=True, check=True)
        times.append(float(out.stdout))
    print(f"import dask.distributed: {np.median(times):.2f} s (median of 5 fresh processes)")


def clipped_transient(_):
    """proposed-tuned on Eq. (47) with the motor commands clipped to [omega_min, omega_max] (no
    ``reachable_allocation``) and within the reachable speeds: the step after which the motors'
    yaw torque is farthest from the one asked."""
    from quadmpc.control.controllers import MPCController
    from quadmpc.control.registry import TUNED_MPC
    from quadmpc.scenarios import get_scenario, run_scenario
    from quadmpc.vehicle import PAPER
    sc = get_scenario("acrobatic")
    for flag in (False, True):
        ctrl = MPCController(PAPER, replace(TUNED_MPC, **sc.mpc_overrides), name="proposed-tuned",
                             reachable_allocation=flag)
        r = run_scenario(sc, ctrl)
        log = r.log
        tau = np.asarray(log[["tau_x_cmd", "tau_y_cmd", "tau_z_cmd"]])
        rpm = np.asarray(log[["motor1_cmd_rpm", "motor2_cmd_rpm", "motor3_cmd_rpm", "motor4_cmd_rpm"]])
        true = np.asarray(log[["motor1_rpm", "motor2_rpm", "motor3_rpm", "motor4_rpm"]])
        given = true[1:] ** 2 @ PAPER.mixer[2]  # the yaw torque of the speeds the command led to
        k = int(np.nanargmax(np.abs(given - tau[:-1, 2])))
        print(f"reachable_allocation={flag} ({r.status}): at t = {log.t[k]:.3f} s the yaw torque asked"
              f" {tau[k, 2]:.3f} N m, the commands {np.round(rpm[k]).astype(int).tolist()} RPM led to"
              f" {given[k]:.3f} N m one step later; Eq. (47) 4-8 s MSE {_fmt(r.mse['4-8'])}", flush=True)


def side_by_side(_):
    """Two processes at once against one alone: a numba loop of arithmetic, and proposed's flight of
    Eq. (45) (CPU and wall per flight)."""
    import subprocess
    import sys
    code = {
        "arithmetic": ("import numba, time\n@numba.njit(cache=False)\ndef f(n):\n    x = 0.0\n"
                       "    for i in range(n):\n        x = x * 0.999999 + i % 7\n    return x\nf(10)\n"
                       "t = time.perf_counter(); f(300_000_000); print(time.perf_counter() - t, 0.0)"),
        "proposed": ("import time, quadmpc\nquadmpc.run_scenario('aggressive', 'proposed')\n"
                     "w, c = time.perf_counter(), time.process_time()\n"
                     "for _ in range(5): quadmpc.run_scenario('aggressive', 'proposed')\n"
                     "print((time.perf_counter() - w) / 5, (time.process_time() - c) / 5)"),
    }
    for name, src in code.items():
        def run(n):
            procs = [subprocess.Popen([sys.executable, "-c", src], stdout=subprocess.PIPE, text=True)
                     for _ in range(n)]
            return [tuple(map(float, p.communicate()[0].split())) for p in procs]
        alone = run(1)[0]
        two = run(2)
        print(f"  {name:<10} alone: wall {alone[0]:.3f} s, CPU {alone[1]:.3f} s; two at once: " +
              ", ".join(f"wall {w:.3f} s (speed {alone[0] / w:.2f} of alone), CPU {c:.3f} s" for w, c in two),
              flush=True)


def profile_flights(_):
    """cProfile of 5 flights of proposed on Eq. (45) (compiled and warm): the functions with the
    largest own time, and the share of the whole."""
    import cProfile
    import pstats
    from quadmpc.scenarios import run_scenario
    run_scenario("aggressive", "proposed")
    prof = cProfile.Profile()
    prof.enable()
    for _ in range(5):
        run_scenario("aggressive", "proposed")
    prof.disable()
    st = pstats.Stats(prof)
    total = st.total_tt
    print(f"5 flights: {total:.2f} s; own time (share) and cumulative time (share) of the largest:")
    rows = sorted(st.stats.items(), key=lambda kv: kv[1][2], reverse=True)[:15]
    for (file, line, func), (cc, nc, tt, ct, _) in rows:
        print(f"  {100 * tt / total:5.1f} %  cum {100 * ct / total:5.1f} %  {nc:>7} calls  {func} ({file.split('/')[-1]}:{line})")


def gym_info(_):
    """gymnasium's vector env aggregating the info dict (``SyncVectorEnv._add_info``), per key and env."""
    import gymnasium
    import quadmpc.gym as qg
    envs = gymnasium.make_vec(qg.ENV_IDS[0], num_envs=2, vectorization_mode="sync")
    envs.reset(seed=0)
    env = gymnasium.make(qg.ENV_IDS[0])
    _, info = env.reset(seed=0)
    n = 2000
    t0 = time.perf_counter()
    for _ in range(n):
        infos = {}
        for i in range(2):
            infos = envs._add_info(infos, info, i)
    dt = (time.perf_counter() - t0) / n
    print(f"_add_info of {len(info)} keys for 2 envs: {1e6 * dt:.1f} us per vector step,"
          f" {1e6 * dt / (2 * len(info)):.2f} us per key and env")


def yaw_weight(_):
    """proposed on Eq. (47) 4-8 s with the allocation's yaw weight Q_yaw 500 instead of Eq. (43)'s 5."""
    from quadmpc.control.registry import make_controller
    from quadmpc.scenarios import get_scenario
    from quadmpc.vehicle import PAPER
    ov = get_scenario("acrobatic").mpc_overrides
    print("proposed, allocation weights Q (roll, pitch, yaw, thrust):")
    for Q in ((5.0, 5.0, 5.0, 10.0), (5.0, 5.0, 500.0, 10.0)):
        _print(f"Q = {Q}", "acrobatic", make_controller("proposed", PAPER, mpc_overrides=ov, Q=Q), "4-8")


def snap_box(_):
    """Plan-only floors with the isotropic and the thrust-aligned snap box, with Table 2's G2 and with
    G2 x 1e-3 (the first tuned weights), each scenario's other settings."""
    from quadmpc.scenarios import get_scenario, run_scenario
    print("plan-only MSE (m^2), snap_box isotropic -> thrust-aligned:")
    for g2_scale in (1.0, 1e-3):
        for scenario, window in (("acrobatic", "4-8"), ("aggressive", "0-10"), ("lemniscate", "0-6")):
            sc = get_scenario(scenario)
            cells = []
            for box in ("isotropic", "thrust-aligned"):
                ov = {**sc.mpc_overrides, "snap_box": box, "g2_first": 0.01 * g2_scale, "g2": 0.005 * g2_scale}
                cells.append(_fmt(run_scenario(replace(sc, mpc_overrides=ov), "proposed", plan_only=True).mse[window]))
            print(f"  G2 x {g2_scale:g}  {scenario:<11} {window:>5} s  " + " -> ".join(cells), flush=True)


def torque_step(_):
    """robust holding the paper's vehicle in hover through a body-x torque step of 0.45 m g l at
    1 s: with roll and pitch before the thrust (the default) and with the thrust first (the
    readable path with the clip taken out); the status and the trace 1.0-1.2 s."""
    from quadmpc.control.registry import make_controller
    from quadmpc.plant import Disturbance, make_state
    from quadmpc.references import WaypointReference
    from quadmpc.sim import SimConfig, simulate
    from quadmpc.vehicle import G, PAPER
    torque = 0.45 * PAPER.mass * G * PAPER.arm
    ref = WaypointReference([0.0, 10.0], [[0, 0, 1.0], [0, 0, 1.0]])
    dist = Disturbance(torque_B=lambda t: np.array([torque, 0.0, 0.0]) * (t >= 1.0))
    for label in ("roll and pitch first", "thrust first"):
        ctrl = make_controller("robust", PAPER, compiled=label == "roll and pitch first")
        if label == "thrust first":
            ctrl._allocated_thrust = lambda tq, T: T
        r = simulate(PAPER, ctrl, ref, make_state(p=(0, 0, 1)), SimConfig(t_final=4.0), disturbance=dist)
        print(f"{label}: {r.status}")
        L = r.log
        print("   t     wx rad/s  roll rad  thrust N  motor cmd RPM (1-4)")
        for k in range(200, min(len(L), 241), 4):
            row = L.data[k]
            get = lambda c: row[L._index[c]]  # noqa: E731
            print(f"  {get('t'):.2f}  {get('wx'):8.3g}  {get('roll'):8.3g}  {get('thrust_cmd'):8.3g}  "
                  + " ".join(f"{get(f'motor{i}_cmd_rpm'):7.0f}" for i in range(1, 5)))


COMMANDS = {
    "motor-lead": motor_lead,
    "pid-feedforward": pid_feedforward,
    "dob-sliding": dob_sliding,
    "reachable": reachable,
    "acrobatic-floors": acrobatic_floors,
    "segment-times": segment_times,
    "pid-hover": pid_hover,
    "snap-box": snap_box,
    "yaw-weight": yaw_weight,
    "clipped-transient": clipped_transient,
    "side-by-side": side_by_side,
    "profile-flights": profile_flights,
    "gym-info": gym_info,
    "dask-closure": dask_closure,
    "gym-ctbr": gym_ctbr,
    "jerk-box-cost": jerk_box_cost,
    "shaper-cost": shaper_cost,
    "build-cost": build_cost,
    "motor-agree": motor_agree,
    "arena-hovers": arena_hovers,
    "saturation": saturation,
    "rotorpy-rates": rotorpy_rates,
    "rotorpy-horizon": rotorpy_horizon,
    "rotorpy-se3": rotorpy_se3,
    "rotorpy-lemniscate": rotorpy_lemniscate,
    "initial-accel": initial_accel,
    "robust-weights": robust_weights,
    "robust-variants": robust_variants,
    "pid-rate-limit": pid_rate_limit,
    "torque-step": torque_step,
}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("figure", choices=sorted(COMMANDS))
    args = ap.parse_args(argv)
    COMMANDS[args.figure](args)


if __name__ == "__main__":
    main()
