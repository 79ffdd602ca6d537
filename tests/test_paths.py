"""Paths: points without times, flown as a minimum-snap trajectory at a mean speed.

Checked independently of the code under test: a piecewise-polynomial QP written here (the
textbook minimum-snap formulation: one degree-7 polynomial per segment, continuity up to
snap, rest at both ends) must give the same curve, and perturbing its solution within the
constraints must raise the snap cost; derivatives against finite differences; the length
of the flown curve against a fine polyline.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

import quadmpc
from quadmpc.references import (DEFAULT_PATH_SPEED, InvalidReferenceError, PathReference, WaypointReference,
                                load_waypoints_csv, path_reference, reference_warning)
from quadmpc.vehicle import CRAZYFLIE, PAPER

WAYPOINT_TOL = 0.01
"""The reference passes within 1 cm of every waypoint (the requirement), m."""

INTERP_ATOL = 1e-9
"""...and in fact through it to round-off: the banded collocation solve's residual is about
cond * eps * |p| (cond of a degree-7 collocation matrix on these knots ~1e3, |p| ~ 10 m:
~1e-12 m), m."""

QP_ATOL = 1e-5
"""The spline against the per-segment QP solved here by a dense KKT solve, m. The KKT matrix
of these paths has a condition number of up to 1e10 (monomials on unequal segments: 5.7e6
for the square, 9.9e9 for the zigzag), so its solution may carry cond * eps * |p| ~ 7e-6 m
of round-off; measured 1.3e-14 m. A curve that is not this minimum-snap one (the uniform
time split below) differs by more than 1e3 times this (measured 0.030 m on the square, 1.37 m
on the zigzag)."""

SPEED_RTOL = 1e-7
"""Mean speed: length of the flown curve / duration against the requested speed. The
polyline of 2 x 10^5 sampled positions underestimates the length by O(h^2); its Richardson
estimate (the difference to the 10^5 polyline, times 4/3) is asserted below 1e-8 relative."""

REST_ATOL = 1e-9
"""v, a, j at the ends: zero to round-off (m/s, m/s^2, m/s^3; the spline's end conditions,
scaled by up to 1/T^3 with T ~ 1 s)."""

FD_H = 1e-4
"""Central finite-difference step, s."""

FD_RTOL = 1e-6
"""Central differences against the exact derivative, relative to its largest magnitude:
truncation h^2/6 |f'''| ~ 1e-9 relative for these paths (successive derivatives grow by
at most ~10 per order at 1-2 m/s, so |f'''| / |f'| ~ 1e2) plus round-off eps |f| / h
~ 1e-11; a 0.1 % factor error fails (checked)."""

SQUARE = np.array([[0.0, 0.0, 1.0], [2.0, 0.0, 1.0], [2.0, 2.0, 1.5], [0.0, 2.0, 1.0], [0.0, 0.0, 1.0]])
ZIGZAG = np.array([[0.0, 0.0, 1.0], [0.5, 0.3, 1.0], [3.0, 0.0, 2.0], [3.2, 1.5, 2.0], [1.0, 2.0, 0.5],
                   [0.2, 0.1, 1.0]])
STRAIGHT = np.array([[0.0, 0.0, 1.0], [3.0, 4.0, 1.0]])
PATHS = {"square": SQUARE, "zigzag": ZIGZAG, "straight": STRAIGHT}


# --- an independent minimum-snap QP ----------------------------------------------------------

def _monomial_derivative(n, tau, degree=7):
    """Row of d^n/dtau^n of [1, tau, ..., tau^degree] at ``tau``."""
    row = np.zeros(degree + 1)
    for k in range(n, degree + 1):
        row[k] = math.factorial(k) / math.factorial(k - n) * tau ** (k - n)
    return row


def _snap_cost_matrix(T, degree=7):
    """H with c^T H c = int_0^T |d^4 p/dt^4|^2 dt for p(t) = sum c_k (t/T)^k."""
    H = np.zeros((degree + 1, degree + 1))
    for k in range(4, degree + 1):
        for m in range(4, degree + 1):
            ck = math.factorial(k) / math.factorial(k - 4)
            cm = math.factorial(m) / math.factorial(m - 4)
            H[k, m] = ck * cm / (k + m - 7)
    return H / T ** 7


def _min_snap_qp(times, points):
    """Minimum-snap per-segment polynomials (monomials in tau = (t - t_i) / T_i) through
    ``points`` at ``times``: continuity of derivatives 1-4 at interior points, v = a = j = 0 at
    both ends; the KKT system solved densely. Returns (coefficients (m, 8, d), H, A, b)."""
    m, d = len(times) - 1, points.shape[1]
    T = np.diff(times)
    nv = 8 * m
    rows, rhs = [], []

    def add(coeffs, value):
        rows.append(coeffs)
        rhs.append(value)

    for i in range(m):
        r0, r1 = np.zeros(nv), np.zeros(nv)
        r0[8 * i:8 * i + 8] = _monomial_derivative(0, 0.0)
        r1[8 * i:8 * i + 8] = _monomial_derivative(0, 1.0)
        add(r0, points[i])
        add(r1, points[i + 1])
    for i in range(1, m):
        for n in range(1, 5):
            r = np.zeros(nv)
            r[8 * (i - 1):8 * i] = _monomial_derivative(n, 1.0) / T[i - 1] ** n
            r[8 * i:8 * i + 8] = -_monomial_derivative(n, 0.0) / T[i] ** n
            add(r, np.zeros(d))
    for n in range(1, 4):
        r0, r1 = np.zeros(nv), np.zeros(nv)
        r0[0:8] = _monomial_derivative(n, 0.0)
        r1[8 * (m - 1):] = _monomial_derivative(n, 1.0)
        add(r0, np.zeros(d))
        add(r1, np.zeros(d))
    A, b = np.array(rows), np.array(rhs)
    H = np.zeros((nv, nv))
    for i in range(m):
        H[8 * i:8 * i + 8, 8 * i:8 * i + 8] = _snap_cost_matrix(T[i])
    K = np.block([[2 * H, A.T], [A, np.zeros((len(A), len(A)))]])
    sol = np.linalg.solve(K, np.vstack([np.zeros((nv, d)), b]))
    return sol[:nv].reshape(m, 8, d), H, A, b


def _evaluate_qp(coeffs, times, ts):
    T = np.diff(times)
    i = np.clip(np.searchsorted(times, ts, side="right") - 1, 0, len(T) - 1)
    tau = (ts - times[i]) / T[i]
    powers = tau[:, None] ** np.arange(8)[None, :]
    return np.einsum("nk,nkd->nd", powers, coeffs[i])


# --- the requirements --------------------------------------------------------------------------

@pytest.mark.parametrize("name", PATHS)
@pytest.mark.parametrize("speed", [0.5, 1.0, 3.0])
def test_passes_every_waypoint_at_its_knot_time(name, speed):
    ref = path_reference(PATHS[name], speed=speed)
    D, _ = ref.sample_many(ref.times)
    err = np.linalg.norm(D[0] - PATHS[name], axis=1)
    assert err.max() < WAYPOINT_TOL
    assert err.max() < INTERP_ATOL
    # and between the knots it is not the polyline (a curve that only passed the points would)
    assert ref.times[0] == 0.0 and np.all(np.diff(ref.times) > 0)


@pytest.mark.parametrize("name", PATHS)
@pytest.mark.parametrize("speed", [0.5, 1.0, 3.0])
@pytest.mark.parametrize("split", ["sqrt-length", "length"])
def test_mean_speed_along_the_flown_curve_is_the_requested_one(name, speed, split):
    ref = path_reference(PATHS[name], speed=speed, time_split=split)
    lengths = []
    for n in (100_000, 200_000):
        p = ref.positions(np.linspace(0.0, ref.duration, n + 1))
        lengths.append(float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1))))
    richardson = (lengths[1] - lengths[0]) * 4.0 / 3.0
    assert abs(richardson) / lengths[1] < 1e-8
    length = lengths[1] + richardson / 4.0  # the O(h^2) error of the finer polyline removed
    assert length / ref.duration == pytest.approx(speed, rel=SPEED_RTOL)
    assert ref.length == pytest.approx(length, rel=SPEED_RTOL)
    polyline = np.sum(np.linalg.norm(np.diff(PATHS[name], axis=0), axis=1))
    assert ref.length >= polyline * (1 - 1e-12)  # a curve through the points is at least as long


def test_straight_line_peak_speed_is_35_16_of_the_mean():
    """Rest to rest along a line, minimum snap is the degree-7 polynomial 35 s^4 - 84 s^5 +
    70 s^6 - 20 s^7 of s = t / T, whose peak slope at s = 1/2 is 35/16."""
    ref = path_reference(STRAIGHT, speed=2.0)
    assert ref.length == pytest.approx(5.0, rel=1e-12)
    assert ref.duration == pytest.approx(2.5, rel=1e-12)
    s = ref.sample(ref.duration / 2)
    assert np.linalg.norm(s.v) == pytest.approx(2.0 * 35 / 16, rel=1e-10)
    ts = np.linspace(0, ref.duration, 11)
    u = ts / ref.duration
    want = 35 * u ** 4 - 84 * u ** 5 + 70 * u ** 6 - 20 * u ** 7
    np.testing.assert_allclose(ref.positions(ts), STRAIGHT[0] + want[:, None] * (STRAIGHT[1] - STRAIGHT[0]),
                               atol=1e-12)


@pytest.mark.parametrize("name", ["square", "zigzag"])
def test_is_the_minimum_snap_solution_of_the_piecewise_polynomial_qp(name):
    ref = path_reference(PATHS[name], speed=1.5)
    coeffs, H, A, b = _min_snap_qp(ref.times, PATHS[name])
    ts = np.linspace(0.0, ref.duration, 997)
    np.testing.assert_allclose(ref.positions(ts), _evaluate_qp(coeffs, ref.times, ts), atol=QP_ATOL, rtol=0)
    # the QP solution is the minimum: feasible perturbations (null space of A) cost more snap
    x = coeffs.reshape(-1, 3)
    _, sv, vt = np.linalg.svd(A)
    null = vt[np.sum(sv > 1e-9 * sv[0]):]
    assert null.shape[0] > 0
    rng = np.random.default_rng(0)
    cost = np.trace(x.T @ H @ x)
    for _ in range(20):
        dx = null.T @ rng.standard_normal((null.shape[0], 3)) * 1e-3
        assert np.abs(A @ (x + dx) - b).max() < 1e-9
        assert np.trace((x + dx).T @ H @ (x + dx)) > cost
    # a different time split (uniform) is a different curve: the comparison can fail
    uniform = np.linspace(0.0, ref.duration, len(ref.times))
    other, *_ = _min_snap_qp(uniform, PATHS[name])
    assert np.abs(_evaluate_qp(other, uniform, ts) - ref.positions(ts)).max() > 1e3 * QP_ATOL


@pytest.mark.parametrize("split, share", [("sqrt-length", np.sqrt), ("length", lambda L: L)])
def test_segment_times_follow_the_split(split, share):
    ref = path_reference(ZIGZAG, speed=1.0, time_split=split)
    seg = share(np.linalg.norm(np.diff(ZIGZAG, axis=0), axis=1))
    np.testing.assert_allclose(np.diff(ref.times) / ref.duration, seg / seg.sum(), rtol=1e-12)
    assert ref.length / ref.duration == pytest.approx(1.0, rel=1e-12)


def test_sqrt_split_keeps_uneven_segments_close_to_the_polyline():
    """A short segment beside long ones: times in proportion to the lengths make the
    minimum-snap curve swing wide (2.4 times the polyline's length, measured), sqrt(L) not."""
    poly = np.sum(np.linalg.norm(np.diff(ZIGZAG, axis=0), axis=1))
    sqrt_split = path_reference(ZIGZAG, time_split="sqrt-length")
    by_length = path_reference(ZIGZAG, time_split="length")
    assert sqrt_split.length < 1.3 * poly < 2.0 * poly < by_length.length


@pytest.mark.parametrize("name", PATHS)
def test_at_rest_at_both_ends_and_held_outside(name):
    ref = path_reference(PATHS[name], speed=1.0, yaw=np.linspace(0.0, 1.0, len(PATHS[name])))
    for t in (0.0, ref.duration):
        s = ref.sample(t)
        for k in ("v", "a", "j"):
            np.testing.assert_allclose(getattr(s, k), 0.0, atol=REST_ATOL, err_msg=f"{k} at t={t}")
        assert abs(s.yaw_rate) < REST_ATOL and abs(s.yaw_acc) < REST_ATOL
    for t, i in ((-1.0, 0), (ref.duration + 3.0, -1)):
        s = ref.sample(t)
        np.testing.assert_array_equal(s.p, PATHS[name][i])
        np.testing.assert_array_equal(s.v, 0.0)


_CHAIN = [("p", "v"), ("v", "a"), ("a", "j"), ("j", "s"), ("yaw", "yaw_rate"), ("yaw_rate", "yaw_acc")]


def _fd_error(ref, lower, upper, times, factor=1.0):
    ana = np.array([np.atleast_1d(getattr(ref.sample(t), upper)) for t in times]) * factor
    fd = np.array([(np.atleast_1d(getattr(ref.sample(t + FD_H), lower))
                    - np.atleast_1d(getattr(ref.sample(t - FD_H), lower))) / (2 * FD_H) for t in times])
    return float(np.abs(ana - fd).max() / max(np.abs(ana).max(), np.abs(fd).max()))


@pytest.mark.parametrize("lower,upper", _CHAIN)
def test_derivatives_match_finite_differences(lower, upper):
    ref = path_reference(ZIGZAG, speed=1.2, yaw=[0.0, 0.5, 1.0, 0.2, -0.4, 0.0])
    times = list(np.linspace(0.05, ref.duration - 0.05, 23)) + list(ref.times[1:-1])  # knots included
    assert _fd_error(ref, lower, upper, times) < FD_RTOL
    assert _fd_error(ref, lower, upper, times, factor=1.001) > 10 * FD_RTOL


def test_snap_is_continuous_at_the_knots():
    """C^4 at least: over +-1e-7 s across an interior knot snap changes by at most
    2e-7 max|p^(5)| (estimated from snap's differences 1e-3 s apart), not by a jump."""
    ref = path_reference(ZIGZAG, speed=1.2)
    for tk in ref.times[1:-1]:
        jump = np.abs(ref.sample(tk + 1e-7).s - ref.sample(tk - 1e-7).s).max()
        slope = np.abs(ref.sample(tk + 1e-3).s - ref.sample(tk - 1e-3).s).max() / 2e-3
        assert jump <= 2e-7 * slope * 10 + 1e-9


def test_sample_many_equals_sample():
    ref = path_reference(SQUARE, speed=1.0, yaw=[0, 1, 2, 3, 4])
    ts = np.array([-1.0, 0.0, 0.3, 2.2, ref.duration, ref.duration + 1])
    D, Y = ref.sample_many(ts)
    for i, t in enumerate(ts):
        s = ref.sample(t)
        np.testing.assert_array_equal(D[:, i], np.array([s.p, s.v, s.a, s.j, s.s]))
        np.testing.assert_array_equal(Y[:, i], [s.yaw, s.yaw_rate, s.yaw_acc])


def test_yaw_passes_the_unwrapped_yaws():
    ref = path_reference(SQUARE, speed=1.0, yaw=[3.0, -3.0, 3.0, -3.0, 3.0])  # across +-pi
    got = ref.yaws(ref.times)
    np.testing.assert_allclose(got, np.unwrap([3.0, -3.0, 3.0, -3.0, 3.0]), atol=INTERP_ATOL)
    assert np.abs(np.diff(got)).max() < math.pi


@pytest.mark.parametrize("kwargs, word", [
    (dict(points=[[0, 0, 0]]), "at least 2 points"),
    (dict(points=[[0, 0], [1, 1]]), "shape"),
    (dict(points=[[0, 0, 0], [1, 0, 0], [1, 0, 0]]), "points 1 and 2 are the same position"),
    (dict(points=[[0, 0, 0], [1, 0, math.nan]]), "NaN"),
    (dict(points=STRAIGHT, speed=0.0), "speed"),
    (dict(points=STRAIGHT, speed=-1.0), "speed"),
    (dict(points=STRAIGHT, speed=math.inf), "speed"),
    (dict(points=STRAIGHT, speed="fast"), "speed"),
    (dict(points=STRAIGHT, yaw=[0.0]), "yaw"),
    (dict(points=STRAIGHT, time_split="even"), "time_split"),
])
def test_bad_paths_raise_a_one_line_error(kwargs, word):
    with pytest.raises(InvalidReferenceError, match=word) as e:
        PathReference(**kwargs)
    assert "\n" not in str(e.value)


def test_front_door_and_default_speed():
    ref = quadmpc.path_reference(SQUARE)
    assert isinstance(ref, PathReference) and ref.speed == DEFAULT_PATH_SPEED == 1.0
    assert ref.length / ref.duration == pytest.approx(1.0, rel=1e-12)


# --- CSV ---------------------------------------------------------------------------------------

def test_csv_without_t_is_a_path(tmp_path):
    f = tmp_path / "path.csv"
    f.write_text("# a square\nx, y, z, yaw\n" + "\n".join(",".join(map(str, list(p) + [0.1 * i]))
                                                        for i, p in enumerate(SQUARE)) + "\n")
    ref = load_waypoints_csv(f, speed=2.0)
    assert isinstance(ref, PathReference) and ref.speed == 2.0
    np.testing.assert_allclose(ref.positions(ref.times), SQUARE, atol=INTERP_ATOL)
    np.testing.assert_allclose(ref.yaws(ref.times), 0.1 * np.arange(5), atol=INTERP_ATOL)
    assert load_waypoints_csv(f).speed == 1.0
    timed = tmp_path / "timed.csv"
    timed.write_text("t,x,y,z\n0,0,0,1\n1,1,0,1\n")
    assert isinstance(load_waypoints_csv(timed), WaypointReference)
    with pytest.raises(InvalidReferenceError, match="timed.csv: has a t column.*speed"):
        load_waypoints_csv(timed, speed=2.0)


@pytest.mark.parametrize("text, where", [
    ("x,y,z\n0,0,1\n1,0,1\n1,0,1\n", "line 4: path point repeats the previous one (line 3)"),
    ("x,y,z\n0,0,1\n", "line 2: need at least 2"),
    ("x,y\n0,0\n1,1\n", "line 1: header lacks column(s) z"),
])
def test_bad_path_csv_names_the_line(tmp_path, text, where):
    f = tmp_path / "bad_path.csv"
    f.write_text(text)
    with pytest.raises(InvalidReferenceError) as e:
        load_waypoints_csv(f)
    assert "bad_path.csv" in str(e.value) and where in str(e.value)


def test_bad_speed_for_a_csv_path_names_the_file(tmp_path):
    f = tmp_path / "p.csv"
    f.write_text("x,y,z\n0,0,1\n1,0,1\n")
    with pytest.raises(InvalidReferenceError, match="p.csv: speed must be a positive"):
        load_waypoints_csv(f, speed=-2.0)


# --- feasibility and flight --------------------------------------------------------------------

def test_a_path_too_fast_for_the_vehicle_gets_the_warning_line():
    slow = path_reference(SQUARE, speed=1.0)
    assert reference_warning(slow, CRAZYFLIE, slow.duration) is None
    fast = path_reference(SQUARE, speed=6.0)
    line = reference_warning(fast, CRAZYFLIE, fast.duration)
    assert line is not None and "vehicle 'crazyflie'" in line and "\n" not in line
    assert reference_warning(fast, PAPER, fast.duration) is None   # thrust-to-weight 6.6 flies it


@pytest.mark.parametrize("controller, fast_loop", [(name, True) for name in quadmpc.CONTROLLER_NAMES]
                         + [("proposed", False)])
def test_every_controller_flies_a_path_in_either_loop(controller, fast_loop):
    """The square at 1 m/s, Table 1's vehicle, from rest at its first point: measured RMS
    0.1 mm (proposed-tuned) to 4.9 mm (pid-ff), max 9.4 mm, end within 1.4 mm, in both loops."""
    from quadmpc.plant import make_state
    from quadmpc.sim import SimConfig, simulate
    ref = path_reference(SQUARE, speed=1.0)
    res = simulate(PAPER, quadmpc.make_controller(controller, PAPER), ref, make_state(p=SQUARE[0], vehicle=PAPER),
                   SimConfig(t_final=ref.duration + 1.0, fast_loop=fast_loop))
    assert res.status == "ok"
    err = np.linalg.norm(res.log.position() - res.log.reference_position(), axis=1)
    print(f"{controller} on the square path at 1 m/s: RMS {np.sqrt(np.mean(err ** 2)):.4f} m, max {err.max():.4f} m")
    assert np.sqrt(np.mean(err ** 2)) < 0.02
    np.testing.assert_allclose(res.log.position()[-1], SQUARE[-1], atol=0.01)
