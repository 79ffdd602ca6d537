"""``robust`` starting at rest on a reference that already moves, with the vehicle's mass off its
model by -30 % ... +30 %, in quadmpc's world and in RotorPy (docs/design/robust.md "A flight lost in
its first second").

The claim is about start-up, so the flights are short (2.5 s in quadmpc, 2 s in RotorPy). Every
flight must end ``ok`` and no MPC solve after the first plan may fail (the log's ``mpc_failures``
column, the RotorPy adapter's tracking MPC's ``n_failures``). The first plan is allowed to fail:
it starts from the measured acceleration, which a wrong model can put outside the box.

The references are circles of radius 1 m at z = 1 m, the vehicle at rest on their first point:
speeds 0.5 and 1 m/s, RotorPy's ``ThreeDCircularTraj(radius=[1, 1, 0], freq=[0.2, 0.2, 0])``'s
1.26 m/s, :func:`joining_speed`, the circle that needs half the lateral acceleration the true
vehicle's thrust ball gives, so that the other half is there to catch up from rest, and
:func:`capability_speed`, the vehicle's capability for a start from rest: the joining speed, or
less where the circle turns the thrust faster than the motors' lag lets the attitude follow
(:func:`turn_rate_limit`). At the last two the flights are ok but still catching up at the end
(0.1-0.9 m over the last 0.5 s), so there the claim is only "ok, no MPC failure after the first
plan"; on the circles of at most 1.26 m/s they must also have joined. Beyond the capability,
the shaper's catch-up (a start from the vehicle when the first plan finds it far from the
reference) is tested on its own and on circles of 4 m at the thrust ball's whole reach.
"""
import importlib.util
import math
from dataclasses import replace

import numpy as np
import pytest

import quadmpc
import quadmpc.scenarios
from quadmpc.control.registry import make_controller
from quadmpc.control.robust import planned_thrust_fraction
from quadmpc.plant import make_state
from quadmpc.references import HelixReference
from quadmpc.sensors import TABLE6
from quadmpc.sim import SimConfig, simulate
from quadmpc.vehicle import G

RADIUS = 1.0                                     # m
MASS_SHARES = (-0.30, -0.15, 0.0, 0.15, 0.30)
ROTORPY_CIRCLE_SPEED = 2.0 * math.pi * 0.2 * RADIUS   # 1.2566 m/s
T_WORLD, T_ROTORPY = 2.5, 2.0                    # s
TS = 0.05                                        # s, the MPC's step: failures of the first plan are allowed
JOINED = 0.05
"""m: the largest position error over the last 0.5 s on the circles of at most 1.26 m/s (they
need a tenth of the ball or less); measured 0.017 m at most in quadmpc's world with Table 6's
noise, 0.026 m in RotorPy."""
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


def turn_rate_limit(vehicle):
    """rad/s: the fastest the thrust direction may turn in a start from rest, k_m / 2.

    On a circle of radius r at speed v the thrust turns at v / r; the roll and pitch the attitude
    loop must follow are sinusoids of that rate, made by the rotors through their first-order
    lag of bandwidth k_m. The motor lead cancels the lag only while the commands it asks
    (|1 + j w / k_m| times the torque's amplitude, phase atan(w / k_m) ahead) stay inside the
    motors' speeds; at k_m / 2 that is 1.12 times and 27 deg. Measured on Table 1's vehicle
    (k_m 10 1/s) started on 1 m circles with the reference's state and heading turning with
    the circle: tracked at 5 rad/s (0.008 m over the last 1 s of 4), not at 6 (0.64 m), lost at
    7 (docs/design/robust.md "A flight lost in its first second")."""
    return 0.5 * vehicle.k_m


def capability_speed(vehicle, radius=RADIUS):
    """m/s: the circle speed ``vehicle`` can join from rest with margin on both of its limits: the
    thrust ball (:func:`joining_speed`) and the rate at which it can turn its thrust
    (:func:`turn_rate_limit`, the circle turns it at v / r)."""
    return min(joining_speed(vehicle, radius), radius * turn_rate_limit(vehicle))


def _true_vehicle(vehicle_name, share):
    nominal = quadmpc.get_vehicle(vehicle_name)
    return nominal.with_(mass=nominal.mass * (1.0 + share))


def _speeds(vehicle_name, share):
    """(name, m/s) of the grid's circles for ``vehicle_name`` ``share`` off its mass; the
    capability only where it differs from the joining speed."""
    true = _true_vehicle(vehicle_name, share)
    out = [("0.5", 0.5), ("1", 1.0), ("1.26", ROTORPY_CIRCLE_SPEED), ("join", joining_speed(true))]
    if capability_speed(true) < joining_speed(true) - 1e-9:
        out.append(("capability", capability_speed(true)))
    return out


WORLD_CELLS = [pytest.param(name, share, speed, id=f"{name}-mass{share:+.0%}-{label}")
               for name in ("paper", "hummingbird", "crazyflie") for share in MASS_SHARES
               for label, speed in _speeds(name, share)]


@pytest.mark.parametrize("vehicle_name, share, speed", WORLD_CELLS)
def test_robust_starts_at_rest_on_a_moving_reference_with_a_mass_error(vehicle_name, share, speed):
    status, after_first, worst, late = _fly_world(vehicle_name, speed, share)
    assert status == "ok", (status, worst)
    assert after_first == 0
    if speed <= ROTORPY_CIRCLE_SPEED + 1e-9:
        assert late <= JOINED, late


# --- the thrust-scale estimate's range -------------------------------------------------------

@pytest.mark.parametrize("share", MASS_SHARES, ids=[f"mass{s:+.0%}" for s in MASS_SHARES])
def test_the_thrust_scale_estimate_represents_every_mass_error_of_the_grid(share):
    """A vehicle ``share`` off its model's mass scales its thrust acceleration by 1 / (1 + share):
    eta = 1 / (1 + share) - 1, 0.43 at -30 %. Fed d = eta u_T (b = 0) with a thrust that varies,
    the split's estimate is the unconstrained Kalman filter's at every step (recomputed here as
    one batch update of the three rows per step, by linear solves: the bound on |eta| never
    binds), and after 2 s that filter is within its own standard deviation sqrt(P_eta) of eta:
    the data are exact, so its error is what is left of the prior's (measured 1.3e-3 at -30 %
    against sqrt(P_eta) = 1.0e-2, and shrinking: 4e-6 after 8 s)."""
    from quadmpc.control.estimation import StateEstimator
    from quadmpc.interfaces import Measurement
    eta_true = 1.0 / (1.0 + share) - 1.0
    est = StateEstimator(PAPER, 5e-3)
    z = np.zeros(3)
    est.update(0.0, Measurement(0.0, z, z, z, np.eye(3), z), np.full(4, PAPER.hover_rpm))
    s, k = est.state, est.params
    x = np.concatenate([s.eta, s.b])
    for n in range(400):   # 2 s of attitude steps
        ph = 2.0 * math.pi * n / 100.0
        u_T = np.array([2.0 * math.sin(ph), 1.0 * math.cos(ph), G * (1.0 + 0.3 * math.sin(ph))])
        P0 = s.P_s + np.diag(k.split_q)
        s.d[:] = eta_true * u_T
        est._split(u_T)
        H = np.hstack([u_T[:, None], np.eye(3)])
        K = np.linalg.solve(H @ P0 @ H.T + k.split_r * np.eye(3), H @ P0).T
        x = x + K @ (s.d - H @ x)
        np.testing.assert_allclose(np.concatenate([s.eta, s.b]), x, rtol=1e-9, atol=1e-9 * max(1.0, np.abs(x).max()))
    assert abs(x[0] - eta_true) < math.sqrt(s.P_s[0, 0]), (x[0], eta_true, math.sqrt(s.P_s[0, 0]))


# --- RotorPy ---------------------------------------------------------------------------------

ROTORPY_POINTS = [pytest.param(speed, share, id=f"mass{share:+.0%}-{label}") for share in MASS_SHARES
                  for label, speed in (("1.26", ROTORPY_CIRCLE_SPEED), ("capability", None))]
ROTORPY_POINTS.insert(0, pytest.param(ROTORPY_CIRCLE_SPEED, 0.20, id="mass+20%-1.26"))
"""(speed m/s, mass share) of the RotorPy flights; None: :func:`capability_speed` of the true
vehicle (RotorPy's Hummingbird: its joining speed, its motors' k_m = 200 1/s do not bind). The
first is the flight that was lost (aerodynamics on, 20 % heavier, the circle of 1.26 m/s)."""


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
        speed = capability_speed(vehicle_from_rotorpy(plant))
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
@pytest.mark.parametrize("speed, share", ROTORPY_POINTS)
def test_robust_starts_at_rest_on_a_moving_circle_in_rotorpy_with_a_mass_error(speed, share):
    v, after_first, worst, late = _fly_rotorpy(speed, share)
    assert worst < ENVELOPE, worst
    assert after_first == 0
    if v <= ROTORPY_CIRCLE_SPEED + 1e-9:
        assert late <= JOINED, late


# --- the shaper's catch-up ---------------------------------------------------------------------

def _shaper_run(ref, vehicle_state, t_final):
    """The robust shaper of Table 1's vehicle fed ``ref``'s windows every Ts from 0 to ``t_final``,
    ``vehicle_state`` (3, 2), the vehicle's, at every plan: the shaper, the times, the shaped windows' first
    samples (n, 5, 3) and the raw ones."""
    from test_robust import _shaped

    from quadmpc.control.mpc.shaping import ReferenceShaper
    from quadmpc.control.robust import RobustSettings, shaping_mpc_settings
    rs = RobustSettings()
    shaper = ReferenceShaper(PAPER, shaping_mpc_settings(PAPER, rs),
                             shaping_mpc_settings(PAPER, replace(rs, shaping_bandwidth=rs.catchup_bandwidth)),
                             rs.catchup_far_share)
    return (shaper, *_shaped(shaper, ref, t_final, vehicle_state))


PAPER = quadmpc.get_vehicle("paper")


def _ball_speed(vehicle, radius=RADIUS):
    """m/s: the circle whose centripetal acceleration is the whole horizontal reach of the thrust ball."""
    return joining_speed(vehicle, radius) * math.sqrt(2.0)


def test_the_shaper_catches_up_from_rest_within_the_thrust_ball_and_then_passes_the_reference():
    """At rest on the first point of a circle at 0.9 of the ball's speed (6.8 m/s): the first plan
    finds the vehicle far (6.8 m/s off, more than 2 Ts x 58 m/s^2), so the catch-up starts from the
    vehicle's position and velocity; every shaped state stays in the thrust ball (measured 7 %
    inside it at most); it joins the reference (measured at 3.15 s) and starts on it there. From
    then on its position is the reference's but for the start transient of the shaper on a circle,
    which is not a trajectory of its piecewise-constant-snap model: started on this circle at 0 s
    the shaper is at most 5.6e-4 m off it, after the join 5.1e-4 m; asserted below 1e-3 m."""
    speed = 0.9 * _ball_speed(PAPER)
    ref = _circle(speed)
    start = np.column_stack([[RADIUS, 0.0, 1.0], np.zeros(3)])
    shaper, ts, out, raw = _shaper_run(ref, start, 4.0)
    assert shaper.engaged_at is not None and shaper.joined_at is not None and not shaper.catching_up
    np.testing.assert_allclose(out[0, 0:2].T, start, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out[0, 2:4], 0.0, rtol=0, atol=1e-12)
    st = shaper.mpc.settings
    Tm = st.thrust_fraction * PAPER.thrust_max / PAPER.mass
    c = np.linalg.norm(out[:, 2] + [0.0, 0.0, G], axis=1)
    assert np.all(c <= Tm), c.max() / Tm - 1.0
    on = ts >= shaper.joined_at - 1e-9
    assert on.any() and not on[0]
    np.testing.assert_array_equal(out[on][0, 0:4], raw[on][0, 0:4])   # started on the reference's state
    assert np.max(np.linalg.norm(out[on, 0] - raw[on, 0], axis=1)) < 1e-3


def test_the_shaper_starts_on_the_reference_when_the_vehicle_is_near_it_or_the_reference_is_outside_the_ball():
    """No catch-up when the vehicle already moves with the reference, nor when the first plan finds
    the reference outside the thrust ball (Eq. 47's loop: the shaper waits and starts on it)."""
    speed = 0.9 * _ball_speed(PAPER)
    ref = _circle(speed)
    v0 = ref.sample(0.0).v
    shaper, ts, out, raw = _shaper_run(ref, np.column_stack([[RADIUS, 0.0, 1.0], v0]), 1.0)
    assert shaper.engaged_at == 0.0 and shaper.joined_at is None and not shaper.catching_up
    sc = quadmpc.scenarios.SCENARIOS["acrobatic"]
    loop = sc.make_reference()
    shaper, ts, out, raw = _shaper_run(loop, np.column_stack([sc.p0, np.zeros(3)]), 0.5)
    assert shaper.engaged_at is not None and shaper.engaged_at > 0.0 and shaper.joined_at is None
    assert not shaper.catching_up


# --- at the thrust ball's reach -------------------------------------------------------------------

REACH_RADIUS = 4.0        # m
REACH_SHARES = (-0.30, 0.0, 0.30)
REACH_FRACTIONS = (0.9, 1.0)
T_REACH = 4.0             # s
"""At the ball's reach the flights do not converge (the error stays 0.5-2 m on circles of 1 m, 1-5
m on circles of 4 m: no thrust is left to catch up the last of it), so the claim is only "ok, no
MPC failure after the first plan". On circles of 4 m every flight lost without the catch-up (23 of
72: these shares at 0.9, 0.95 and 1.0 and -15 %, Table 6's noise seeds 0, 1, 2) was lost by 2.51 s,
so 4 s show it (docs/design/robust.md "A flight lost in its first second")."""


def _reach_speed(nominal, true, fraction, radius=REACH_RADIUS):
    """m/s: ``fraction`` of the speed of the circle whose centripetal acceleration is the whole
    horizontal reach of the smaller of the true vehicle's and the model's thrust balls (the ball
    the first plan knows: the thrust-scale estimate starts at 1)."""
    return fraction * min(_ball_speed(nominal, radius), _ball_speed(true, radius))


@pytest.mark.parametrize("vehicle_name", ["paper", "hummingbird"])
def test_robust_starts_at_rest_on_a_circle_at_the_thrust_balls_reach(vehicle_name):
    nominal = quadmpc.get_vehicle(vehicle_name)
    bad = []
    for share in REACH_SHARES:
        true = nominal.with_(mass=nominal.mass * (1.0 + share))
        for fraction in REACH_FRACTIONS:
            speed = _reach_speed(nominal, true, fraction)
            ref = HelixReference(radius=REACH_RADIUS, omega=speed / REACH_RADIUS, climb=0.0, yaw_rate=0.0, z0=1.0)
            res = simulate(true, make_controller("robust", nominal), ref,
                           make_state(p=(REACH_RADIUS, 0.0, 1.0), vehicle=true), SimConfig(t_final=T_REACH),
                           noise=TABLE6, seed=0)
            fails = res.log["mpc_failures"]
            after_first = int(fails.max() - fails[res.log.t < TS].max())
            if res.status != "ok" or after_first:
                bad.append((share, fraction, round(speed, 2), res.status, after_first))
    assert not bad, bad
