"""Compare controllers on one path: every registered controller, the same vehicle, path and start.

    python examples/compare_controllers.py [--quick] [--out DIR]

The path is examples/waypoints.csv (points without times, flown at 1 m/s mean speed) on
RotorPy's Crazyflie; the table is the MSE per axis [x, y, z] of the position error in m^2 over
the first and the second half of the flight, lower is better. A controller whose settings the
vehicle cannot fly (``proposed-tuned``'s acceleration box needs a thrust-to-weight ratio the
Crazyflie does not have) is listed as refused, with the reason. From the command line:
``quadmpc run --waypoints examples/waypoints.csv --vehicle crazyflie --controller proposed robust``.
"""
from pathlib import Path

import numpy as np
from _common import example_args

import quadmpc
from quadmpc.metrics import tracking_metrics

WAYPOINTS = Path(__file__).resolve().parent / "waypoints.csv"


def main():
    args = example_args(__doc__.splitlines()[0], "examples-out")
    args.out.mkdir(parents=True, exist_ok=True)
    vehicle = quadmpc.get_vehicle("crazyflie")
    path = quadmpc.load_waypoints_csv(WAYPOINTS)                  # x,y,z: a path at 1 m/s
    t_final = 1.0 if args.quick else path.duration
    windows = ((0.0, t_final / 2), (t_final / 2, t_final))
    print(f"{WAYPOINTS.name}: {path.length:.2f} m in {path.duration:.2f} s on {vehicle.name}; "
          f"flying {t_final:g} s")
    print("MSE per axis [x, y, z] of the position error in m^2; lower is better")
    labels = [f"{a:g}-{b:g} s" for a, b in windows]
    print(f"{'controller':<16}" + "".join(f"{w:>34}" for w in labels) + "   status")
    rows = {}
    for name in quadmpc.CONTROLLER_NAMES:
        try:
            controller = quadmpc.make_controller(name, vehicle)
        except ValueError as e:          # settings this vehicle cannot fly, named in one line
            print(f"{name:<16}refused: {e}")
            continue
        res = quadmpc.simulate(vehicle, controller, path, config=quadmpc.SimConfig(t_final=t_final))
        m = tracking_metrics(res.log.t, res.log.position(), res.log.reference_position(), windows)
        cells = ["-" if v is None else "[" + ", ".join(f"{x:.3g}" for x in v) + "]" for v in m.mse.values()]
        print(f"{name:<16}" + "".join(f"{c:>34}" for c in cells) + f"   {res.status}")
        rows[name] = (res.status, m.mse)
        res.log.to_csv(args.out / f"compare_{name}.csv")
    late = {n: float(np.sum(mse[f"{windows[1][0]:g}-{windows[1][1]:g}"])) for n, (s, mse) in rows.items()
            if s == "ok" and mse[f"{windows[1][0]:g}-{windows[1][1]:g}"] is not None}
    best = min(late, key=late.get)
    print(f"lowest second-half MSE (sum over axes): {best}; flight logs in {args.out}")


if __name__ == "__main__":
    main()
