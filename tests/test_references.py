"""Tests of quadmpc.references: Eqs. (44)-(47), the helix and CSV waypoints."""
from __future__ import annotations

import math

import numpy as np
import pytest

from quadmpc.references import (TabulatedReference, 
    AcrobaticLoopReference, AggressiveReference, AttitudeReference, HelixReference,
    LemniscateReference, InvalidReferenceError, ReferenceSample, WaypointReference,
    load_waypoints_csv,
)
from quadmpc.references.jets import _Jet, _sin
from quadmpc.so3 import euler_zxy_to_rot, vee

FD_H = 1e-4
"""Central finite-difference step (s)."""

FD_RTOL = 1e-6
"""Central-difference check, relative to the largest magnitude of the derivative over the
test times. Truncation error is h^2/6 |f'''| ~ 1e-8 relative (the highest ratio of
successive derivatives, the loop's ~5 rad/s, squared, times h^2/6), round-off is
eps |f| / h ~ 1e-11: 1e-6 has margin, yet a 0.1 % factor error fails (checked below)."""

ATT_RATE_ATOL = 1e-6
"""vee(R^T dR/dt) by central differences against Eq. (7) (rad/s); FD error ~ 1e-8."""

ENERGY_RTOL = 0.04
"""Eq. (47) energy relation, relative to the total v_min^2/2 + 2 g R + g (67 J/kg).
The printed recursion is explicit Euler, so the waypoints lie on the solution of the
modified equation d(beta)/dt = w + (dt/2)(g/R) sin(beta) + O(dt^2), not of
d(beta)/dt = w; the spline's speed is therefore off by R (dt/2)(g/R) sin(beta) and
v^2/2 by up to R w_max g dt/2 = 2 * 5.35 * 9.81 * 0.025 = 2.6 J/kg, i.e. 3.9 %
(observed 3.4 %). A wrong recursion (e.g. g R for 2 g R) is off by ~30 %."""

LOOP_START_SPEED_RTOL = 0.01
"""Spline speed at t = 0 against sqrt(v_min^2 + 4 g R): at beta = 0 the Euler offset
(dt/2)(g/R) sin(beta) vanishes, only the spline's end condition is left (~0.1 %)."""

INTERP_ATOL = 1e-9
"""An interpolating spline passes through its waypoints (m, rad)."""

G = 9.81


# ----------------------------------------------------------------------------------
# helpers and the references under test
# ----------------------------------------------------------------------------------

def _smooth_csv(tmp_path, name="smooth.csv"):
    """A smooth yawing curve sampled at 0.1 s, columns in a non-default order."""
    t = np.round(np.arange(0.0, 5.0 + 1e-9, 0.1), 10)
    p = np.stack([np.sin(t), np.cos(0.7 * t), 1.0 + 0.1 * t + 0.2 * np.sin(0.5 * t)], -1)
    yaw = 0.3 * np.sin(t)
    lines = ["# a comment line", " yaw , z, t, x , y"]
    lines += [f"{yw:.17g}, {pp[2]:.17g}, {tt:.17g}, {pp[0]:.17g}, {pp[1]:.17g}"
              for tt, pp, yw in zip(t, p, yaw)]
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n\n")
    return path, t, p, yaw


def _make(name, tmp_path):
    if name == "aggressive":
        return AggressiveReference()
    if name == "lemniscate":
        return LemniscateReference()
    if name == "helix":
        return HelixReference()
    if name == "loop":
        return AcrobaticLoopReference()
    if name == "csv":
        return load_waypoints_csv(_smooth_csv(tmp_path)[0])
    raise AssertionError(name)


REFERENCES = ["aggressive", "lemniscate", "helix", "loop", "csv"]

# Inside the waypoint span of the interpolated ones (so t +- h is inside too);
# 2.5 and 4.0 are waypoint times (spline knots).
TEST_TIMES = [0.013, 0.37, 1.234, 2.5, 3.71, 4.0, 4.77]

_DERIV_CHAIN = [("p", "v"), ("v", "a"), ("a", "j"), ("j", "s"),
                ("yaw", "yaw_rate"), ("yaw_rate", "yaw_acc")]


def _fd_rel_errors(ref, lower, upper, times, h=FD_H, scale_upper=1.0):
    """Max |analytic - FD| / max|analytic| over ``times`` for d(lower)/dt = upper."""
    ana = np.array([np.atleast_1d(getattr(ref.sample(t), upper)) for t in times]) * scale_upper
    fd = np.array([(np.atleast_1d(getattr(ref.sample(t + h), lower))
                    - np.atleast_1d(getattr(ref.sample(t - h), lower))) / (2.0 * h)
                   for t in times])
    scale = max(np.abs(ana).max(), np.abs(fd).max())
    if scale < 1e-12:  # identically zero (yaw of most references)
        return float(np.abs(ana - fd).max())
    return float(np.abs(ana - fd).max() / scale)


# ----------------------------------------------------------------------------------
# analytic / spline derivatives against finite differences
# ----------------------------------------------------------------------------------

@pytest.mark.parametrize("name", REFERENCES)
@pytest.mark.parametrize("lower,upper", _DERIV_CHAIN)
def test_derivatives_match_finite_differences(name, lower, upper, tmp_path):
    ref = _make(name, tmp_path)
    assert _fd_rel_errors(ref, lower, upper, TEST_TIMES) < FD_RTOL


@pytest.mark.parametrize("lower,upper", _DERIV_CHAIN[:4])
@pytest.mark.parametrize("factor", [-1.0, 1.001])
def test_fd_check_catches_wrong_sign_or_factor(lower, upper, factor):
    ref = AggressiveReference()
    assert _fd_rel_errors(ref, lower, upper, TEST_TIMES, scale_upper=factor) > 10 * FD_RTOL


def test_helix_yaw_derivatives_are_nonzero():
    s = HelixReference(yaw_rate=0.5).sample(2.0)
    assert s.yaw == pytest.approx(1.0) and s.yaw_rate == pytest.approx(0.5)
    assert s.yaw_acc == 0.0


# ----------------------------------------------------------------------------------
# closed forms
# ----------------------------------------------------------------------------------

def test_eq45_eq46_initial_points():
    np.testing.assert_allclose(AggressiveReference().sample(0.0).p, [3.0, 0.0, 2.0], atol=1e-15)
    np.testing.assert_allclose(LemniscateReference().sample(0.0).p, [0.0, 4.0, 1.0], atol=1e-15)


def test_closed_forms_match_the_printed_formulas_beyond_the_ends():
    for t in (-1.3, 0.7, 27.0):
        w = 2 * np.pi / 5
        np.testing.assert_allclose(AggressiveReference().sample(t).p,
                                   [3 * np.cos(w * t), 2 * np.sin(w * t), 4 - 2 * np.cos(w * t)],
                                   atol=1e-14)
        wl = np.pi / 3
        den = np.sin(wl * t) ** 2 + 1
        np.testing.assert_allclose(LemniscateReference().sample(t).p,
                                   [-4 * np.cos(wl * t) * np.sin(wl * t) / den,
                                    4 * np.cos(wl * t) / den, 1.0], atol=1e-14)
        h = HelixReference().sample(t)
        np.testing.assert_allclose(h.p, [2 * np.cos(t), 2 * np.sin(t), 1 + 0.5 * t], atol=1e-14)
        assert h.yaw == pytest.approx(0.5 * t, abs=1e-15)


def test_aggressive_hand_derived_snap():
    # s = w^4 * p_oscillating for Eq. (45): x'''' = 3 w^4 cos(w t), z'''' = -2 w^4 cos(w t)
    w, t = 2 * np.pi / 5, 1.1
    s = AggressiveReference().sample(t).s
    np.testing.assert_allclose(s, w ** 4 * np.array([3 * np.cos(w * t), 2 * np.sin(w * t),
                                                     -2 * np.cos(w * t)]), rtol=1e-13)


def test_durations():
    assert AggressiveReference().duration == 20.0
    assert LemniscateReference().duration == 12.0
    assert HelixReference().duration == 10.0
    assert AcrobaticLoopReference().duration == 8.0
    assert AttitudeReference().duration == 10.0


def test_jet_sqrt_and_division_derivatives():
    # d^k/dt^k sqrt(t) at t = 4, and of 1/(1 + t) at t = 1
    t = _Jet.variable(4.0, 4)
    np.testing.assert_allclose(t.sqrt().derivatives(),
                               [2.0, 1 / 4, -1 / 32, 3 / 256, -15 / 2048], rtol=1e-14)
    t = _Jet.variable(1.0, 4)
    np.testing.assert_allclose((1.0 / (1.0 + t)).derivatives(),
                               [(-1) ** k * math.factorial(k) / 2 ** (k + 1) for k in range(5)],
                               rtol=1e-14)


# ----------------------------------------------------------------------------------
# vectorised evaluation
# ----------------------------------------------------------------------------------

@pytest.mark.parametrize("name", REFERENCES)
def test_positions_and_yaws_equal_stacked_samples(name, tmp_path):
    ref = _make(name, tmp_path)
    ts = np.linspace(-1.0, ref.duration + 1.0, 41)
    samples = [ref.sample(t) for t in ts]
    pos = ref.positions(ts)
    assert pos.shape == (ts.size, 3)
    np.testing.assert_allclose(pos, np.stack([s.p for s in samples]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(ref.yaws(ts), [s.yaw for s in samples], rtol=0, atol=1e-12)
    assert all(isinstance(s, ReferenceSample) for s in samples)


# ----------------------------------------------------------------------------------
# Eq. (47): the acrobatic loop
# ----------------------------------------------------------------------------------

def _w(beta, v_min=6.0, R=2.0, g=G):
    return np.sqrt(v_min ** 2 + 2 * g * R * (1 + np.cos(beta))) / R


def test_loop_recursion_is_the_printed_explicit_euler():
    ref = AcrobaticLoopReference()
    assert ref.betas[0] == 0.0
    assert ref.betas[1] == pytest.approx(_w(0.0) * 0.05, rel=1e-15, abs=0)
    np.testing.assert_allclose(np.diff(ref.betas), _w(ref.betas[:-1]) * 0.05, rtol=1e-13)
    assert ref.times.size == 261 and ref.times[-1] == pytest.approx(13.0)   # 8 s + 5 s preview
    p = np.stack([2 * np.sin(ref.betas), 0 * ref.betas, 2 * (1 - np.cos(ref.betas)) + 1], -1)
    np.testing.assert_allclose(ref.waypoints, p, atol=1e-15)
    np.testing.assert_allclose(ref.positions(ref.times), p, atol=INTERP_ATOL)
    assert ref.betas[160] > 2 * np.pi * 4  # the loop keeps repeating until 8 s


def test_loop_goes_on_past_the_flight_for_the_mpc_preview():
    """The MPC previews N Ts = 2.5 s: past 8 s it must see the recursion go on, not a stop."""
    ref = AcrobaticLoopReference()
    longer = AcrobaticLoopReference(duration=13.0, preview=0.0)
    np.testing.assert_array_equal(ref.waypoints, longer.waypoints)
    ts = np.arange(8.0, 10.5, 0.05)
    speed = np.linalg.norm([ref.sample(t).v for t in ts], axis=1)
    assert speed.min() > 5.9   # at least v_min all along the preview
    stopped = AcrobaticLoopReference(preview=0.0)
    assert np.linalg.norm(stopped.sample(8.5).v) == 0.0   # the reading this replaces
    with pytest.raises(ValueError, match="preview"):
        AcrobaticLoopReference(preview=-1.0)


def test_loop_energy_relation():
    ref = AcrobaticLoopReference()
    e0 = 6.0 ** 2 / 2 + 2 * G * 2.0 + G * 1.0  # z carries the +1 m offset
    ts = ref.times[(ref.times >= 0.5) & (ref.times <= 7.5)]
    e = np.array([0.5 * s.v @ s.v + G * s.p[2] for s in map(ref.sample, ts)])
    assert np.abs(e / e0 - 1).max() < ENERGY_RTOL
    np.testing.assert_allclose([ref.sample(t).v[1] for t in ts], 0.0, atol=1e-12)


def test_loop_start_step_and_holds():
    ref = AcrobaticLoopReference()
    s0 = ref.sample(0.0)
    np.testing.assert_allclose(s0.p, [0.0, 0.0, 1.0], atol=1e-15)
    speed0 = math.sqrt(6.0 ** 2 + 4 * G * 2.0)
    assert np.linalg.norm(s0.v) == pytest.approx(speed0, rel=LOOP_START_SPEED_RTOL)
    before = ref.sample(-0.2)
    np.testing.assert_allclose(before.p, [0.0, 0.0, 1.0], atol=1e-15)
    for d in (before.v, before.a, before.j, before.s):
        np.testing.assert_array_equal(d, 0.0)
    after = ref.sample(14.0)   # past the preview
    np.testing.assert_allclose(after.p, ref.waypoints[-1], atol=1e-15)
    np.testing.assert_array_equal(after.v, 0.0)


def test_loop_rejects_too_slow_top_speed():
    with pytest.raises(ValueError, match="v_min"):
        AcrobaticLoopReference(R=2.0, v_min=4.0)
    AcrobaticLoopReference(R=2.0, v_min=math.sqrt(G * 2.0) + 1e-12)


# ----------------------------------------------------------------------------------
# Eq. (44): the attitude reference
# ----------------------------------------------------------------------------------

ATT_TIMES = [0.0, 0.21, 0.5, 1.37, 2.9]


def test_attitude_euler_and_rotation():
    ref = AttitudeReference()
    for t in ATT_TIMES:
        s = ref.sample(t)
        phi, theta = np.pi / 9 * np.sin(np.pi * t), np.pi / 9 * np.cos(np.pi * t)
        np.testing.assert_allclose(s.euler, [phi, theta, 0.0], atol=1e-15)
        np.testing.assert_allclose(s.R, euler_zxy_to_rot(phi, theta, 0.0), atol=1e-15)


class _YawingAttitude(AttitudeReference):
    """Eq. (44) plus psi = 0.8 sin(1.3 t): exercises Eq. (7)'s third column, which
    multiplies psi_dot and so is invisible with the paper's psi = 0."""

    def _euler(self, t):
        phi, theta, _ = super()._euler(t)
        return phi, theta, 0.8 * _sin(1.3 * t)


def _att_rotation(ref_cls):
    def R(t):  # independent of Eq. (7): the Euler angles into Rz Rx Ry
        psi = 0.8 * np.sin(1.3 * t) if ref_cls is _YawingAttitude else 0.0
        return euler_zxy_to_rot(np.pi / 9 * np.sin(np.pi * t), np.pi / 9 * np.cos(np.pi * t), psi)
    return R


@pytest.mark.parametrize("ref_cls", [AttitudeReference, _YawingAttitude])
def test_attitude_body_rate_matches_rotation_finite_difference(ref_cls):
    ref = ref_cls()
    R = _att_rotation(ref_cls)
    for t in ATT_TIMES:
        np.testing.assert_allclose(ref.sample(t).R, R(t), atol=1e-15)
        dR = (R(t + FD_H) - R(t - FD_H)) / (2 * FD_H)
        np.testing.assert_allclose(ref.sample(t).w_B, vee(R(t).T @ dR), rtol=0, atol=ATT_RATE_ATOL)


@pytest.mark.parametrize("ref_cls", [AttitudeReference, _YawingAttitude])
def test_attitude_angular_acceleration_matches_finite_difference(ref_cls):
    ref = ref_cls()
    ana = np.array([ref.sample(t).dw_B for t in ATT_TIMES])
    fd = np.array([(ref.sample(t + FD_H).w_B - ref.sample(t - FD_H).w_B) / (2 * FD_H)
                   for t in ATT_TIMES])
    assert np.abs(ana - fd).max() / np.abs(ana).max() < FD_RTOL
    # a wrong factor would be caught
    assert np.abs(1.001 * ana - fd).max() / np.abs(ana).max() > 10 * FD_RTOL


# ----------------------------------------------------------------------------------
# waypoints and the CSV loader
# ----------------------------------------------------------------------------------

def test_csv_round_trip(tmp_path):
    path, t, p, yaw = _smooth_csv(tmp_path)
    ref = load_waypoints_csv(path)
    np.testing.assert_allclose(ref.times, t, rtol=0, atol=0)
    np.testing.assert_allclose(ref.positions(t), p, rtol=0, atol=INTERP_ATOL)
    np.testing.assert_allclose(ref.yaws(t), yaw, rtol=0, atol=INTERP_ATOL)
    assert ref.duration == pytest.approx(5.0) and ref.degree == 7 and ref.yaw_degree == 5


def test_csv_without_yaw_column_means_zero_yaw(tmp_path):
    path = tmp_path / "noyaw.csv"
    path.write_text("t,x,y,z\n0,0,0,1\n1,1,0,1\n2,2,0,1\n")
    ref = load_waypoints_csv(path)
    np.testing.assert_array_equal(ref.yaws([0.5, 1.5]), 0.0)
    np.testing.assert_allclose(ref.sample(1.0).p, [1.0, 0.0, 1.0], atol=1e-14)
    assert ref.degree == 2


BAD_CSV = [
    ("empty", "", 1),
    ("blank_only", "\n  \n", 1),
    ("missing_column", "t,x,y\n0,0,0\n1,1,1\n", 1),
    ("unknown_column", "t,x,y,z,speed\n0,0,0,0,0\n1,1,1,1,1\n", 1),
    ("repeated_column", "t,x,y,z,x\n0,0,0,0,0\n1,1,1,1,1\n", 1),
    ("too_few_fields", "t,x,y,z\n0,0,0,0\n1,0,0\n2,0,0,0\n", 3),
    ("too_many_fields", "t,x,y,z\n0,0,0,0\n1,0,0,0\n2,0,0,0,9\n", 4),
    ("non_numeric", "t,x,y,z\n0,0,0,0\n1,0,abc,0\n", 3),
    ("empty_field", "t,x,y,z,yaw\n0,0,0,0,0\n1,0,0,0,\n", 3),
    ("nan", "t,x,y,z\n0,0,0,0\n1,nan,0,0\n", 3),
    ("inf", "t,x,y,z\n0,0,0,0\n1,0,0,-inf\n", 3),
    ("no_rows", "t,x,y,z\n", 1),
    ("one_row", "t,x,y,z\n0,0,0,0\n", 2),
    ("repeated_time", "t,x,y,z\n0,0,0,0\n1,0,0,0\n1,0,0,1\n", 4),
    ("decreasing_time", "t,x,y,z\n0,0,0,0\n2,0,0,0\n\n1,0,0,1\n", 5),
    ("not_utf8", b"t,x,y,z\n0,0,0,0\n1,\xff,0,0\n", 3),
]


@pytest.mark.parametrize("case,content,line", BAD_CSV, ids=[c[0] for c in BAD_CSV])
def test_bad_csv_raises_reference_error_naming_file_and_line(tmp_path, case, content, line):
    path = tmp_path / f"bad_{case}.csv"
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    with pytest.raises(InvalidReferenceError) as info:
        load_waypoints_csv(path)
    msg = str(info.value)
    assert path.name in msg and f"line {line}:" in msg
    assert "\n" not in msg


def test_missing_csv_file(tmp_path):
    path = tmp_path / "nowhere.csv"
    with pytest.raises(InvalidReferenceError, match="nowhere.csv"):
        load_waypoints_csv(path)


def test_waypoint_degrees_and_holds():
    one = WaypointReference([1.0], [[1.0, 2.0, 3.0]], [0.4])
    for t in (0.0, 1.0, 5.0):
        s = one.sample(t)
        np.testing.assert_array_equal(s.p, [1.0, 2.0, 3.0])
        np.testing.assert_array_equal(s.v, 0.0)
        assert s.yaw == 0.4
    np.testing.assert_array_equal(one.positions([0.0, 2.0]), [[1.0, 2.0, 3.0]] * 2)

    two = WaypointReference([0.0, 2.0], [[0, 0, 1], [2, 4, 1]])
    s = two.sample(1.0)
    np.testing.assert_allclose(s.p, [1, 2, 1], atol=1e-14)
    np.testing.assert_allclose(s.v, [1, 2, 0], atol=1e-14)
    np.testing.assert_array_equal(s.a, 0.0)
    assert two.degree == 1
    np.testing.assert_array_equal(two.sample(3.0).v, 0.0)

    t = np.arange(10.0)
    many = WaypointReference(t, np.stack([t ** 3, t, t], -1))
    assert many.degree == 7
    np.testing.assert_allclose(many.sample(4.5).j, [6.0, 0.0, 0.0], atol=1e-9)  # cubic kept


def test_waypoint_yaw_is_unwrapped():
    ref = WaypointReference([0.0, 1.0], [[0, 0, 1], [1, 0, 1]], [3.0, -3.0])
    assert abs(ref.sample(0.5).yaw_rate) == pytest.approx(2 * np.pi - 6.0)


@pytest.mark.parametrize("kwargs", [
    dict(t=[0.0, 1.0, 1.0], p=np.zeros((3, 3))),
    dict(t=[0.0, 1.0], p=np.zeros((3, 3))),
    dict(t=[0.0, 1.0], p=[[0, 0, 0], [np.nan, 0, 0]]),
    dict(t=[0.0, 1.0], p=np.zeros((2, 3)), yaw=[0.0]),
])
def test_waypoint_reference_rejects_bad_arrays(kwargs):
    with pytest.raises(InvalidReferenceError):
        WaypointReference(**kwargs)


@pytest.mark.parametrize("make", [AggressiveReference, LemniscateReference, HelixReference,
                                  AcrobaticLoopReference])
def test_sample_many_equals_sample_and_the_table_serves_it(make):
    ref = make()
    ts = np.array([-0.5, 0.0, 0.013, 1.0, 3.3, 7.9, 8.0, 30.0])
    D, Y = ref.sample_many(ts)
    for k, t in enumerate(ts):
        s = ref.sample(t)
        for i, name in enumerate(("p", "v", "a", "j", "s")):
            np.testing.assert_allclose(D[i, k], getattr(s, name), rtol=1e-12, atol=1e-12, err_msg=name)
        np.testing.assert_allclose(Y[:, k], [s.yaw, s.yaw_rate, s.yaw_acc], rtol=1e-12, atol=1e-12)
    table = TabulatedReference(ref, 0.0, 0.005, 1000)
    for t in (0.0, 0.005 * 417, 2.5, 0.0031, 6.0):   # grid and off-grid times
        a, b = table.sample(t), ref.sample(t)
        np.testing.assert_allclose(np.concatenate([a.p, a.v, a.a, a.j, a.s, [a.yaw, a.yaw_rate, a.yaw_acc]]),
                                   np.concatenate([b.p, b.v, b.a, b.j, b.s, [b.yaw, b.yaw_rate, b.yaw_acc]]),
                                   rtol=1e-12, atol=1e-12)
