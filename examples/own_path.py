"""Your own path: points without times, flown as a minimum-snap trajectory at a mean speed.

    python examples/own_path.py [--quick] [--out DIR]

The same as ``quadmpc run --waypoints DIR/square.csv --speed 1.5 --vehicle hummingbird
--controller robust`` (a CSV without a ``t`` column is a path).
"""
import numpy as np
from _common import example_args

import quadmpc
from quadmpc.plant import make_state
from quadmpc.references import reference_warning
from quadmpc.vehicle import HUMMINGBIRD


def main():
    args = example_args(__doc__.splitlines()[0], "examples-out")
    args.out.mkdir(parents=True, exist_ok=True)

    points = [[0, 0, 1], [2, 0, 1], [2, 2, 1.5], [0, 2, 1], [0, 0, 1]]  # m
    csv = args.out / "square.csv"
    csv.write_text("x,y,z\n" + "\n".join(",".join(map(str, p)) for p in points) + "\n")

    path = quadmpc.load_waypoints_csv(csv, speed=1.5)        # or quadmpc.path_reference(points, speed=1.5)
    print(f"{len(points)} points, {path.length:.2f} m flown in {path.duration:.2f} s "
          f"(mean speed {path.length / path.duration:.2f} m/s)")
    print(reference_warning(path, HUMMINGBIRD, path.duration) or "the Hummingbird can fly it")
    print(reference_warning(quadmpc.path_reference(points, speed=8.0), HUMMINGBIRD, 10.0))  # too fast

    t_final = 2.0 if args.quick else path.duration + 1.0
    res = quadmpc.simulate(HUMMINGBIRD, quadmpc.make_controller("robust", HUMMINGBIRD), path,
                           make_state(p=points[0], vehicle=HUMMINGBIRD), quadmpc.SimConfig(t_final=t_final))
    err = np.linalg.norm(res.log.position() - res.log.reference_position(), axis=1)
    print(f"status {res.status}; RMS {np.sqrt(np.mean(err ** 2)):.4f} m, max {err.max():.4f} m")
    assert res.status == "ok"


if __name__ == "__main__":
    main()
