"""The RotorPy extra: vehicle conversion, plant cross-check, closed loop in RotorPy.

Skipped only when RotorPy is not installed (``pip install 'quadmpc[rotorpy]'``). Only
RotorPy modules that do not import torch are used (docs/guide/rotorpy.md): never
``rotorpy.wind.dryden_winds``, and no world files (the Environment's default empty world).
"""
import copy
import importlib.util
import math
import subprocess
import sys

import numpy as np
import pytest

if importlib.util.find_spec("rotorpy") is None:  # any other import problem is a failure
    pytest.skip("RotorPy is not installed: pip install 'quadmpc[rotorpy]'", allow_module_level=True)

from rotorpy.controllers.quadrotor_control import SE3Control  # noqa: E402
from rotorpy.environments import Environment  # noqa: E402
from rotorpy.trajectories.circular_traj import ThreeDCircularTraj  # noqa: E402
from rotorpy.trajectories.hover_traj import HoverTraj  # noqa: E402
from rotorpy.trajectories.lissajous_traj import TwoDLissajous  # noqa: E402
from rotorpy.vehicles.crazyflie_params import quad_params as CRAZYFLIE  # noqa: E402
from rotorpy.vehicles.hummingbird_params import quad_params as HUMMINGBIRD  # noqa: E402
from rotorpy.vehicles.multirotor import Multirotor  # noqa: E402
from rotorpy.vehicles.px4_sihsim_quadx_params import quad_params as PX4_SIH  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from quadmpc.integrations.rotorpy import (COMMAND_KEYS, FlatOutputExtrapolation,  # noqa: E402
                                          RotorPyController, measurement_from_rotorpy)
from quadmpc.plant import P, Q, RPM, W, Plant, make_state  # noqa: E402
from quadmpc.references import ReferenceSample  # noqa: E402
from quadmpc.vehicle import G, RAD_S_TO_RPM, VehicleError, vehicle_from_rotorpy  # noqa: E402

VEHICLES = {"crazyflie": CRAZYFLIE, "hummingbird": HUMMINGBIRD, "px4-sih-quadx": PX4_SIH}

WRENCH_RTOL = 1e-12       # our mixer against RotorPy's compute_body_wrench
PLANT_TOL = 1e-3          # m after 2 s, aerodynamics on; measured 3.1e-10 m (Crazyflie), 7.5e-6 m (Hummingbird)
ROTOR_RTOL = 1e-3         # rotor speeds after 2 s, relative; measured 4.6e-11, 2.7e-5
PLANT_T = 2.0             # s
PLANT_DT_OURS = 1e-3      # s, our RK4 step (RotorPy: its RK45 over each 0.01 s step)
SIM_RATE = 100            # Hz, RotorPy's Environment default
FLIGHT_T = 4.0            # s

# RMS position error (m) over 4 s on RotorPy's Crazyflie with its aerodynamics on, thresholds
# about 3x the values measured (docs/design/rotorpy.md "Closed loop against SE3Control"):
#   circle     ours 0.102, ours extrapolating 0.099, SE3Control 0.027
#   lissajous  ours 0.096, ours extrapolating 0.162, SE3Control 0.085
ERROR_LIMITS = {
    # trajectory: (ours with the trajectory object, ours extrapolating, SE3Control)
    "circle": (0.30, 0.30, 0.08),
    "lissajous": (0.30, 0.50, 0.25),
}


def _circle():
    return ThreeDCircularTraj(center=np.array([0.0, 0.0, 1.0]), radius=np.array([1.0, 1.0, 0.0]),
                              freq=np.array([0.2, 0.2, 0.0]))


def _lissajous():
    return TwoDLissajous(A=1.0, B=1.0, a=1.0, b=2.0, height=1.0)


TRAJECTORIES = {"circle": _circle, "lissajous": _lissajous}


def _hover_rad_s(params):
    return math.sqrt(params["mass"] * G / (4.0 * params["k_eta"]))


def _rotorpy_state(x, v, q_xyzw, w, rotor_speeds):
    return {"x": np.array(x, float), "v": np.array(v, float), "q": np.array(q_xyzw, float),
            "w": np.array(w, float), "wind": np.zeros(3), "rotor_speeds": np.array(rotor_speeds, float)}


# --- installation ------------------------------------------------------------------------

def test_the_rotorpy_modules_used_need_no_torch():
    """RotorPy 3.0.0 imports torch only in rotorpy.wind.dryden_winds (docs/guide/rotorpy.md)."""
    code = ("import sys; sys.modules['torch'] = None\n"  # any 'import torch' now raises
            "import rotorpy.environments, rotorpy.vehicles.multirotor, rotorpy.wind.default_winds\n"
            "import rotorpy.controllers.quadrotor_control, rotorpy.trajectories.circular_traj\n"
            "import rotorpy.trajectories.lissajous_traj, rotorpy.vehicles.crazyflie_params\n"
            "import quadmpc.integrations.rotorpy\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr


# --- vehicle conversion ---------------------------------------------------------------

@pytest.mark.parametrize("name", VEHICLES)
def test_vehicle_from_rotorpy_units(name):
    params = VEHICLES[name]
    v = vehicle_from_rotorpy(params, name)
    assert v.mass == params["mass"]
    J = Multirotor(params, aero=False).inertia
    np.testing.assert_array_equal(v.inertia, J)
    assert v.hover_rpm / RAD_S_TO_RPM == pytest.approx(_hover_rad_s(params), rel=1e-12)
    assert v.k_m == pytest.approx(1.0 / params["tau_m"], rel=1e-15)
    assert v.omega_max / RAD_S_TO_RPM == pytest.approx(params["rotor_speed_max"], rel=1e-15)
    assert v.omega_min / RAD_S_TO_RPM == pytest.approx(params["rotor_speed_min"], abs=1e-12)
    assert RAD_S_TO_RPM == pytest.approx(9.549296585513721, rel=1e-15)  # 60 / (2 pi)


@pytest.mark.parametrize("name", VEHICLES)
def test_mixer_gives_rotorpys_thrust_and_moments(name):
    """Per-rotor speeds to collective thrust and body moments, ours against RotorPy's own."""
    params = VEHICLES[name]
    v = vehicle_from_rotorpy(params, name)
    mr = Multirotor(params, aero=False)
    rng = np.random.default_rng(7)
    hover = _hover_rad_s(params)
    for _ in range(20):
        speeds = hover * rng.uniform(0.5, 1.3, 4)
        F, M = mr.compute_body_wrench(np.zeros(3), speeds, np.zeros(3))
        ours = v.mixer @ (speeds * RAD_S_TO_RPM) ** 2
        np.testing.assert_allclose(ours[3], F[2], rtol=WRENCH_RTOL)
        np.testing.assert_allclose(ours[:3], M, rtol=WRENCH_RTOL, atol=WRENCH_RTOL * np.abs(M).max())


def test_spin_signs_give_the_same_yaw_torque_as_rotorpy():
    """RotorPy's rotor_directions +1 rotors push the body to +yaw; so do our spin -1 rotors."""
    v = vehicle_from_rotorpy(CRAZYFLIE)
    dirs = np.asarray(CRAZYFLIE["rotor_directions"])
    np.testing.assert_array_equal(v.rotor_spins, -dirs)
    speeds = np.where(dirs > 0, 1.1, 1.0) * _hover_rad_s(CRAZYFLIE)
    _, M = Multirotor(CRAZYFLIE, aero=False).compute_body_wrench(np.zeros(3), speeds, np.zeros(3))
    tau = v.mixer @ (speeds * RAD_S_TO_RPM) ** 2
    assert M[2] > 0 and tau[2] > 0
    assert tau[2] == pytest.approx(M[2], rel=WRENCH_RTOL)
    np.testing.assert_allclose(tau[:2], 0.0, atol=1e-15)


def test_vehicle_from_rotorpy_names_bad_parameters():
    bad = dict(CRAZYFLIE)
    del bad["tau_m"]
    with pytest.raises(VehicleError, match="tau_m"):
        vehicle_from_rotorpy(bad)
    with pytest.raises(VehicleError, match="num_rotors"):
        vehicle_from_rotorpy({**CRAZYFLIE, "num_rotors": 6})
    with pytest.raises(VehicleError, match="rotor_directions"):
        vehicle_from_rotorpy({**CRAZYFLIE, "rotor_directions": np.array([1, -1, 2, -1])})


# --- plant cross-check ------------------------------------------------------------------

def _motor_commands(hover):
    """Hover plus small roll, pitch and yaw sinusoids (shares of hover), rad/s, against time."""
    roll = np.array([1.0, 1.0, -1.0, -1.0])    # in the Crazyflie's rotor order
    pitch = np.array([1.0, -1.0, -1.0, 1.0])
    yaw = np.array([1.0, -1.0, 1.0, -1.0])
    return lambda t: hover * (1.0 + 6e-4 + 1.2e-3 * np.sin(2 * np.pi * t) * roll
                              + 1.2e-3 * np.sin(2 * np.pi * 0.8 * t) * pitch + 1.2e-2 * np.sin(np.pi * t) * yaw)


def _fly_both(params, vehicle):
    hover = _hover_rad_s(params)
    cmd = _motor_commands(hover)
    q0 = Rotation.from_euler("xyz", [0.1, -0.05, 0.4]).as_quat()  # [i, j, k, w]
    s = _rotorpy_state([0.1, -0.2, 1.0], [0.2, 0.1, -0.1], q0, [0.1, -0.05, 0.2], np.full(4, hover))
    x = make_state(p=s["x"], v=s["v"], q=[q0[3], *q0[:3]], w=s["w"], rpm=s["rotor_speeds"] * RAD_S_TO_RPM)
    mr = Multirotor(params, initial_state=copy.deepcopy(s), aero=vehicle.has_aero)
    plant = Plant(vehicle, dt=PLANT_DT_OURS)
    dt = 1.0 / SIM_RATE
    n_sub = int(round(dt / PLANT_DT_OURS))
    for k in range(int(round(PLANT_T / dt))):
        u = cmd(k * dt)
        s = mr.step(s, {"cmd_motor_speeds": u}, dt)
        for i in range(n_sub):
            x = plant.step(k * dt + i * PLANT_DT_OURS, x, u * RAD_S_TO_RPM)
    return s, x


@pytest.mark.parametrize("name", ["crazyflie", "hummingbird"])
def test_our_plant_and_rotorpys_agree(name):
    """Same vehicle, same motor commands, same initial state, both with RotorPy's aerodynamics
    (the presets carry its coefficients; tests/test_aero.py checks them term by term)."""
    params = VEHICLES[name]
    s, x = _fly_both(params, vehicle_from_rotorpy(params, name))
    assert np.max(np.abs(x[P] - s["x"])) < PLANT_TOL
    np.testing.assert_allclose(x[Q], [s["q"][3], *s["q"][:3]], atol=PLANT_TOL)
    np.testing.assert_allclose(x[W], s["w"], atol=PLANT_TOL)
    np.testing.assert_allclose(x[RPM] / RAD_S_TO_RPM, s["rotor_speeds"], rtol=ROTOR_RTOL)
    # the run is not trivial: the vehicle moved and turned
    assert np.linalg.norm(s["x"] - [0.1, -0.2, 1.0]) > 0.5


def test_plant_cross_check_catches_a_spin_sign_error():
    v = vehicle_from_rotorpy(CRAZYFLIE)
    wrong = v.with_(rotor_spins=tuple(-s for s in v.rotor_spins))
    s, x = _fly_both(CRAZYFLIE, wrong)
    assert np.max(np.abs(x[P] - s["x"])) > 100 * PLANT_TOL


# --- the adapter ------------------------------------------------------------------------

def test_measurement_reads_rotorpys_scalar_last_quaternion():
    v = vehicle_from_rotorpy(CRAZYFLIE)
    rot = Rotation.from_euler("zyx", [0.7, -0.3, 0.2])
    hover = _hover_rad_s(CRAZYFLIE)
    s = _rotorpy_state([1, 2, 3], [0.1, 0, 0], rot.as_quat(), [0.1, 0.2, 0.3], np.full(4, hover))
    m = measurement_from_rotorpy(0.5, s, v)
    np.testing.assert_allclose(m.R_WB, rot.as_matrix(), atol=1e-14)
    np.testing.assert_allclose(m.w_B, s["w"])
    # the thrust model: hover thrust along the tilted z_b
    np.testing.assert_allclose(m.a_W, G * rot.as_matrix()[:, 2] - [0, 0, G], atol=1e-12)


def test_hover_command_dict():
    """At hover on HoverTraj: RotorPy's keys, hover speeds in rad/s, cmd_q scalar-last."""
    traj = HoverTraj(x0=np.array([0.0, 0.0, 1.0]))
    c = RotorPyController(CRAZYFLIE, trajectory=traj)
    hover = _hover_rad_s(CRAZYFLIE)
    rot = Rotation.from_euler("z", 0.0)
    s = _rotorpy_state([0, 0, 1], [0, 0, 0], rot.as_quat(), [0, 0, 0], np.full(4, hover))
    out = c.update(0.0, s, traj.update(0.0))
    assert set(out) == set(COMMAND_KEYS)
    np.testing.assert_allclose(out["cmd_motor_speeds"], hover, rtol=1e-6)
    assert out["cmd_thrust"] == pytest.approx(CRAZYFLIE["mass"] * G, rel=1e-9)
    np.testing.assert_allclose(out["cmd_motor_thrusts"], CRAZYFLIE["k_eta"] * out["cmd_motor_speeds"] ** 2)
    np.testing.assert_allclose(Rotation.from_quat(out["cmd_q"]).as_matrix(), c.last_command.R_WB_des, atol=1e-12)
    np.testing.assert_allclose(out["cmd_acc"], [0, 0, G], atol=1e-9)


def test_replans_at_20_hz_and_checks_the_step():
    traj = HoverTraj(x0=np.array([0.0, 0.0, 1.0]))
    c = RotorPyController(CRAZYFLIE, trajectory=traj, dt=0.01)
    hover = _hover_rad_s(CRAZYFLIE)
    s = _rotorpy_state([0, 0, 1], [0, 0, 0], [0, 0, 0, 1], [0, 0, 0], np.full(4, hover))
    t = 0.0
    for _ in range(100):  # RotorPy accumulates t += t_step
        c.update(t, s, traj.update(t))
        t += 0.01
    assert c.n_plans == 20
    c.update(0.0, s, traj.update(0.0))  # back to t = 0: a new flight
    assert c.n_plans == 1
    with pytest.raises(ValueError, match="dt"):
        c.update(0.005, s, traj.update(0.005))
    with pytest.raises(TypeError, match="dt"):
        RotorPyController(CRAZYFLIE, dt_attitude=0.005)


def test_extrapolation_is_the_taylor_polynomial():
    e = FlatOutputExtrapolation(order=3, horizon=1.0)
    p, v, a, j, s = (np.array([1.0, 0, 0]), np.array([0, 2.0, 0]), np.array([0, 0, 3.0]),
                     np.array([4.0, 0, 0]), np.array([9.0, 9, 9]))
    e.set(ReferenceSample(2.0, p, v, a, j, s, 0.1, 0.2, 0.3))
    tau = 0.5
    want = p + v * tau + a * tau ** 2 / 2 + j * tau ** 3 / 6  # snap is beyond order 3
    np.testing.assert_allclose(e.positions([2.0 + tau]), [want], rtol=1e-14)
    np.testing.assert_allclose(e.sample(2.0 + tau).v, v + a * tau + j * tau ** 2 / 2, rtol=1e-14)
    assert e.yaws([2.5])[0] == pytest.approx(0.1 + 0.2 * 0.5 + 0.3 * 0.125)
    held = e.sample(4.0)  # beyond the horizon: the point at 1 s, at rest
    np.testing.assert_allclose(held.p, p + v + a / 2 + j / 6, rtol=1e-14)
    np.testing.assert_array_equal(held.v, 0.0)


# --- closed loop in RotorPy's Environment ---------------------------------------------------

def _fly_in_rotorpy(traj, controller):
    f0 = traj.update(0.0)
    x0 = _rotorpy_state(f0["x"], f0["x_dot"], [0, 0, 0, 1], [0, 0, 0], np.full(4, _hover_rad_s(CRAZYFLIE)))
    env = Environment(vehicle=Multirotor(CRAZYFLIE, initial_state=x0), controller=controller,
                      trajectory=traj, sim_rate=SIM_RATE)
    res = env.run(t_final=FLIGHT_T, terminate=False)
    err = np.linalg.norm(res["state"]["x"] - res["flat"]["x"], axis=1)
    return res, float(np.sqrt(np.mean(err ** 2))), float(np.max(err))


@pytest.fixture(scope="module")
def flights():
    """RMS errors of the three controllers on both trajectories, flown once for the module."""
    out = {}
    for name, make in TRAJECTORIES.items():
        runs = {"ours": lambda tr: RotorPyController(CRAZYFLIE, trajectory=tr, dt=1.0 / SIM_RATE),
                "ours-extrapolating": lambda tr: RotorPyController(CRAZYFLIE, dt=1.0 / SIM_RATE),
                "se3": lambda tr: SE3Control(CRAZYFLIE)}
        for label, ctrl in runs.items():
            traj = make()
            out[name, label] = _fly_in_rotorpy(traj, ctrl(traj))
    return out


@pytest.mark.parametrize("name", TRAJECTORIES)
def test_tracks_rotorpys_trajectories_with_bounded_error(flights, name):
    lim_ours, lim_extrap, lim_se3 = ERROR_LIMITS[name]
    errors = {label: flights[name, label][1] for label in ("ours", "ours-extrapolating", "se3")}
    print(f"{name}: RMS position error (m) {errors}, max "
          f"{ {label: round(flights[name, label][2], 4) for label in errors} }")
    for label in errors:
        res = flights[name, label][0]
        assert res["exit"].name == "TIMEOUT", (label, res["exit"])  # flew the whole time
        assert res["time"][-1] >= FLIGHT_T - 1e-9
    assert errors["ours"] < lim_ours
    assert errors["ours-extrapolating"] < lim_extrap
    assert errors["se3"] < lim_se3  # the comparison's baseline flew as RotorPy means it to
