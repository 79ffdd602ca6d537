"""RotorPy both ways: quadmpc's references as RotorPy trajectories (RotorPy's SE3Control flies
Eq. 46 in RotorPy's world), and RotorPyController taking its step from RotorPy's times.

Skipped only when RotorPy is not installed (``pip install 'quadmpc[rotorpy]'``). Only the
torch-free RotorPy modules of docs/guide/rotorpy.md are imported.
"""
import importlib.util
import math

import numpy as np
import pytest

if importlib.util.find_spec("rotorpy") is None:  # any other import problem is a failure
    pytest.skip("RotorPy is not installed: pip install 'quadmpc[rotorpy]'", allow_module_level=True)

from rotorpy.controllers.quadrotor_control import SE3Control  # noqa: E402
from rotorpy.environments import Environment  # noqa: E402
from rotorpy.trajectories.circular_traj import ThreeDCircularTraj  # noqa: E402
from rotorpy.vehicles.crazyflie_params import quad_params as CRAZYFLIE  # noqa: E402
from rotorpy.vehicles.multirotor import Multirotor  # noqa: E402

from quadmpc.integrations.rotorpy import (FLAT_OUTPUT_KEYS, RotorPyController,  # noqa: E402
                                          TrajectoryReference, as_rotorpy_trajectory)
from quadmpc.references import (AcrobaticLoopReference, AggressiveReference, AttitudeReference,  # noqa: E402
                                HelixReference, LemniscateReference, load_waypoints_csv, path_reference)
from quadmpc.vehicle import G  # noqa: E402

LEMNISCATE_T = 6.0   # s: one lap of Eq. (46) (2 pi / w, w = pi / 3)
SE3_RMS_LIMIT = 0.5
"""m, RotorPy's SE3Control on Eq. (46), Crazyflie with RotorPy's aerodynamics, 6 s from the
reference's start point and velocity at hover: measured 0.340 (max 0.630; RotorPy's rotor
drag at up to 4 m/s leaves a lag). Wrong conversions measured on the same run: acceleration
left out 0.896, velocity halved 0.834, velocity and acceleration left out 1.904, velocity
and acceleration swapped 11.9 (RotorPy stops it for over-speed)."""
OURS_RMS_LIMIT = 0.8
"""m, RotorPyController('proposed') on the same run, horizon from the same trajectory:
measured 0.541 (max 1.373: the first two seconds, 0.84 m RMS, start at hover, a = 0, on a
reference accelerating at up to 5 m/s^2; docs/design/rotorpy.md "quadmpc's references in RotorPy")."""
STEP_RMS_LIMIT = 0.3
"""m, RotorPyController without dt on RotorPy's circle (r 1 m, 0.2 Hz), 2 s, at 50, 100 and
200 Hz; measured 0.112, 0.112, 0.114 (docs/design/rotorpy.md "quadmpc's references in RotorPy")."""


def _hover(params):
    return math.sqrt(params["mass"] * G / (4.0 * params["k_eta"]))


def _fly(ctrl, traj, t_final, sim_rate=100):
    f0 = traj.update(0.0)
    x0 = {"x": np.array(f0["x"], float), "v": np.array(f0["x_dot"], float), "q": np.array([0, 0, 0, 1.0]),
          "w": np.zeros(3), "wind": np.zeros(3), "rotor_speeds": np.full(4, _hover(CRAZYFLIE))}
    env = Environment(vehicle=Multirotor(CRAZYFLIE, initial_state=x0), controller=ctrl, trajectory=traj,
                      sim_rate=sim_rate)
    res = env.run(t_final=t_final, terminate=False)
    err = np.linalg.norm(res["state"]["x"] - res["flat"]["x"], axis=1)
    return res, float(np.sqrt(np.mean(err ** 2))), float(err.max())


# --- the trajectory adapter -------------------------------------------------------------------

def _references(tmp_path):
    csv = tmp_path / "w.csv"
    csv.write_text("t,x,y,z,yaw\n0,0,0,1,0\n1,1,0,1,0.3\n2,1,1,1.5,0.6\n3,0,1,1,0.2\n")
    return {"Eq. (45)": AggressiveReference(), "Eq. (46)": LemniscateReference(), "Eq. (47)": AcrobaticLoopReference(),
            "helix": HelixReference(), "csv": load_waypoints_csv(csv),
            "path": path_reference([[0, 0, 1], [2, 0, 1], [2, 2, 2]], speed=1.5, yaw=[0, 1, 2])}


def test_update_returns_rotorpys_flat_outputs_from_the_reference(tmp_path):
    for name, ref in _references(tmp_path).items():
        traj = as_rotorpy_trajectory(ref)
        for t in (0.0, 0.37, 1.9, 2.5):
            flat, s = traj.update(t), ref.sample(t)
            assert tuple(flat) == FLAT_OUTPUT_KEYS, name
            for key, want in zip(FLAT_OUTPUT_KEYS, (s.p, s.v, s.a, s.j, s.s, s.yaw, s.yaw_rate, s.yaw_acc)):
                np.testing.assert_array_equal(flat[key], want, err_msg=f"{name} {key} t={t}")
                if key.startswith("x"):
                    assert flat[key].shape == (3,) and flat[key].dtype == float
                else:
                    assert isinstance(flat[key], float)


def test_rotorpys_end_query_gets_the_end_point_at_rest(tmp_path):
    ref = path_reference([[0, 0, 1], [2, 0, 1], [2, 2, 2]], speed=1.5, yaw=[0, 1, 2])
    end = as_rotorpy_trajectory(ref).update(np.inf)
    np.testing.assert_allclose(end["x"], [2, 2, 2], atol=1e-9)
    assert end["yaw"] == pytest.approx(2.0, abs=1e-9)
    for key in ("x_dot", "x_ddot", "x_dddot", "x_ddddot"):
        np.testing.assert_array_equal(end[key], 0.0)
    lem = LemniscateReference()
    np.testing.assert_allclose(as_rotorpy_trajectory(lem).update(np.inf)["x"], lem.sample(lem.duration).p)


def test_round_trip_through_rotorpys_interface_is_the_reference(tmp_path):
    for name, ref in _references(tmp_path).items():
        back = TrajectoryReference(as_rotorpy_trajectory(ref))
        ts = np.array([0.0, 0.5, 1.25, 3.0])
        np.testing.assert_array_equal(back.positions(ts), ref.positions(ts), err_msg=name)
        a, b = back.sample(1.1), ref.sample(1.1)
        for k in ("p", "v", "a", "j", "s", "yaw", "yaw_rate", "yaw_acc"):
            np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=f"{name} {k}")


def test_only_position_references_become_trajectories():
    with pytest.raises(TypeError, match="position reference"):
        as_rotorpy_trajectory(AttitudeReference())
    with pytest.raises(TypeError, match="position reference"):
        as_rotorpy_trajectory(object())


def test_rotorpy_controller_reads_a_wrapped_reference_directly():
    ref = LemniscateReference()
    c = RotorPyController(CRAZYFLIE, trajectory=as_rotorpy_trajectory(ref))
    assert c.reference is ref


# --- RotorPy's controller on the paper's reference, in RotorPy's world -------------------------

@pytest.fixture(scope="module")
def lemniscate_flights():
    ref = LemniscateReference()
    se3 = _fly(SE3Control(CRAZYFLIE), as_rotorpy_trajectory(ref), LEMNISCATE_T)
    traj = as_rotorpy_trajectory(ref)
    ours = _fly(RotorPyController(CRAZYFLIE, trajectory=traj), traj, LEMNISCATE_T)
    return {"se3": se3, "ours": ours}


def test_rotorpys_se3control_flies_eq46_in_rotorpys_environment(lemniscate_flights):
    res, rms, peak = lemniscate_flights["se3"]
    print(f"SE3Control on Eq. (46), RotorPy Crazyflie: RMS {rms:.3f} m, max {peak:.3f} m")
    assert res["exit"].name == "TIMEOUT" and res["time"][-1] >= LEMNISCATE_T - 1e-9
    assert rms < SE3_RMS_LIMIT
    # the flown reference is Eq. (46) itself, at RotorPy's times
    ref = LemniscateReference()
    np.testing.assert_allclose(res["flat"]["x"], ref.positions(res["time"]), atol=1e-12)


def test_proposed_in_rotorpy_on_the_same_run(lemniscate_flights):
    res, rms, peak = lemniscate_flights["ours"]
    print(f"RotorPyController('proposed') on Eq. (46), RotorPy Crazyflie: RMS {rms:.3f} m, max {peak:.3f} m "
          f"(SE3Control {lemniscate_flights['se3'][1]:.3f} m)")
    assert res["exit"].name == "TIMEOUT"
    assert rms < OURS_RMS_LIMIT


class _DroppedFeedForward:
    """A wrong conversion: velocity and acceleration left out of the flat outputs."""

    def __init__(self, traj):
        self.traj = traj

    def update(self, t):
        f = dict(self.traj.update(t))
        f["x_dot"], f["x_ddot"] = np.zeros(3), np.zeros(3)
        return f


def test_the_se3_threshold_fails_a_wrong_conversion():
    traj = _DroppedFeedForward(as_rotorpy_trajectory(LemniscateReference()))
    f0 = as_rotorpy_trajectory(LemniscateReference()).update(0.0)
    x0 = {"x": f0["x"], "v": f0["x_dot"], "q": np.array([0, 0, 0, 1.0]), "w": np.zeros(3), "wind": np.zeros(3),
          "rotor_speeds": np.full(4, _hover(CRAZYFLIE))}
    env = Environment(vehicle=Multirotor(CRAZYFLIE, initial_state=x0), controller=SE3Control(CRAZYFLIE),
                      trajectory=traj, sim_rate=100)
    res = env.run(t_final=3.0, terminate=False)
    err = np.linalg.norm(res["state"]["x"] - res["flat"]["x"], axis=1)
    assert np.sqrt(np.mean(err ** 2)) > 2 * SE3_RMS_LIMIT


# --- the step from RotorPy's times ----------------------------------------------------------

@pytest.mark.parametrize("sim_rate", [50, 100, 200])
def test_controller_without_dt_learns_rotorpys_step(sim_rate):
    traj = ThreeDCircularTraj(center=np.array([0.0, 0.0, 1.0]), radius=np.array([1.0, 1.0, 0.0]),
                              freq=np.array([0.2, 0.2, 0.0]))
    ctrl = RotorPyController(CRAZYFLIE, trajectory=traj)   # no dt
    res, rms, _ = _fly(ctrl, traj, 2.0, sim_rate=sim_rate)
    print(f"sim_rate {sim_rate} Hz: RMS {rms:.4f} m")
    assert res["exit"].name == "TIMEOUT"
    assert ctrl.dt == pytest.approx(1.0 / sim_rate, rel=1e-9)
    assert ctrl.controller.dt == pytest.approx(1.0 / sim_rate, rel=1e-9)  # the attitude law's step
    # the MPC still plans once per 0.05 s period, whatever the rate (RotorPy calls update at
    # every time it logs); learning a step other than the assumed 10 ms rebuilds the
    # controller at the second call, which plans the first period once more
    periods = len({math.floor(t / 0.05 + 1e-6) for t in res["time"]})
    assert ctrl.n_plans == periods + (sim_rate != 100)
    assert rms < STEP_RMS_LIMIT


def test_irregular_steps_raise_a_clear_error():
    traj = ThreeDCircularTraj()
    ctrl = RotorPyController(CRAZYFLIE, trajectory=traj)
    state = {"x": traj.update(0)["x"], "v": np.zeros(3), "q": np.array([0, 0, 0, 1.0]), "w": np.zeros(3),
             "rotor_speeds": np.full(4, _hover(CRAZYFLIE))}
    for t in (0.0, 0.005, 0.010, 0.015):   # learns 5 ms
        ctrl.update(t, state, traj.update(t))
    assert ctrl.dt == pytest.approx(0.005)
    with pytest.raises(ValueError, match=r"stepped 0.01 s after steps of dt = 0.005 s.*regular steps") as e:
        ctrl.update(0.025, state, traj.update(0.025))
    assert "\n" not in str(e.value)
    fixed = RotorPyController(CRAZYFLIE, trajectory=traj, dt=0.01)
    fixed.update(0.0, state, traj.update(0.0))
    with pytest.raises(ValueError, match="stepped 0.02 s after steps of dt = 0.01 s"):
        fixed.update(0.02, state, traj.update(0.02))


def test_a_new_flight_relearns_the_step():
    traj = ThreeDCircularTraj()
    ctrl = RotorPyController(CRAZYFLIE, trajectory=traj)
    state = {"x": traj.update(0)["x"], "v": np.zeros(3), "q": np.array([0, 0, 0, 1.0]), "w": np.zeros(3),
             "rotor_speeds": np.full(4, _hover(CRAZYFLIE))}
    for t in (0.0, 0.02, 0.04):
        ctrl.update(t, state, traj.update(t))
    assert ctrl.dt == pytest.approx(0.02)
    for t in (0.0, 0.005, 0.01):   # back to t = 0: a new flight, at another rate
        ctrl.update(t, state, traj.update(t))
    assert ctrl.dt == pytest.approx(0.005)
