"""Measurements of ``robust`` on circles of 1 m (docs/design/robust.md "A flight lost in its first
second"): how fast a vehicle can turn its thrust, and the start-from-rest grid.

    python benchmarks/robust_start_measure.py turnrate VEHICLE [W ...]
        started ON a 1 m circle of rate W rad/s (speed W m/s) with the reference's state
        (position, velocity, flatness's attitude and rates, motors at the thrust's speed), 4 s,
        Table 6's noise, seed 0: status, MPC failures, largest error, largest error over the
        last 1 s. ``--corotating``: the reference's heading turns with the circle (yaw rate W),
        so the body rates are constant; without it the heading stays 0 and the body must yaw at
        up to about W tan(tilt) where the thrust passes the heading (Eq. 35).
    python benchmarks/robust_start_measure.py grid VEHICLE
        the test's grid (tests/test_robust_start.py) for VEHICLE in quadmpc's world: status,
        MPC failures after the first plan, largest error / largest error over the last 0.5 s.
    python benchmarks/robust_start_measure.py rotorpy
        the test's RotorPy grid.
    python benchmarks/robust_start_measure.py long VEHICLE FACTOR T
        from rest at FACTOR x the capability speed (the test's ``capability_speed`` of the true
        vehicle), T s, masses -30, 0, +30 %, Table 6's noise seeds 0, 1, 2.
"""
import math
import os
import sys

import numpy as np

# the grid's flights are the test file's own (tests/test_robust_start.py), not a second copy
sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))

import quadmpc  # noqa: E402
from quadmpc.control.flatness import flat_to_attitude  # noqa: E402
from quadmpc.control.registry import make_controller  # noqa: E402
from quadmpc.plant import make_state  # noqa: E402
from quadmpc.references import HelixReference  # noqa: E402
from quadmpc.sensors import TABLE6  # noqa: E402
from quadmpc.sim import SimConfig, simulate  # noqa: E402


def on_circle(vehicle_name, omega, t_final=4.0, seed=0, yaw_rate=0.0):
    v = quadmpc.get_vehicle(vehicle_name)
    ref = HelixReference(radius=1.0, omega=omega, climb=0.0, yaw_rate=yaw_rate, z0=1.0)
    s = ref.sample(0.0)
    fs = flat_to_attitude(s.a, s.j, s.s, s.yaw, s.yaw_rate, s.yaw_acc, v.mass)
    rpm = math.sqrt(fs.thrust / (4.0 * v.k_f))
    x0 = make_state(p=s.p, v=s.v, R=fs.R, w=fs.w, rpm=np.full(4, rpm))
    res = simulate(v, make_controller("robust", v), ref, x0, SimConfig(t_final=t_final), noise=TABLE6, seed=seed)
    log = res.log
    err = np.linalg.norm(log.position() - log.reference_position(), axis=1)
    late = log.t >= log.t[-1] - 1.0
    return res.status, int(log["mpc_failures"].max()), float(err.max()), float(err[late].max()) if late.any() else math.nan


def turnrate(args):
    corotating = "--corotating" in args
    args = [a for a in args if a != "--corotating"]
    name, omegas = args[0], [float(w) for w in args[1:]] or [4.0, 5.0, 6.0, 7.0, 8.0, 9.0]
    for w in omegas:
        status, fails, worst, late = on_circle(name, w, yaw_rate=w if corotating else 0.0)
        print(f"{name} w={w:.2f} rad/s{' yaw with it' if corotating else ''}: {status}, {fails} MPC failures, largest {worst:.3f} m, last 1 s {late:.3f} m",
              flush=True)


def grid(args):
    import test_robust_start as T
    name = args[0]
    for share in T.MASS_SHARES:
        cells = []
        for label, speed in T._speeds(name, share):
            status, after, worst, late = T._fly_world(name, speed, share)
            cells.append(f"{label} {speed:.2f}: {status}, {after}, {worst:.3f} / {late:.3f}")
        print(f"{name} {share:+.0%} | " + " | ".join(cells), flush=True)


def rotorpy(args):
    import test_robust_start as T
    for p in T.ROTORPY_POINTS:
        speed, share = p.values
        v, after, worst, late = T._fly_rotorpy(speed, share)
        print(f"rotorpy {share:+.0%} {v:.2f} m/s: {after}, {worst:.3f} / {late:.3f}", flush=True)


def long(args):
    import test_robust_start as T
    name, factor, t_final = args[0], float(args[1]), float(args[2])
    nominal = quadmpc.get_vehicle(name)
    for share in (-0.30, 0.0, 0.30):
        true = nominal.with_(mass=nominal.mass * (1.0 + share))
        speed = factor * T.capability_speed(true)
        for seed in (0, 1, 2):
            res = simulate(true, make_controller("robust", nominal), T._circle(speed),
                           make_state(p=(T.RADIUS, 0.0, 1.0), vehicle=true), SimConfig(t_final=t_final),
                           noise=TABLE6, seed=seed)
            log = res.log
            fails = log["mpc_failures"]
            after = int(fails.max() - fails[log.t < T.TS].max())
            err = np.linalg.norm(log.position() - log.reference_position(), axis=1)
            late = float(err[log.t >= log.t[-1] - 0.5].max())
            print(f"{name} {share:+.0%} {speed:.2f} m/s seed {seed}: {res.status}, {after}, {err.max():.3f} / {late:.3f}",
                  flush=True)


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] not in ("turnrate", "grid", "rotorpy", "long"):
        print(__doc__)
        return 2
    globals()[argv[0]](argv[1:])
    return 0


if __name__ == "__main__":
    sys.exit(main())
