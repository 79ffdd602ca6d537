"""Your own vehicle: start from a preset, change what differs, fly ``robust``, the controller for it.

    python examples/own_vehicle.py [--quick] [--out DIR]

From the command line: ``quadmpc vehicles`` lists the presets, and ``--vehicle NAME`` or
``--vehicle FILE.toml`` flies one (``quadmpc run --waypoints W.csv --vehicle DIR/my_crazyflie.toml``).
"""
import math

import numpy as np
from _common import example_args

import quadmpc
from quadmpc.plant import make_state
from quadmpc.references import LemniscateReference, reference_warning


def main():
    args = example_args(__doc__.splitlines()[0], "examples-out")
    args.out.mkdir(parents=True, exist_ok=True)

    # A vehicle TOML file: a preset (quadmpc vehicles lists them) and what differs from it.
    toml = args.out / "my_crazyflie.toml"
    toml.write_text('preset = "crazyflie"\n'
                    'name = "crazyflie-with-deck"\n'
                    'mass = 0.034          # kg: a 4 g expansion deck\n')
    vehicle = quadmpc.load_vehicle(toml)
    print(f"{vehicle.name}: {vehicle.mass} kg, thrust-to-weight {vehicle.thrust_to_weight:.2f}, "
          f"hover {vehicle.hover_rpm:.0f} RPM")

    # The lemniscate of Eq. (46) sized for a room: 1.5 m, one lap in 8 s, from rest at its start.
    ref = LemniscateReference(R=1.5, w=math.pi / 4, z=1.0)
    t_final = 2.0 if args.quick else 16.0
    print(reference_warning(ref, vehicle, t_final) or f"{vehicle.name} has the thrust for it")
    res = quadmpc.simulate(vehicle, quadmpc.make_controller("robust", vehicle), ref,
                           make_state(p=ref.sample(0.0).p, vehicle=vehicle), quadmpc.SimConfig(t_final=t_final))
    err = np.linalg.norm(res.log.position() - res.log.reference_position(), axis=1)
    late = res.log.t >= t_final / 2
    print(f"status {res.status}; RMS position error {np.sqrt(np.mean(err ** 2)):.3f} m, "
          f"second half {np.sqrt(np.mean(err[late] ** 2)):.3f} m")
    assert res.status == "ok"


if __name__ == "__main__":
    main()
