"""Differential flatness (Sec. 3.3), checked independently of its own formulas.

w^d against vee(R^T dR/dt) from finite differences of R^d(t); dw^d against the finite
difference of w^d; T z_b = m (a + g z_w) (Eq. 5).
"""
import numpy as np
import pytest

from quadmpc.control.flatness import flat_to_attitude
from quadmpc.references import AcrobaticLoopReference, HelixReference, LemniscateReference
from quadmpc.so3 import rot_to_euler_zxy, vee
from quadmpc.vehicle import G, PAPER

RATE_TOL = 1e-4      # rad/s: the desired rate's agreement required of the flatness chain
ACC_TOL = 1e-3       # rad/s^2, relative to max(1, |dw|)
H = 1e-5             # s, central differences
M = PAPER.mass


def _flat(ref, t, y_prev):
    s = ref.sample(t)
    return flat_to_attitude(s.a, s.j, s.s, s.yaw, s.yaw_rate, s.yaw_acc, M, y_prev=y_prev), s


CASES = {
    "loop": (AcrobaticLoopReference(), np.arange(0.2, 7.8, 0.01)),
    "lemniscate": (LemniscateReference(), np.arange(0.0, 12.0, 0.02)),
    "helix": (HelixReference(), np.arange(0.0, 10.0, 0.02)),
}


@pytest.mark.parametrize("case", list(CASES))
def test_rates_match_finite_differences_of_the_attitude(case):
    ref, ts = CASES[case]
    y_prev, worst_w, worst_dw, worst_f = None, 0.0, 0.0, 0.0
    for t in ts:
        f, s = _flat(ref, t, y_prev)
        y_prev = f.R[:, 1]
        fp, _ = _flat(ref, t + H, y_prev)
        fm, _ = _flat(ref, t - H, y_prev)
        w_fd = vee(f.R.T @ (fp.R - fm.R) / (2 * H))
        dw_fd = (fp.w - fm.w) / (2 * H)
        worst_w = max(worst_w, np.max(np.abs(w_fd - f.w)))
        worst_dw = max(worst_dw, np.max(np.abs(dw_fd - f.dw)) / max(1.0, np.max(np.abs(f.dw))))
        worst_f = max(worst_f, np.max(np.abs(f.thrust * f.R[:, 2] - M * (s.a + [0, 0, G]))))
        np.testing.assert_allclose(f.R.T @ f.R, np.eye(3), atol=1e-12)
    assert worst_w < RATE_TOL, worst_w
    assert worst_dw < ACC_TOL, worst_dw
    assert worst_f < 1e-10, worst_f


def test_loop_is_continuous_through_a_full_pitch_turn():
    """Through Eq. (47) the desired pitch turns through 2 pi with no jump of R^d and
    finite rates, though Eq. (35) and Eqs. (38)/(42) are singular on the way."""
    ref = AcrobaticLoopReference()
    y_prev, prev_R, pitches = None, None, []
    for t in np.arange(0.0, 8.0, 0.001):
        f, _ = _flat(ref, t, y_prev)
        y_prev = f.R[:, 1]
        assert np.all(np.isfinite(f.w)) and np.all(np.isfinite(f.dw))
        if prev_R is not None:
            assert np.linalg.norm(f.R - prev_R) < 0.05  # no flips: 1 ms at < 10 rad/s
        prev_R = f.R
        pitches.append(rot_to_euler_zxy(f.R)[1])
    unwrapped = np.unwrap(pitches)
    assert unwrapped[-1] - unwrapped[0] < -2 * np.pi or unwrapped[-1] - unwrapped[0] > 2 * np.pi


def test_eq35_as_printed_would_flip_mid_loop():
    """Eq. (35) computed literally flips y_b where z_b crosses x_c: the continuity test
    above has teeth."""
    ref = AcrobaticLoopReference()
    ys = []
    for t in np.arange(0.3, 1.2, 0.001):
        c = ref.sample(t).a + [0, 0, G]
        n = np.cross(c / np.linalg.norm(c), [1.0, 0.0, 0.0])
        ys.append(n / np.linalg.norm(n))
    assert min(a @ b for a, b in zip(ys, ys[1:])) < 0


def test_hover_and_pure_yaw_closed_form():
    f = flat_to_attitude(np.zeros(3), np.zeros(3), np.zeros(3), 0.7, 0.3, 0.1, M)
    assert abs(f.thrust - M * G) < 1e-12
    np.testing.assert_allclose(f.w, [0, 0, 0.3], atol=1e-14)
    np.testing.assert_allclose(f.dw, [0, 0, 0.1], atol=1e-14)
    np.testing.assert_allclose(rot_to_euler_zxy(f.R), [0, 0, 0.7], atol=1e-14)


# Heading transport through acrobatic flight -----------------------------------------------
from quadmpc.control.flatness import flat_to_attitude_transported  # noqa: E402


def _transported_along(ref, ts, perturb=None):
    y_prev, out = None, []
    for t in ts:
        s = ref.sample(t)
        a, j, sn = s.a, s.j, s.s
        if perturb is not None:
            a, j, sn = a + perturb(t, 0), j + perturb(t, 1), sn + perturb(t, 2)
        if y_prev is None:
            f = flat_to_attitude(a, j, sn, s.yaw, s.yaw_rate, s.yaw_acc, M)
        else:
            f = flat_to_attitude_transported(a, j, sn, M, y_prev)
        y_prev = f.R[:, 1]
        out.append((f, a))
    return out


def _bump(t, k):
    """An out-of-plane acceleration 0.3 sin(3 t) m/s^2 and its first two derivatives."""
    return np.array([0.0, 0.3 * [np.sin(3 * t), 3 * np.cos(3 * t), -9 * np.sin(3 * t)][k], 0.0])


def test_transported_heading_equals_eq35_on_the_planar_loop():
    ref = AcrobaticLoopReference()
    ts = np.arange(0.2, 7.8, 0.01)
    y_prev = None
    for t, (f, _) in zip(ts, _transported_along(ref, ts)):
        s = ref.sample(t)
        g = flat_to_attitude(s.a, s.j, s.s, s.yaw, s.yaw_rate, s.yaw_acc, M, y_prev=y_prev)
        y_prev = g.R[:, 1]
        np.testing.assert_allclose(f.R, g.R, atol=1e-9)
        np.testing.assert_allclose(f.w[:2], g.w[:2], atol=1e-7)


def test_transported_rates_match_finite_differences_off_the_plane():
    """With an out-of-plane component the yaw constraint spikes at pitch 90 degrees; the
    transported frame stays smooth, its w^d matches vee(R^T dR/dt), w_z^d = 0."""
    ref = AcrobaticLoopReference()
    h = 1e-4
    ts = np.arange(0.3, 7.7, h)
    states = _transported_along(ref, ts, _bump)
    worst_w, worst_f = 0.0, 0.0
    for k in range(1, len(states) - 1, 50):
        f, a = states[k]
        w_fd = vee(f.R.T @ (states[k + 1][0].R - states[k - 1][0].R) / (2 * h))
        worst_w = max(worst_w, np.max(np.abs(w_fd - f.w)))
        worst_f = max(worst_f, np.max(np.abs(f.thrust * f.R[:, 2] - M * (a + [0, 0, G]))))
        assert f.w[2] == 0.0 and f.dw[2] == 0.0
    assert worst_w < 1e-3, worst_w        # the discrete transport is first order in the step
    assert worst_f < 1e-10, worst_f
    # the yaw constraint on the same input: w_z spikes where cos(theta) -> 0
    y_prev, peak = None, 0.0
    for t in ts[::10]:
        s = ref.sample(t)
        g = flat_to_attitude(s.a + _bump(t, 0), s.j + _bump(t, 1), s.s + _bump(t, 2), s.yaw, s.yaw_rate,
                             s.yaw_acc, M, y_prev=y_prev)
        y_prev = g.R[:, 1]
        peak = max(peak, abs(g.w[2]))
    assert peak > 10.0 * max(abs(st[0].w[2]) for st in states[::10]) + 1.0
