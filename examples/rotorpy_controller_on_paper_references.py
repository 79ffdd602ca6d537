"""RotorPy's own SE3Control flies the paper's references (Eqs. 45-47) in RotorPy's world.

    python examples/rotorpy_controller_on_paper_references.py [--quick]

as_rotorpy_trajectory turns any quadmpc reference into a RotorPy trajectory object, so
RotorPy's controllers and quadmpc's are compared on the same ground (needs the extra:
pip install 'quadmpc[rotorpy]').
"""
import math

import numpy as np
from _common import example_args
from rotorpy.controllers.quadrotor_control import SE3Control
from rotorpy.environments import Environment
from rotorpy.vehicles.hummingbird_params import quad_params
from rotorpy.vehicles.multirotor import Multirotor

from quadmpc.integrations.rotorpy import RotorPyController, as_rotorpy_trajectory
from quadmpc.references import AcrobaticLoopReference, AggressiveReference, LemniscateReference


def main():
    args = example_args(__doc__.splitlines()[0], "examples-out")
    hover = math.sqrt(quad_params["mass"] * 9.81 / (4 * quad_params["k_eta"]))  # rad/s

    for name, reference in (("Eq. (45)", AggressiveReference()), ("Eq. (46)", LemniscateReference()),
                            ("Eq. (47)", AcrobaticLoopReference())):
        traj = as_rotorpy_trajectory(reference)
        t_final = 0.5 if args.quick else reference.duration
        for label, controller in (("SE3Control", SE3Control(quad_params)),
                                  ("quadmpc proposed", RotorPyController(quad_params, trajectory=traj))):
            f0 = traj.update(0.0)
            start = {"x": f0["x"], "v": f0["x_dot"], "q": np.array([0, 0, 0, 1.0]), "w": np.zeros(3),
                     "wind": np.zeros(3), "rotor_speeds": np.full(4, hover)}
            env = Environment(vehicle=Multirotor(quad_params, initial_state=start), controller=controller,
                              trajectory=traj, sim_rate=100)
            res = env.run(t_final=t_final, terminate=False)
            err = np.linalg.norm(res["state"]["x"] - res["flat"]["x"], axis=1)
            print(f"{name:<9} {label:<17} RMS {np.sqrt(np.mean(err ** 2)):7.3f} m  ({res['exit'].name})")


if __name__ == "__main__":
    main()
