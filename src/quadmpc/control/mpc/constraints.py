"""Constraints of the linear MPC: Eqs. (16)-(20), read where the paper is ambiguous.

Decisions (docs/design/mpc.md "MPC constraints"):

* **Acceleration box (Eqs. 16-17).** Eq. (17) as printed freezes ``z_b`` at hover
  and would forbid any lateral acceleration. Here the thrust acceleration
  ``c = a + g z_w`` is boxed instead: with ``Tm = thrust_fraction * thrust_max / m``
  and unit shares ``(sx, sy, sz)``, ``|a_x| <= sx Tm``, ``|a_y| <= sy Tm`` and
  ``c_z`` in ``[thrust_min / m, sz Tm]`` (upright) or ``[-sz Tm, sz Tm]``
  (``inverted``, acrobatic flight). Every corner of the box has
  ``|c| <= Tm <= thrust_max / m``, so every planned acceleration is producible by a
  total thrust in ``[4 k_f omega_min^2, 4 k_f omega_max^2]``; upright, ``|c| >=
  c_z >= thrust_min / m`` too. In inverted mode the box contains ``c = 0``, which
  is within ``thrust_min / m`` (about 0.05 m/s^2 for Table 1) of producible.
  The box constrains ``a(k+1) ... a(k+N)``.
* **Snap box (Eqs. 18-20).** Eq. (19) projected on ``z_b`` frozen at hover would zero
  the lateral snap. Here Eq. (19) with Eq. (20) bounds the second derivative of the
  thrust magnitude (``|z_b| = 1``)::

      S_hi = (2/m) sum_i k_f (omega_i k_m (omega_max - omega_i) + omega_dot_i^2)
      S_lo = (2/m) sum_i k_f (omega_i k_m (omega_min - omega_i) + omega_dot_i^2)

  and every snap ``u(k+i)`` of every axis is boxed in ``[-S, S]`` with
  ``S = max(S_hi, -S_lo, 0)`` (isotropic reading). Speeds are in RPM and rates in
  RPM/s, as everywhere in quadmpc; ``k_m (omega_max - omega_i)`` is read as the
  largest motor acceleration, as Eq. (20) prints it.
"""
from __future__ import annotations

import math

import numpy as np

from quadmpc.vehicle import G

from ._kernel import snap_bounds

__all__ = ["accel_box", "adaptive_accel_box", "ADAPTIVE_MAX_SHARE", "snap_bound", "staged_snap_bounds",
           "motor_inputs_for_thrust"]


def accel_box(vehicle, settings):
    """Bounds on the acceleration a (m/s^2), shapes (3,): the reinterpreted Eqs. (16)-(17).

    ``|a_x| <= sx Tm``, ``|a_y| <= sy Tm`` and ``c_z = a_z + g`` in
    ``[thrust_min / m, sz Tm]`` (upright) or ``[-sz Tm, sz Tm]`` (inverted), with
    ``Tm = thrust_fraction * thrust_max / m`` (module docstring). With ``box="ball"`` the
    shares are 1: the bounding box of the thrust ball, whose half-spaces are in :mod:`.ball`.
    """
    Tm = settings.thrust_fraction * vehicle.thrust_max / vehicle.mass
    # the thrust ball's bounding box (its half-spaces are in .ball)
    sx, sy, sz = (1.0, 1.0, 1.0) if settings.box == "ball" else settings.box_shares
    cz_lo = -sz * Tm if settings.inverted else vehicle.thrust_min / vehicle.mass
    lo = np.array([-sx * Tm, -sy * Tm, cz_lo - G])
    hi = np.array([sx * Tm, sy * Tm, sz * Tm - G])
    return lo, hi


def adaptive_accel_box(vehicle, settings, c_pred):
    """Per-stage bounds on a (m/s^2), shapes (N, 3), fitted around predicted thrust
    accelerations ``c_pred`` (N, 3) (docs/design/mpc.md "MPC constraints").

    With ``Tm`` as in :func:`accel_box` and ``d = |c_pred| / Tm`` (scaled to norm
    ``ADAPTIVE_MAX_SHARE`` when larger), the shares are ``s_i = sqrt(d_i^2 + (1 - |d|^2) / 3)``:
    the predicted vector fits in the box and the remaining budget is spread evenly, so
    ``|s| = 1`` and every corner is producible, as for the fixed box. The z bounds follow
    :func:`accel_box` (``c_z >= thrust_min / m`` upright).
    """
    Tm = settings.thrust_fraction * vehicle.thrust_max / vehicle.mass
    d = np.abs(np.asarray(c_pred, dtype=float)) / Tm
    norm = np.sqrt(np.sum(d * d, axis=1, keepdims=True))
    d = np.where(norm > ADAPTIVE_MAX_SHARE, d * (ADAPTIVE_MAX_SHARE / np.maximum(norm, 1e-300)), d)
    slack = 1.0 - np.sum(d * d, axis=1, keepdims=True)
    shares = np.sqrt(d * d + slack / 3.0)
    hi = shares * Tm
    lo = -hi
    if not settings.inverted:
        lo[:, 2] = vehicle.thrust_min / vehicle.mass
    hi[:, 2] -= G
    lo[:, 2] -= G
    return lo, hi


ADAPTIVE_MAX_SHARE = 0.98
"""Largest share of the usable thrust a predicted vector may take in the adaptive box; the
rest keeps every axis of the box at least sqrt(0.04 / 3) = 0.115 of it wide."""


def snap_bound(vehicle, motor_rpm, motor_rate):
    """Half-width S of the per-axis snap box (m/s^4), Eqs. (18)-(20) on the thrust magnitude.

    Parameters
    ----------
    vehicle : Vehicle
    motor_rpm : array_like, shape (4,)
        Motor speeds omega_i, RPM.
    motor_rate : array_like, shape (4,)
        Motor accelerations omega_dot_i, RPM/s.

    Returns
    -------
    S, S_hi, S_lo : float
        ``S = max(S_hi, -S_lo, 0)`` and the two bounds of Eq. (19), m/s^4.
    """
    w = np.asarray(motor_rpm, dtype=float)
    wd = np.asarray(motor_rate, dtype=float)
    # (2/m) sum_i k_f (omega_i omega_ddot_i + omega_dot_i^2), Eq. (19), with the extreme
    # motor accelerations k_m (omega_max - omega_i), k_m (omega_min - omega_i) of Eq. (20)
    S_hi, S_lo = snap_bounds(w, wd, vehicle.k_f, vehicle.mass, vehicle.k_m, vehicle.omega_min,
                             vehicle.omega_max)
    return max(S_hi, -S_lo, 0.0), S_hi, S_lo


def staged_snap_bounds(vehicle, c_norm, thrust_rate):
    """Eq. (19)'s S per stage (N,), m/s^4, at the motor speeds and rates of the predicted thrust.

    Four equal rotors give the predicted |c| (m |c| = 4 k_f omega^2, omega clipped to the motor
    limits) and its rate ``thrust_rate`` (d|c|/dt, m/s^3: omega_dot = m d|c|/dt / (8 k_f omega));
    S = max(S_hi, -S_lo, 0) of :func:`snap_bound` at those speeds and rates. The frozen S of the
    current motors applies one motor state to the whole horizon: on the acrobatic loop a plan
    made near its top (S from slow motors) throttled the snap of the loop's bottom 1.5 s later
    (docs/design/robust.md "Thrust ball and the staged Eq. (19) box").
    """
    v = vehicle
    w = np.clip(np.sqrt(v.mass * np.asarray(c_norm, dtype=float) / (4.0 * v.k_f)), max(v.omega_min, 1e-9),
                v.omega_max)
    wd = v.mass * np.asarray(thrust_rate, dtype=float) / (8.0 * v.k_f * w)
    k = 2.0 * 4.0 * v.k_f / v.mass
    hi = k * (w * v.k_m * (v.omega_max - w) + wd * wd)
    lo = k * (w * v.k_m * (v.omega_min - w) + wd * wd)
    return np.maximum(np.maximum(hi, -lo), 0.0)


def motor_inputs_for_thrust(vehicle, a, j):
    """Equal motor speeds (RPM) and rates (RPM/s) producing the thrust of acceleration ``a``.

    The thrust is ``T = m |c|`` with ``c = a + g z_w`` (Eq. 5), shared by four equal
    rotors, ``T = 4 k_f omega^2``; its rate is ``dT/dt = m (c . j) / |c|``, so
    ``omega_dot = dT/dt / (8 k_f omega)``. The speed is clipped to
    ``[omega_min, omega_max]`` (which also keeps the rate finite at ``c = 0``).

    Parameters
    ----------
    a, j : array_like, shape (3,)
        Acceleration (m/s^2) and jerk (m/s^3) in the world frame.
    """
    c0, c1, c2 = float(a[0]), float(a[1]), float(a[2]) + G   # scalar arithmetic: a plan calls it each step
    norm_c = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
    T = vehicle.mass * norm_c
    w = min(max(math.sqrt(T / (4.0 * vehicle.k_f)), vehicle.omega_min), vehicle.omega_max)
    dT = (vehicle.mass * (c0 * float(j[0]) + c1 * float(j[1]) + c2 * float(j[2])) / norm_c
          if norm_c > 0.0 else 0.0)
    wd = dT / (8.0 * vehicle.k_f * w) if w > 0.0 else 0.0
    return np.full(4, w), np.full(4, wd)
