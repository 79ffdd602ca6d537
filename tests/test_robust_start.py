"""``robust`` starting at rest on a reference that already moves, with the vehicle's mass off its
model by -30 % ... +30 %, in quadmpc's world and in RotorPy (docs/design.md "A flight lost in its
first second").

The claim is about start-up, so the flights are short (2.5 s in quadmpc, 2 s in RotorPy). Every
flight must end ``ok`` and no MPC solve after the first plan may fail (the log's ``mpc_failures``
column, the RotorPy adapter's tracking MPC's ``n_failures``). The first plan is allowed to fail:
it starts from the measured acceleration, which a wrong model can put outside the box.

The references are circles of radius 1 m at z = 1 m, the vehicle at rest on their first point:
speeds 0.5 and 1 m/s, RotorPy's ``ThreeDCircularTraj(radius=[1, 1, 0], freq=[0.2, 0.2, 0])``'s
1.26 m/s, and :func:`joining_speed`, the circle that needs half the lateral acceleration the true
vehicle's thrust ball gives, so that the other half is there to catch up from rest.
"""
import importlib.util
import math

import numpy as np
import pytest

import quadmpc
from quadmpc.control.registry import make_controller
from quadmpc.control.robust import planned_thrust_fraction
from quadmpc.plant import make_state
from quadmpc.references import HelixReference
from quadmpc.sensors import TABLE6
from quadmpc.sim import SimConfig, simulate
from quadmpc.vehicle import G

RADIUS = 1.0                                     # m
MASS_SHARES = (-0.30, -0.15, 0.0, 0.15, 0.20, 0.30)
ROTORPY_CIRCLE_SPEED = 2.0 * math.pi * 0.2 * RADIUS   # 1.2566 m/s
T_WORLD, T_ROTORPY = 2.5, 2.0                    # s
TS = 0.05                                        # s, the MPC's step: failures of the first plan are allowed
JOINED = 0.05
"""m: the largest position error over the last 0.5 s on the circles of at most 1.26 m/s (they
need a tenth of the ball or less); measured 0.017 m at most, quadmpc's world, Table 6's noise."""
ENVELOPE = SimConfig().envelope
"""m: a RotorPy flight is ok while its position error stays inside quadmpc's envelope (RotorPy
has no status of its own; a controller stop raises)."""


def joining_speed(vehicle, radius=RADIUS):
    """m/s: the circle whose centripetal acceleration is half the horizontal reach of ``vehicle``'s
    thrust ball at hover weight, sqrt(Tm^2 - g^2) / 2 with Tm robust's planned thrust acceleration."""
    Tm = planned_thrust_fraction(vehicle) * vehicle.thrust_max / vehicle.mass
    return math.sqrt(radius * 0.5 * math.sqrt(Tm * Tm - G * G))


def _circle(speed):
    return HelixReference(radius=RADIUS, omega=speed / RADIUS, climb=0.0, yaw_rate=0.0, z0=1.0)


def _fly_world(vehicle_name, speed, share):
    nominal = quadmpc.get_vehicle(vehicle_name)
    true = nominal.with_(mass=nominal.mass * (1.0 + share))
    res = simulate(true, make_controller("robust", nominal), _circle(speed),
                   make_state(p=(RADIUS, 0.0, 1.0), vehicle=true), SimConfig(t_final=T_WORLD), noise=TABLE6, seed=0)
    log = res.log
    fails = log["mpc_failures"]
    after_first = int(fails.max() - fails[log.t < TS].max())
    err = np.linalg.norm(log.position() - log.reference_position(), axis=1)
    return res.status, after_first, float(err.max()), float(err[log.t >= log.t[-1] - 0.5].max())


def _speeds(vehicle_name, share):
    nominal = quadmpc.get_vehicle(vehicle_name)
    return (0.5, 1.0, ROTORPY_CIRCLE_SPEED, joining_speed(nominal.with_(mass=nominal.mass * (1.0 + share))))


@pytest.mark.parametrize("vehicle_name", ["paper", "hummingbird"])
def test_robust_starts_at_rest_on_a_moving_reference_with_a_mass_error(vehicle_name):
    bad = []
    for share in MASS_SHARES:
        for speed in _speeds(vehicle_name, share):
            status, after_first, _, late = _fly_world(vehicle_name, speed, share)
            if status != "ok" or after_first or (speed <= ROTORPY_CIRCLE_SPEED + 1e-9 and late > JOINED):
                bad.append((speed, share, status, after_first, late))
    assert not bad, bad


# --- RotorPy ---------------------------------------------------------------------------------

ROTORPY_POINTS = ((ROTORPY_CIRCLE_SPEED, 0.20), (ROTORPY_CIRCLE_SPEED, -0.30), (ROTORPY_CIRCLE_SPEED, 0.30),
                  (None, 0.20))
"""(speed m/s, mass share) of the RotorPy flights; None: :func:`joining_speed`. The first is the
flight that was lost (aerodynamics on, 20 % heavier, the circle of 1.26 m/s)."""


def _fly_rotorpy(speed, share):
    from rotorpy.environments import Environment
    from rotorpy.trajectories.circular_traj import ThreeDCircularTraj
    from rotorpy.vehicles.hummingbird_params import quad_params
    from rotorpy.vehicles.multirotor import Multirotor

    from quadmpc.integrations.rotorpy import RotorPyController
    from quadmpc.vehicle import vehicle_from_rotorpy
    plant = dict(quad_params)
    plant["mass"] = quad_params["mass"] * (1.0 + share)
    if speed is None:
        speed = joining_speed(vehicle_from_rotorpy(plant))
    f = speed / (2.0 * math.pi * RADIUS)
    traj = ThreeDCircularTraj(center=np.array([0.0, 0.0, 1.0]), radius=np.array([RADIUS, RADIUS, 0.0]),
                              freq=np.array([f, f, 0.0]))
    hover = math.sqrt(quad_params["mass"] * G / (4.0 * quad_params["k_eta"]))
    x0 = {"x": np.array(traj.update(0.0)["x"], float), "v": np.zeros(3), "q": np.array([0.0, 0.0, 0.0, 1.0]),
          "w": np.zeros(3), "wind": np.zeros(3), "rotor_speeds": np.full(4, hover)}
    ctrl = RotorPyController(quad_params, controller="robust", trajectory=traj)
    fails = []   # the tracking MPC's failure count after each call
    update = ctrl.update

    def counted(t, state, flat):
        cmd = update(t, state, flat)
        fails.append((t, ctrl.controller.mpc.n_failures))
        return cmd

    ctrl.update = counted
    env = Environment(vehicle=Multirotor(plant, initial_state=x0, aero=True), controller=ctrl, trajectory=traj,
                      sim_rate=100)
    res = env.run(t_final=T_ROTORPY, terminate=False, plot=False, animate_bool=False, verbose=False)
    err = np.linalg.norm(res["state"]["x"] - res["flat"]["x"], axis=1)
    first = max(n for t, n in fails if t < TS)
    return speed, fails[-1][1] - first, float(err.max()), float(err[res["time"] >= T_ROTORPY - 0.5].max())


@pytest.mark.skipif(importlib.util.find_spec("rotorpy") is None, reason="RotorPy is an extra: pip install 'quadmpc[rotorpy]'")
def test_robust_starts_at_rest_on_a_moving_circle_in_rotorpy_with_a_mass_error():
    bad = []
    for speed, share in ROTORPY_POINTS:
        v, after_first, worst, late = _fly_rotorpy(speed, share)
        lost = not worst < ENVELOPE
        if lost or after_first or (v <= ROTORPY_CIRCLE_SPEED + 1e-9 and late > JOINED):
            bad.append((v, share, after_first, worst, late))
    assert not bad, bad
