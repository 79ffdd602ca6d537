"""quadmpc's controllers against RotorPy's own ``SE3Control``, inside RotorPy (docs/design/status-against-the-paper.md "`robust`: the paper's tables, campaigns, RotorPy").

The runs: RotorPy's Crazyflie and Hummingbird (``Multirotor`` defaults, so its aerodynamics on:
rotor drag, induced inflow, the Hummingbird's parasitic drag and translational lift), each on
``ThreeDCircularTraj()`` (RotorPy's defaults: radius 1 m on every axis, 0.2 Hz) and
``TwoDLissajous()`` (defaults: A = B = 1 m, a = b = 1), in RotorPy's ``Environment`` at 100 Hz,
10 s, starting on the trajectory at its velocity, level, rotors at hover speed. The figure is the
RMS of the position error over the second half (5-10 s), and its ratio to SE3Control's on the
same run.

Run: ``python benchmarks/rotorpy_compare.py [NAME ...] [--t-final S]`` (default: robust proposed
proposed-dob; about 10 s a flight).
"""
from __future__ import annotations

import argparse

import numpy as np

__all__ = ["RUNS", "fly", "compare"]


def _runs():
    from rotorpy.trajectories.circular_traj import ThreeDCircularTraj
    from rotorpy.trajectories.lissajous_traj import TwoDLissajous
    from rotorpy.vehicles.crazyflie_params import quad_params as crazyflie
    from rotorpy.vehicles.hummingbird_params import quad_params as hummingbird
    return {("crazyflie", "circle"): (crazyflie, ThreeDCircularTraj),
            ("crazyflie", "lissajous"): (crazyflie, TwoDLissajous),
            ("hummingbird", "circle"): (hummingbird, ThreeDCircularTraj),
            ("hummingbird", "lissajous"): (hummingbird, TwoDLissajous)}


RUNS = (("crazyflie", "circle"), ("crazyflie", "lissajous"), ("hummingbird", "circle"), ("hummingbird", "lissajous"))
"""(vehicle, trajectory) of the four runs."""


def fly(params, trajectory, controller, t_final=10.0, sim_rate=100):
    """One RotorPy flight; returns (RMS position error over the second half, over all), m."""
    from rotorpy.environments import Environment
    from rotorpy.vehicles.multirotor import Multirotor
    f0 = trajectory.update(0.0)
    hover = np.sqrt(params["mass"] * 9.81 / (4 * params["k_eta"]))
    x0 = {"x": np.array(f0["x"], float), "v": np.array(f0["x_dot"], float), "q": np.array([0.0, 0.0, 0.0, 1.0]),
          "w": np.zeros(3), "wind": np.zeros(3), "rotor_speeds": np.full(4, hover)}
    env = Environment(vehicle=Multirotor(params, initial_state=x0), controller=controller, trajectory=trajectory,
                      sim_rate=sim_rate)
    res = env.run(t_final=t_final, terminate=False, plot=False, animate_bool=False, verbose=False)
    err = np.linalg.norm(res["state"]["x"] - res["flat"]["x"], axis=1)
    second = res["time"] >= t_final / 2
    return float(np.sqrt(np.mean(err[second] ** 2))), float(np.sqrt(np.mean(err ** 2)))


def compare(names, t_final=10.0):
    """{(vehicle, trajectory): {"rms": {name: m}, "ratio": {name: ours / SE3Control's}}} for
    the controllers ``names`` (registry names) and SE3Control."""
    from rotorpy.controllers.quadrotor_control import SE3Control

    from quadmpc.integrations.rotorpy import RotorPyController
    out = {}
    for key, (params, make) in _runs().items():
        rms = {}
        traj = make()
        rms["SE3Control"] = fly(params, traj, SE3Control(params), t_final)[0]
        for name in names:
            traj = make()
            rms[name] = fly(params, traj, RotorPyController(params, controller=name, trajectory=traj), t_final)[0]
        out[key] = {"rms": rms, "ratio": {n: rms[n] / rms["SE3Control"] for n in names}}
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", default=["robust", "proposed", "proposed-dob"])
    ap.add_argument("--t-final", type=float, default=10.0)
    args = ap.parse_args(argv)
    res = compare(args.names, args.t_final)
    print("| vehicle, trajectory | SE3Control | " + " | ".join(args.names) + " |")
    print("|---|---|" + "---|" * len(args.names))
    for (v, tr), row in res.items():
        cells = " | ".join(f"{row['rms'][n]:.4f} ({row['ratio'][n]:.2f}x)" for n in args.names)
        print(f"| {v}, {tr} | {row['rms']['SE3Control']:.4f} | {cells} |")


if __name__ == "__main__":
    main()
