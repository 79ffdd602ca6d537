"""Rotations: SO(3) maps, unit quaternions and the Z-X-Y Euler angles of Sec. 2.

Conventions used throughout quadmpc
-----------------------------------
* ``R_WB`` maps body-frame vectors to the world frame (the paper's ``^w_b R``).
* Quaternions are ``[w, x, y, z]``, Hamilton product, body to world.
* Euler angles follow the paper's Z-X-Y sequence (Sec. 2, Eq. 7):
  ``R_WB = Rz(psi) @ Rx(phi) @ Ry(theta)`` with roll ``phi``, pitch ``theta``
  and yaw ``psi``.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from ._nbvec import NB, dot, norm, pymax, pymin

__all__ = [
    "hat", "vee", "exp_so3", "log_so3", "rotation_angle", "project_to_so3",
    "quat_to_rot", "rot_to_quat", "quat_multiply", "euler_zxy_to_rot",
    "rot_to_euler_zxy", "rot_x", "rot_y", "rot_z",
    "quat_to_rot_nb", "exp_so3_nb", "euler_zxy_nb", "rotation_error_nb", "angle_log_nb", "rot_to_quat_nb",
]


def hat(v):
    """Skew-symmetric matrix of ``v`` so that ``hat(c) @ d == cross(c, d)`` (Eq. 29)."""
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def vee(S):
    """Inverse of :func:`hat` (the paper's vee operator, Eq. 28)."""
    return np.array([S[2, 1], S[0, 2], S[1, 0]])


def exp_so3(phi):
    """Rotation matrix ``exp(hat(phi))`` (Rodrigues), exact also for ``|phi| -> 0``."""
    phi = np.asarray(phi, dtype=float)
    theta2 = float(phi @ phi)
    K = hat(phi)
    if theta2 < 1e-12:
        # Taylor series: sin(t)/t = 1 - t^2/6, (1-cos t)/t^2 = 1/2 - t^2/24
        a, b = 1.0 - theta2 / 6.0, 0.5 - theta2 / 24.0
    else:
        theta = np.sqrt(theta2)
        a, b = np.sin(theta) / theta, (1.0 - np.cos(theta)) / theta2
    return np.eye(3) + a * K + b * (K @ K)


def rotation_angle(R):
    """Angle of ``R`` in [0, pi], Eq. (25) read as ``arccos((tr(R) - 1) / 2)`` and clipped."""
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    return float(np.arccos(min(1.0, max(-1.0, c))))


def log_so3(R):
    """Rotation vector ``vee(log(R))`` of Eq. (28), exact at ``theta -> 0`` and ``theta -> pi``.

    Eq. (28), ``theta / (2 sin theta) (R - R^T)^vee``, is 0/0 at both ends: near 0 the
    series ``theta/sin(theta) = 1 + theta^2/6`` is used; near pi, where ``R - R^T``
    vanishes, the axis is read from the symmetric part,
    ``n n^T = ((R + R^T)/2 - cos(theta) I) / (1 - cos(theta))`` (docs/design/flatness-and-attitude.md "Attitude law").
    """
    theta = rotation_angle(R)
    w = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])  # sin(theta) n
    if theta < 1e-4:
        return (1.0 + theta * theta / 6.0) * w
    if np.pi - theta > 1e-3:
        return theta / np.sin(theta) * w
    # Near pi: with the symmetric part S = (R + R^T)/2 = cos(theta) I + (1 - cos(theta)) n n^T,
    # n n^T = (S - cos(theta) I) / (1 - cos(theta)) exactly; take its largest column, then fix
    # the sign with the (small but reliable) antisymmetric part.
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    c = min(1.0, max(-1.0, c))
    B = (0.5 * (R + R.T) - c * np.eye(3)) / (1.0 - c)
    k = int(np.argmax(np.diag(B)))
    n = B[:, k] / np.sqrt(max(B[k, k], 1e-300))
    n /= np.linalg.norm(n)
    if n @ w < 0.0:
        n = -n
    return theta * n


def project_to_so3(M):
    """Nearest rotation matrix to ``M`` in the Frobenius norm (SVD)."""
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def quat_multiply(q, r):
    """Hamilton product ``q * r`` of ``[w, x, y, z]`` quaternions."""
    w0, x0, y0, z0 = q
    w1, x1, y1, z1 = r
    return np.array([
        w0 * w1 - x0 * x1 - y0 * y1 - z0 * z1,
        w0 * x1 + x0 * w1 + y0 * z1 - z0 * y1,
        w0 * y1 - x0 * z1 + y0 * w1 + z0 * x1,
        w0 * z1 + x0 * y1 - y0 * x1 + z0 * w1,
    ])


def quat_to_rot(q):
    """Rotation matrix of the unit quaternion ``q = [w, x, y, z]`` (body to world)."""
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def rot_to_quat(R):
    """Unit quaternion ``[w, x, y, z]`` with ``w >= 0`` of the rotation matrix ``R`` (Shepperd)."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0.0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return -q if q[0] < 0.0 else q


def rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def euler_zxy_to_rot(phi, theta, psi):
    """``R_WB = Rz(psi) Rx(phi) Ry(theta)``: the Z-X-Y sequence of Sec. 2."""
    return rot_z(psi) @ rot_x(phi) @ rot_y(theta)


def rot_to_euler_zxy(R):
    """Roll, pitch, yaw ``(phi, theta, psi)`` of ``R`` in the Z-X-Y sequence.

    ``phi`` is in [-pi/2, pi/2]; ``theta`` and ``psi`` in (-pi, pi]. Singular at
    ``phi = +-pi/2`` (gimbal lock of this sequence), where ``psi`` is set to 0.
    """
    # R = Rz Rx Ry: R[2,1] = sin(phi); R[2,0] = -cos(phi) sin(theta); R[2,2] = cos(phi) cos(theta)
    # R[0,1] = -sin(psi) cos(phi); R[1,1] = cos(psi) cos(phi)
    phi = float(np.arcsin(min(1.0, max(-1.0, R[2, 1]))))
    if abs(np.cos(phi)) > 1e-9:
        theta = float(np.arctan2(-R[2, 0], R[2, 2]))
        psi = float(np.arctan2(-R[0, 1], R[1, 1]))
    else:
        theta = float(np.arctan2(R[0, 2], R[0, 0]))
        psi = 0.0
    return phi, theta, psi


# ---------------------------------------------------------------------------------------
# Compiled forms (numba), for the kernels of the loops and the controllers. Each is the
# function above written in scalars; tests/test_so3.py checks them against it.
# ---------------------------------------------------------------------------------------
@njit(**NB)
def quat_to_rot_nb(w, x, y, z, out):
    """:func:`quat_to_rot` of ``[w, x, y, z]`` into the (3, 3) array ``out``."""
    out[0, 0] = 1.0 - 2.0 * (y * y + z * z)
    out[0, 1] = 2.0 * (x * y - w * z)
    out[0, 2] = 2.0 * (x * z + w * y)
    out[1, 0] = 2.0 * (x * y + w * z)
    out[1, 1] = 1.0 - 2.0 * (x * x + z * z)
    out[1, 2] = 2.0 * (y * z - w * x)
    out[2, 0] = 2.0 * (x * z - w * y)
    out[2, 1] = 2.0 * (y * z + w * x)
    out[2, 2] = 1.0 - 2.0 * (x * x + y * y)


@njit(**NB)
def exp_so3_tuple(p0, p1, p2):
    """:func:`exp_so3` of ``(p0, p1, p2)`` as a 9-tuple, row by row: ``I + a K + b K K``
    (Rodrigues). A tuple, not an array: a kernel compiled without reference counts allocates
    nothing."""
    theta2 = p0 * p0 + p1 * p1 + p2 * p2
    if theta2 < 1e-12:
        a, b = 1.0 - theta2 / 6.0, 0.5 - theta2 / 24.0
    else:
        theta = math.sqrt(theta2)
        a, b = math.sin(theta) / theta, (1.0 - math.cos(theta)) / theta2
    K = ((0.0, -p2, p1), (p2, 0.0, -p0), (-p1, p0, 0.0))
    i0, i1, i2 = np.int64(0), np.int64(1), np.int64(2)   # int64: one compiled _rodrigues (not one per literal index)
    return (_rodrigues(K, a, b, i0, i0), _rodrigues(K, a, b, i0, i1), _rodrigues(K, a, b, i0, i2),
            _rodrigues(K, a, b, i1, i0), _rodrigues(K, a, b, i1, i1), _rodrigues(K, a, b, i1, i2),
            _rodrigues(K, a, b, i2, i0), _rodrigues(K, a, b, i2, i1), _rodrigues(K, a, b, i2, i2))


@njit(**NB)
def _rodrigues(K, a, b, i, j):
    kk = K[i][0] * K[0][j] + K[i][1] * K[1][j] + K[i][2] * K[2][j]
    return ((1.0 if i == j else 0.0) + a * K[i][j]) + b * kk


@njit(**NB)
def exp_so3_nb(p0, p1, p2, out):
    """:func:`exp_so3` of ``(p0, p1, p2)`` into ``out`` (3, 3) (:func:`exp_so3_tuple`)."""
    e = exp_so3_tuple(p0, p1, p2)
    for i in range(3):
        for j in range(3):
            out[i, j] = e[3 * i + j]


@njit(**NB)
def euler_zxy_nb(R, out, i0):
    """:func:`rot_to_euler_zxy` of ``R`` into ``out[i0:i0 + 3]``."""
    phi = math.asin(pymin(1.0, pymax(-1.0, R[2, 1])))
    if abs(math.cos(phi)) > 1e-9:
        theta = math.atan2(-R[2, 0], R[2, 2])
        psi = math.atan2(-R[0, 1], R[1, 1])
    else:
        theta = math.atan2(R[0, 2], R[0, 0])
        psi = 0.0
    out[i0], out[i0 + 1], out[i0 + 2] = phi, theta, psi


@njit(**NB)
def rotation_error_nb(R, d0, d1, d2):
    """The entries of R_e = R^T R^d (Eq. 24) as a 9-tuple, row by row; ``R`` a (3, 3)
    array, ``d0, d1, d2`` the columns of R^d as tuples: e_ij = (column i of R) . d_j."""
    r0 = (R[0, 0], R[1, 0], R[2, 0])
    r1 = (R[0, 1], R[1, 1], R[2, 1])
    r2 = (R[0, 2], R[1, 2], R[2, 2])
    return (dot(r0, d0), dot(r0, d1), dot(r0, d2), dot(r1, d0), dot(r1, d1), dot(r1, d2),
            dot(r2, d0), dot(r2, d1), dot(r2, d2))


@njit(**NB)
def angle_log_nb(e):
    """:func:`rotation_angle` and :func:`log_so3` of the rotation with entries ``e`` (a
    9-tuple, row by row): returns (theta, log as a 3-tuple), Eqs. (25) and (28)."""
    e00, e01, e02, e10, e11, e12, e20, e21, e22 = e
    ct = 0.5 * (e00 + e11 + e22 - 1.0)
    theta = math.acos(pymin(1.0, pymax(-1.0, ct)))
    sw = (0.5 * (e21 - e12), 0.5 * (e02 - e20), 0.5 * (e10 - e01))   # sin(theta) n
    if theta < 1e-4:
        f = 1.0 + theta * theta / 6.0
        return theta, (f * sw[0], f * sw[1], f * sw[2])
    if math.pi - theta > 1e-3:
        f = theta / math.sin(theta)
        return theta, (f * sw[0], f * sw[1], f * sw[2])
    # near pi: the axis from the largest column of n n^T = (sym(R) - cos I) / (1 - cos)
    cc = pymin(1.0, pymax(-1.0, ct))
    den = 1.0 - cc
    b00, b11, b22 = (e00 - cc) / den, (e11 - cc) / den, (e22 - cc) / den
    k, best = 0, b00                     # np.argmax: first maximum, first NaN
    if best == best:
        if b11 > best or b11 != b11:
            k, best = 1, b11
        if best == best and (b22 > best or b22 != b22):
            k, best = 2, b22
    s01, s02, s12 = 0.5 * (e01 + e10) / den, 0.5 * (e02 + e20) / den, 0.5 * (e12 + e21) / den
    if k == 0:
        col = (b00, s01, s02)
    elif k == 1:
        col = (s01, b11, s12)
    else:
        col = (s02, s12, b22)
    r = math.sqrt(pymax(best, 1e-300))
    n = (col[0] / r, col[1] / r, col[2] / r)
    nn = norm(n)
    n = (n[0] / nn, n[1] / nn, n[2] / nn)
    if dot(n, sw) < 0.0:
        n = (-n[0], -n[1], -n[2])
    return theta, (theta * n[0], theta * n[1], theta * n[2])


@njit(**NB)
def rot_to_quat_nb(R, out, i0):
    """:func:`quadmpc.so3.rot_to_quat` of ``R`` (Shepperd, ``w >= 0``, ``[w, x, y, z]``) into
    ``out[i0:i0 + 4]``."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x, y, z = 0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        w, x, y, z = (R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        w, x, y, z = (R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        w, x, y, z = (R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0.0:
        n = -n
    out[i0], out[i0 + 1], out[i0 + 2], out[i0 + 3] = w / n, x / n, y / n, z / n
