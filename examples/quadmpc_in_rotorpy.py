"""quadmpc's controller inside RotorPy's simulator (needs the extra: pip install 'quadmpc[rotorpy]').

    python examples/quadmpc_in_rotorpy.py [--quick]

RotorPyController answers RotorPy's controller call; it learns RotorPy's step from the times
RotorPy passes, so any sim_rate works without telling it.
"""
import math

import numpy as np
from _common import example_args
from rotorpy.environments import Environment
from rotorpy.trajectories.circular_traj import ThreeDCircularTraj
from rotorpy.vehicles.crazyflie_params import quad_params
from rotorpy.vehicles.multirotor import Multirotor

from quadmpc.integrations.rotorpy import RotorPyController


def main():
    args = example_args(__doc__.splitlines()[0], "examples-out")
    traj = ThreeDCircularTraj(center=np.array([0, 0, 1.0]), radius=np.array([1.0, 1.0, 0]), freq=np.array([0.2, 0.2, 0]))
    hover = math.sqrt(quad_params["mass"] * 9.81 / (4 * quad_params["k_eta"]))  # rad/s
    start = {"x": traj.update(0)["x"], "v": traj.update(0)["x_dot"], "q": np.array([0, 0, 0, 1.0]), "w": np.zeros(3),
             "wind": np.zeros(3), "rotor_speeds": np.full(4, hover)}
    ctrl = RotorPyController(quad_params, "proposed", trajectory=traj)   # no dt: learnt from RotorPy's times
    env = Environment(vehicle=Multirotor(quad_params, initial_state=start), controller=ctrl, trajectory=traj,
                      sim_rate=200)
    result = env.run(t_final=1.0 if args.quick else 10.0, terminate=False)
    err = np.linalg.norm(result["state"]["x"] - result["flat"]["x"], axis=1)
    print(f"RotorPy at 200 Hz, step learnt {ctrl.dt * 1e3:.1f} ms, {ctrl.n_plans} MPC plans; "
          f"RMS {np.sqrt(np.mean(err ** 2)):.3f} m")


if __name__ == "__main__":
    main()
