"""SO(3) helpers: closed-form cases and round trips."""
import numpy as np
import pytest

from quadmpc.so3 import (euler_zxy_to_rot, exp_so3, hat, log_so3, quat_to_rot, rot_to_euler_zxy,
                         rot_to_quat, rotation_angle, vee, project_to_so3)

RNG = np.random.default_rng(7)


def test_hat_is_cross_product():
    a, b = RNG.normal(size=3), RNG.normal(size=3)
    np.testing.assert_allclose(hat(a) @ b, np.cross(a, b), atol=1e-15)
    np.testing.assert_allclose(vee(hat(a)), a)


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-5, 0.3, 2.0, np.pi - 1e-2, np.pi - 1e-6, np.pi])
def test_log_inverts_exp_including_near_zero_and_pi(angle):
    axis = RNG.normal(size=3)
    axis /= np.linalg.norm(axis)
    phi = angle * axis
    R = exp_so3(phi)
    got = log_so3(R)
    assert abs(np.linalg.norm(got) - angle) < 1e-7
    if angle < np.pi - 1e-3:
        np.testing.assert_allclose(got, phi, atol=1e-7)
    np.testing.assert_allclose(exp_so3(got), R, atol=1e-7)


def test_rotation_angle_clips():
    assert rotation_angle(np.eye(3) * (1 + 1e-15)) == 0.0


def test_quaternion_round_trip():
    for _ in range(50):
        q = RNG.normal(size=4)
        q /= np.linalg.norm(q)
        R = quat_to_rot(q)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)
        q2 = rot_to_quat(R)
        assert min(np.linalg.norm(q - q2), np.linalg.norm(q + q2)) < 1e-12


def test_euler_zxy_matches_eq7_kinematics():
    """Eq. (7): w_B = M(phi, theta) [phi', theta', psi'], checked against vee(R^T R')."""
    f = lambda t: (0.3 * np.sin(t), 0.5 * np.cos(2 * t), 0.7 * t)
    t, h = 0.4, 1e-6
    phi, th, psi = f(t)
    d = (np.array(f(t + h)) - np.array(f(t - h))) / (2 * h)
    M = np.array([[np.cos(th), 0, -np.cos(phi) * np.sin(th)], [0, 1, np.sin(phi)],
                  [np.sin(th), 0, np.cos(phi) * np.cos(th)]])
    R = euler_zxy_to_rot(*f(t))
    Rd = (euler_zxy_to_rot(*f(t + h)) - euler_zxy_to_rot(*f(t - h))) / (2 * h)
    np.testing.assert_allclose(vee(R.T @ Rd), M @ d, atol=1e-8)


def test_euler_round_trip():
    for _ in range(50):
        ang = (RNG.uniform(-1.5, 1.5), RNG.uniform(-3.1, 3.1), RNG.uniform(-3.1, 3.1))
        np.testing.assert_allclose(rot_to_euler_zxy(euler_zxy_to_rot(*ang)), ang, atol=1e-10)


def test_projection_returns_rotation():
    M = exp_so3([0.1, 0.2, 0.3]) + 1e-3 * RNG.normal(size=(3, 3))
    R = project_to_so3(M)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)
    assert np.linalg.det(R) > 0


@pytest.mark.parametrize("gap", [9e-4, 5e-4, 1e-4, 1e-5])
def test_log_is_exact_inside_the_near_pi_branch(gap):
    """Inside the near-pi switch (pi - theta < 1e-3) the rotation vector itself, not only
    exp of it, must come back: (R + I)/2 was off by up to 2e-3 rad there."""
    for _ in range(20):
        axis = RNG.normal(size=3)
        axis /= np.linalg.norm(axis)
        phi = (np.pi - gap) * axis
        np.testing.assert_allclose(log_so3(exp_so3(phi)), phi, atol=1e-8)


def test_compiled_forms_equal_the_numpy_forms():
    """The scalar (numba) SO(3) helpers against the numpy functions above them: the same
    formulas, element by element, so within a few ulp of the entries' scale (no cancellation
    is amplified: the inputs are unit quaternions and rotation vectors of moderate angle)."""
    from quadmpc.so3 import (angle_log_nb, euler_zxy_nb, exp_so3_nb, quat_to_rot_nb, rot_to_quat_nb,
                             rotation_error_nb)
    rng = np.random.default_rng(11)
    tol = 64 * np.finfo(float).eps
    out = np.empty((3, 3))
    e3 = np.empty(3)
    q4 = np.empty(4)
    for _ in range(200):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        quat_to_rot_nb(*q, out)
        np.testing.assert_allclose(out, quat_to_rot(q), rtol=0, atol=tol)
        phi = rng.normal(size=3) * rng.choice([1e-7, 1e-3, 1.0, 3.0])
        exp_so3_nb(*phi, out)
        np.testing.assert_allclose(out, exp_so3(phi), rtol=0, atol=tol)
        R = exp_so3(rng.normal(size=3))
        euler_zxy_nb(R, e3, 0)
        np.testing.assert_allclose(e3, rot_to_euler_zxy(R), rtol=0, atol=tol)
        rot_to_quat_nb(R, q4, 0)
        np.testing.assert_allclose(q4, rot_to_quat(R), rtol=0, atol=tol)
        R_d = exp_so3(rng.normal(size=3))
        e = rotation_error_nb(R, tuple(R_d[:, 0]), tuple(R_d[:, 1]), tuple(R_d[:, 2]))
        R_e = R.T @ R_d
        np.testing.assert_allclose(np.reshape(e, (3, 3)), R_e, rtol=0, atol=tol)
        theta, lg = angle_log_nb(tuple(R_e.ravel()))
        # arccos's slope 1 / sin(theta) on a trace rounded to ~12 U (tests/test_kernels.py derives it)
        u = np.finfo(float).eps / 2
        th = rotation_angle(R_e)
        d_th = min(32 * u / max(np.sin(th), 1e-300), 1.1 * np.sqrt(64 * u))
        assert abs(theta - th) <= d_th
        np.testing.assert_allclose(lg, log_so3(R_e), rtol=0, atol=np.pi / max(np.sin(th), 1e-3) * d_th + tol)
