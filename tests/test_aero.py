"""The plant's aerodynamics, term by term against RotorPy 3.0.0's ``Multirotor``.

RotorPy's tests are skipped only when RotorPy is not installed; only its torch-free modules
are imported (docs/guide/rotorpy.md, "RotorPy 3.0.0 and torch": ``rotorpy.vehicles.multirotor`` and the
``*_params`` modules).

Round-off bounds (tests/roundoff.py's model, U = 2^-53). Two float64 evaluations of the same
formula differ, to first order, by at most ``n U`` times the sum of the magnitudes of the
terms that make up the result, ``n`` the number of roundings along the longest path from an
input to the result, counted for both evaluations. Along any path of v' there are at most 16
roundings in one evaluation: the unit conversion of a coefficient and a rotor speed (3), the
entries of R from the quaternion (3, and scipy's normalisation of q: 2), R^T (v - wind) (4),
the hub's airspeed and a product with it (3), then a sum over 4 rotors and the drag and the
rotation back (6), the division by m (1); w' and the rotor accelerations have fewer. So
``N_ROUND = 32`` for two evaluations. The magnitudes are bounded from the inputs: with
``U_i = |v| + |wind| + |w| |r_i|`` (every hub's airspeed, and the scale of the subtraction
v - wind), a force component is at most ``F_mag = sum_i (k_f w_i^2 + k_max w_i U_i + k_h U_i^2)
+ c_max U_0^2``, a moment component ``M_mag = sum_i (|r_i| (k_f w_i^2 + k_max w_i U_i + k_h
U_i^2) + k_n w_i^2 + k_flap w_i U_i) + |w| ||J|| |w|``.
"""
import importlib.util

import numpy as np
import pytest

from quadmpc.plant import (Plant, aero_constants, aero_force_W, derivative_nb, plant_constants,
                           state_derivative)
from quadmpc.vehicle import AERO_FIELDS, PAPER, RAD_S_TO_RPM, get_vehicle, rotorpy_params, vehicle_from_rotorpy

from roundoff import U

HAVE_ROTORPY = importlib.util.find_spec("rotorpy") is not None
needs_rotorpy = pytest.mark.skipif(not HAVE_ROTORPY, reason="RotorPy is not installed: pip install 'quadmpc[rotorpy]'")

PRESETS = ("crazyflie", "hummingbird")
N_STATES = 300           # random states per preset
V_MAX = 15.0             # m/s, the largest speed drawn
WIND_MAX = 10.0          # m/s, the largest wind drawn
RATE_MAX = 10.0          # rad/s, per axis
N_ROUND = 32             # roundings along a path, two evaluations (module docstring)


FLAP = 1e-6   # kg m/rad: a flapping coefficient for the check (both presets publish 0)


def _rotorpy_case(case):
    """(RotorPy params, our vehicle) of a preset; "hummingbird+flap" adds FLAP to the Hummingbird
    so that the flapping moment is checked too."""
    if case == "hummingbird+flap":
        q = rotorpy_params("hummingbird")
        q["k_flap"] = FLAP
        return q, vehicle_from_rotorpy(q, name=case)
    return rotorpy_params(case), get_vehicle(case)


def _draws(vehicle, rng, n):
    """n random (x, rpm command, wind): any attitude, speeds up to V_MAX, rotor speeds and
    commands inside the limits, winds up to WIND_MAX."""
    out = []
    lo, hi = vehicle.omega_min, vehicle.omega_max
    for _ in range(n):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        v = rng.normal(size=3)
        v *= V_MAX * rng.uniform() ** (1 / 3) / np.linalg.norm(v)
        wind = rng.normal(size=3)
        wind *= WIND_MAX * rng.uniform() / np.linalg.norm(wind)
        x = np.concatenate([rng.normal(size=3), v, q, rng.uniform(-RATE_MAX, RATE_MAX, 3), rng.uniform(lo, hi, 4)])
        out.append((x, rng.uniform(lo, hi, 4), wind))
    return out


def _bounds(vehicle, x, cmd, wind):
    """Round-off tolerances of (v', q', w', rpm') for two evaluations (module docstring)."""
    vt = vehicle
    v, w, om = x[3:6], x[10:13], x[13:17]
    r = np.linalg.norm(np.asarray(vt.rotor_positions), axis=1)
    Ui = np.linalg.norm(v) + np.linalg.norm(wind) + np.linalg.norm(w) * r
    U0 = np.linalg.norm(v) + np.linalg.norm(wind)
    k_max = max(vt.k_d, vt.k_z)
    per_rotor = vt.k_f * om ** 2 + k_max * om * Ui + vt.k_h * Ui ** 2
    F_mag = per_rotor.sum() + max(vt.c_Dx, vt.c_Dy, vt.c_Dz) * U0 ** 2
    J = vt.inertia
    M_mag = (r * per_rotor + vt.k_n * om ** 2 + vt.k_flap * om * Ui).sum() + np.linalg.norm(w) ** 2 * np.linalg.norm(J, 2)
    return (N_ROUND * U * (F_mag / vt.mass + 9.81),
            N_ROUND * U * np.linalg.norm(w),
            N_ROUND * U * np.linalg.norm(vt.inertia_inv, 2) * M_mag,
            N_ROUND * U * vt.k_m * (np.abs(cmd) + np.abs(om)))


def _check(ours, theirs, bounds, what):
    """ours, theirs: (v', q', w', rpm') in the same units; the largest error over its bound."""
    worst = 0.0
    for a, b, tol, name in zip(ours, theirs, bounds, ("v'", "q'", "w'", "rpm'")):
        err = np.abs(np.asarray(a) - np.asarray(b))
        assert np.all(err <= tol), f"{what}: {name} differs by {err} > {tol}"
        worst = max(worst, float(np.max(err / tol)))
    return worst


@needs_rotorpy
@pytest.mark.parametrize("name", PRESETS + ("hummingbird+flap",))
def test_state_derivative_equals_rotorpy_multirotor_term_by_term(name):
    """For random states, commands and winds, quadmpc's state_derivative equals RotorPy's
    Multirotor._s_dot_fn (aerodynamics on) in every component, to round-off."""
    from rotorpy.vehicles.multirotor import Multirotor
    params, vehicle = _rotorpy_case(name)
    assert vehicle.has_aero
    mr = Multirotor(params, aero=True)
    rng = np.random.default_rng(20261219)
    for x, cmd, wind in _draws(vehicle, rng, N_STATES):
        qw, qx, qy, qz = x[6:10]
        s = np.concatenate([x[0:6], [qx, qy, qz, qw], x[10:13], wind, x[13:17] / RAD_S_TO_RPM])
        sd = mr._s_dot_fn(0.0, s, cmd / RAD_S_TO_RPM)
        dx = state_derivative(0.0, x, cmd, vehicle, wind=wind)
        np.testing.assert_array_equal(dx[0:3], sd[0:3])
        theirs = (sd[3:6], np.array([sd[9], sd[6], sd[7], sd[8]]), sd[10:13], sd[16:20] * RAD_S_TO_RPM)
        ours = (dx[3:6], dx[6:10], dx[10:13], dx[13:17])
        _check(ours, theirs, _bounds(vehicle, x, cmd, wind), name)


@needs_rotorpy
@pytest.mark.parametrize("name", PRESETS)
def test_aero_force_is_rotorpy_body_force_less_thrust(name):
    """aero_force_W is RotorPy's total force without the rotors' k_eta omega^2 thrust."""
    from rotorpy.vehicles.multirotor import Multirotor
    from scipy.spatial.transform import Rotation
    params, vehicle = _rotorpy_case(name)
    mr = Multirotor(params, aero=True)
    rng = np.random.default_rng(7)
    for x, cmd, wind in _draws(vehicle, rng, 50):
        qw, qx, qy, qz = x[6:10]
        R = Rotation.from_quat([qx, qy, qz, qw]).as_matrix()
        om = x[13:17] / RAD_S_TO_RPM
        F_B, _ = mr.compute_body_wrench(x[10:13], om, R.T @ (x[3:6] - wind))
        F_B[2] -= mr.k_eta * np.sum(om ** 2)
        tol = _bounds(vehicle, x, cmd, wind)[0] * vehicle.mass
        np.testing.assert_allclose(aero_force_W(x, vehicle, wind), R @ F_B, rtol=0, atol=tol)


@pytest.mark.parametrize("name", PRESETS + ("hummingbird+flap",))
def test_compiled_derivative_equals_the_readable_one(name):
    """The compiled plant's derivative (the RK4 stage function) equals state_derivative with
    aerodynamics and wind, to the round-off of two evaluations."""
    vehicle = _rotorpy_case(name)[1]
    pc, ac = plant_constants(vehicle), aero_constants(vehicle)
    rng = np.random.default_rng(11)
    out, zero = np.empty(17), np.zeros(3)
    for x, cmd, wind in _draws(vehicle, rng, N_STATES):
        dx = state_derivative(0.0, x, cmd, vehicle, wind=wind)
        derivative_nb(x, cmd, zero, zero, pc, out, wind, ac)
        _check((out[3:6], out[6:10], out[10:13], out[13:]), (dx[3:6], dx[6:10], dx[10:13], dx[13:]),
               _bounds(vehicle, x, cmd, wind), name)


def test_aerodynamic_terms_vanish_at_rest_in_still_air():
    """Hover at rest, no wind: every aerodynamic term is zero (the airspeed is), so hover stays
    an equilibrium on a vehicle with aerodynamics."""
    vehicle = get_vehicle("hummingbird")
    x = np.zeros(17)
    x[6], x[13:17] = 1.0, vehicle.hover_rpm
    dx = state_derivative(0.0, x, x[13:17], vehicle, wind=np.zeros(3))
    assert np.max(np.abs(dx[3:13])) < 1e-13


def test_each_term_has_its_sign_and_direction():
    """Closed forms, one coefficient at a time, level attitude, no body rates, motors at speed w:
    drag -c_Dx |v| v_x; rotor drag -4 k_d w v_x; lift 4 k_h v_x^2 upwards; flapping about -y."""
    w, vx = 20000.0, 3.0
    x = np.zeros(17)
    x[3], x[6], x[13:17] = vx, 1.0, w
    base = PAPER.with_()
    cases = {"c_Dx": (0.01, np.array([-0.01 * vx * vx, 0, 0])),
             "k_d": (1e-8, np.array([-4e-8 * w * vx, 0, 0])),
             "k_h": (1e-3, np.array([0, 0, 4e-3 * vx * vx]))}
    for field, (val, force) in cases.items():
        f = aero_force_W(x, base.with_(**{field: val}))
        np.testing.assert_allclose(f, force, rtol=1e-14, atol=1e-18)
    veh = base.with_(k_flap=1e-9)
    dw = state_derivative(0.0, x, x[13:17], veh)[10:13] - state_derivative(0.0, x, x[13:17], base)[10:13]
    # M = -k_flap w (u x z_b) per rotor = -k_flap w (0, -v_x, 0): +y, 4 rotors
    np.testing.assert_allclose(dw, veh.inertia_inv @ np.array([0.0, 4e-9 * w * vx, 0.0]), rtol=1e-12)


def test_without_coefficients_wind_has_no_effect_and_warns():
    """The paper's vehicle has no aerodynamic terms: the derivative ignores the wind bit for bit,
    and a Plant given a wind warns once that it has no effect."""
    assert not PAPER.has_aero
    x = np.zeros(17)
    x[3:6], x[6], x[13:17] = (4.0, -2.0, 1.0), 1.0, PAPER.hover_rpm
    a = state_derivative(0.0, x, x[13:17], PAPER)
    b = state_derivative(0.0, x, x[13:17], PAPER, wind=np.array([10.0, 0.0, 0.0]))
    np.testing.assert_array_equal(a, b)
    with pytest.warns(UserWarning, match="no aerodynamic coefficients"):
        Plant(PAPER, wind=lambda t: np.array([5.0, 0.0, 0.0]))


@pytest.mark.parametrize("backend", ("numba", "numpy"))
def test_plant_backends_agree_with_aerodynamics_in_a_wind(backend):
    """Both Plant backends integrate the aerodynamics in a time-varying wind the same way
    (the numba path samples the wind at the RK4 stage times): 0.5 s, 1 ms steps."""
    vehicle = get_vehicle("hummingbird")
    wind = lambda t: np.array([3.0 * np.sin(2.0 * t), 1.0, -0.5 * t])  # noqa: E731
    x0 = np.zeros(17)
    x0[3:6], x0[6], x0[13:17] = (2.0, 0.0, 0.5), 1.0, vehicle.hover_rpm
    cmd = vehicle.hover_rpm * np.array([1.01, 0.99, 1.0, 1.0])
    ref = Plant(vehicle, 1e-3, backend="numpy", wind=wind).advance(0.0, x0, cmd, 500)
    got = Plant(vehicle, 1e-3, backend=backend, wind=wind).advance(0.0, x0, cmd, 500)
    # 500 steps of round-off amplified by an O(1) flow: 1e-10 relative is a wide margin
    np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-10)
    still = Plant(vehicle, 1e-3, backend=backend).advance(0.0, x0, cmd, 500)
    assert np.max(np.abs(still[0:3] - got[0:3])) > 1e-3    # the wind is felt


def test_aero_coefficients_are_vehicle_fields_and_toml_keys(tmp_path):
    """Every coefficient is a validated Vehicle field, 0 by default, and a TOML key."""
    for f in AERO_FIELDS:
        assert getattr(PAPER, f) == 0.0
    p = tmp_path / "v.toml"
    p.write_text('preset = "paper"\nk_d = 1e-9\nc_Dz = 0.02\n')
    v = get_vehicle(str(p))
    assert v.k_d == 1e-9 and v.c_Dz == 0.02 and v.has_aero
    from quadmpc.vehicle import VehicleError
    with pytest.raises(VehicleError, match="k_h"):
        PAPER.with_(k_h=-1.0)


def test_presets_carry_rotorpy_coefficients_in_quadmpc_units():
    """crazyflie and hummingbird: RotorPy's coefficients, those multiplying a rotor speed
    converted from per rad/s to per RPM."""
    for name in PRESETS:
        q, v = rotorpy_params(name), get_vehicle(name)
        for f in ("c_Dx", "c_Dy", "c_Dz", "k_h"):
            assert getattr(v, f) == q[f]
        for f in ("k_d", "k_z", "k_flap"):
            assert getattr(v, f) == q[f] / RAD_S_TO_RPM


# Whole flights: the same open-loop command sequence in both simulators, 10 s. Hover speed with a
# 2 % collective sine (0.5 Hz), a 0.02 % roll differential cosine (1 Hz) and a 1 % yaw
# differential sine (0.3 Hz), held for 10 ms each, in a steady 2.2 m/s wind: the vehicle stays
# near level and drifts downwind with the air (an open-loop quadrotor has no attitude feedback;
# the roll term is small so that its mean tilt stays small over 10 s).
FLIGHT_T, FLIGHT_H = 10.0, 0.01      # s, command period
FLIGHT_WIND = np.array([2.0, -1.0, 0.0])
RK45_LOOSE = 1e6   # rtol and atol of RotorPy's RK45: no step is rejected, so each call takes one step


def _rk45_one_step(h):
    """RotorPy's integrator (solve_ivp's RK45, Dormand-Prince 5(4)) as a fixed-step method of step
    ``h``: first and largest step ``h``, tolerances that never reject it."""
    return {"method": "RK45", "first_step": h, "max_step": h, "rtol": RK45_LOOSE, "atol": RK45_LOOSE}


def _command(vehicle, t):
    h = vehicle.hover_rpm
    roll, yaw = 2e-4 * h * np.cos(2 * np.pi * t), 0.01 * h * np.sin(2 * np.pi * 0.3 * t)
    # RotorPy's order: r1 (+x, +y), r2 (+x, -y), r3 (-x, -y), r4 (-x, +y)
    return (h * (1 + 0.02 * np.sin(np.pi * t)) + roll * np.array([1, -1, -1, 1])
            + yaw * np.array([1, -1, 1, -1]))


def _fly_ours(vehicle, sub):
    plant = Plant(vehicle, FLIGHT_H / sub, wind=lambda t: FLIGHT_WIND)
    x = np.zeros(17)
    x[6], x[13:17] = 1.0, vehicle.hover_rpm
    xs = [x]
    for k in range(int(round(FLIGHT_T / FLIGHT_H))):
        x = plant.advance(k * FLIGHT_H, x, _command(vehicle, k * FLIGHT_H), sub)
        xs.append(x)
    return np.array(xs)


def _fly_rotorpy(name, vehicle, sub):
    from rotorpy.vehicles.multirotor import Multirotor
    mr = Multirotor(rotorpy_params(name), aero=True, integrator_kwargs=_rk45_one_step(FLIGHT_H / sub))
    st = {"x": np.zeros(3), "v": np.zeros(3), "q": np.array([0.0, 0.0, 0.0, 1.0]), "w": np.zeros(3),
          "wind": FLIGHT_WIND.copy(), "rotor_speeds": np.full(4, vehicle.hover_rpm / RAD_S_TO_RPM)}
    ps = [st["x"].copy()]
    for k in range(int(round(FLIGHT_T / FLIGHT_H))):
        u = {"cmd_motor_speeds": _command(vehicle, k * FLIGHT_H) / RAD_S_TO_RPM}
        st = mr.step(st, u, FLIGHT_H)              # sub steps of FLIGHT_H / sub inside
        st["wind"] = FLIGHT_WIND.copy()
        ps.append(st["x"].copy())
    return np.array(ps)


@needs_rotorpy
@pytest.mark.parametrize("name", PRESETS)
def test_open_loop_flight_agrees_with_rotorpy_within_the_integrators_error(name):
    """10 s of the same open-loop commands from the same state: positions agree within the
    sum of the two integrators' errors, each estimated by halving its step (ours RK4 at 1 and
    0.5 ms; RotorPy's RK45 as one step of 10 and of 5 ms). For a convergent
    method the finer run's error is below the coarse-fine difference, so
    |ours_fine - rotorpy_fine| <= |ours_coarse - ours_fine| + |rotorpy_coarse - rotorpy_fine|."""
    vehicle = get_vehicle(name)
    a1, a2 = _fly_ours(vehicle, 10), _fly_ours(vehicle, 20)
    b1, b2 = _fly_rotorpy(name, vehicle, 1), _fly_rotorpy(name, vehicle, 2)
    tilt = np.degrees(np.arccos(np.clip(1 - 2 * (a2[:, 7] ** 2 + a2[:, 8] ** 2), -1, 1)))
    assert tilt.max() < 10.0                      # the flight stays near level
    err = lambda d: np.linalg.norm(d, axis=1)     # noqa: E731
    bound = err(a1[:, :3] - a2[:, :3]) + err(b1 - b2)
    gap = err(a2[:, :3] - b2)
    assert np.all(gap <= bound), f"largest gap {gap.max():.3g} m, bound there {bound[np.argmax(gap - bound)]:.3g} m"
    assert np.max(err(a2[:, :3] - a2[0, :3])) > 1.0   # the flight goes somewhere (the wind carries it)


def test_both_loops_fly_the_aerodynamics_in_a_wind_alike():
    """The compiled loop (winds tabulated at the RK4 stage times) and the Python loop fly the
    same flight of a vehicle with aerodynamics in a gust over a Dryden wind, to the loops'
    agreement bound (tests/test_loop.py LOOP_RTOL); the wind is felt, and the log's true
    acceleration includes the aerodynamic force."""
    from test_loop import _assert_same_log, _both

    from quadmpc import path_reference
    from quadmpc.control.registry import make_controller
    from quadmpc.sim import SimConfig, simulate, start_state
    from quadmpc.wind import DiscreteGust, DrydenWind
    vehicle = get_vehicle("hummingbird")
    ref = path_reference([[0.0, 0.0, 1.0], [1.0, 0.5, 1.0]], speed=0.5)
    wind = DrydenWind((2.0, 1.0, 0.0), seed=3) + DiscreteGust(3.0, (0.0, 1.0, 0.0), start=0.5, length=1.0)

    def run(fast, w=wind):
        return simulate(vehicle, make_controller("proposed", vehicle), ref, start_state(vehicle, ref),
                        SimConfig(t_final=2.0, fast_loop=fast), wind=w)

    fast, slow = _both(run)
    assert fast.status == slow.status == "ok"
    _assert_same_log(fast, slow, vehicle)
    calm = run(True, None)
    assert np.max(np.abs(calm.log.position() - fast.log.position())) > 1e-3
    # the log's wind is the wind at each step; its aerodynamic force that of the logged state in it
    log = fast.log
    np.testing.assert_array_equal(log[["wind_x", "wind_y", "wind_z"]], wind.many(log.t))
    cols = ["x", "y", "z", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "wx", "wy", "wz",
            "motor1_rpm", "motor2_rpm", "motor3_rpm", "motor4_rpm"]
    f = np.array([aero_force_W(x, vehicle, w) for x, w in zip(log[cols], wind.many(log.t))])
    np.testing.assert_allclose(log[["f_aero_x", "f_aero_y", "f_aero_z"]], f, rtol=1e-12, atol=1e-12 * np.abs(f).max())
    assert np.abs(f).max() > 0.05                      # N: the wind is felt
    assert np.all(calm.log[["wind_x", "wind_y", "wind_z"]] == 0)
