"""Reference shaping: a reference the vehicle cannot fly, replaced by the closest one it can.

A receding-horizon MPC tracks its reference through its cost: where a constraint binds, the
plan departs from the reference as the cost's weights prefer. Those weights are also the
feedback gains on the measured state, so they are limited by the inner loops (the position
bandwidth of ``robust`` is 0.35 of the attitude's); with them the plan meets a limit late and
falls behind there: on Eq. (47)'s loop, whose bottom needs more thrust than the motors give,
the plan-only floor over 4-8 s was [2.1e-3, 0, 3.5e-3] m^2 against Table 5's [2.4e-4, 0, 3.3e-4].

:class:`ReferenceShaper` separates the two roles (a two-degree-of-freedom structure, as a
command governor ahead of a feedback loop): a second :class:`~.linear_mpc.LinearMPC`, with the
same constraints but a much higher bandwidth and almost no increment weight, flies the
reference *on its own model* (plan-only, no measurement enters it) and hands its planned
trajectory, which meets every constraint, to the tracking MPC as the reference. Where the
reference is feasible the shaper reproduces it (its unconstrained plan is the exact LQR
tracker of a trajectory it starts on), so nothing changes there; where it is not, the shaper
bends it ahead of the limit the way that costs the least position error. Having no feedback,
its bandwidth is not limited by the inner loops (docs/design/robust.md "Reference shaping").

The shaper starts on the reference, at the first plan at which the reference's own thrust
acceleration is inside the plan's thrust ball (a state the shaper's model can hold); until
then the tracking MPC gets the reference as it is. Plans that are not one ``Ts`` apart start it
again. One exception (the catch-up): when the very first plan finds the reference inside the
ball but the vehicle far from it (a velocity error more than ``far_share`` plan steps of the
ball's acceleration: at rest on a reference that already moves fast), a second MPC with a lower
bandwidth (``catchup_settings``) starts from the vehicle's position and velocity (at rest:
zero acceleration and jerk) and plans the way onto the reference within the vehicle's limits;
once its state is within ``joined`` (m, m/s) of the reference's, the shaper starts on the
reference as above (docs/design/robust.md "A flight lost in its first second").
"""
from __future__ import annotations

import numpy as np

from ...vehicle import G
from .constraints import motor_inputs_for_thrust
from .linear_mpc import LinearMPC
from .settings import MPCSettings

__all__ = ["ReferenceShaper"]


class ReferenceShaper:
    """The feasible trajectory closest to a reference, planned by an MPC on its own model.

    Parameters
    ----------
    vehicle : Vehicle
    settings : MPCSettings
        The shaping MPC's settings: the tracking MPC's constraints with a high bandwidth (for
        ``robust``, :func:`~quadmpc.control.robust.shaping_mpc_settings`).
    catchup_settings : MPCSettings or None
        The catch-up MPC's settings (the same constraints, a lower bandwidth); None: no catch-up.
    far_share : float
        The catch-up starts when the vehicle's velocity differs from the reference's by more
        than ``far_share * Ts`` times the thrust ball's radius (m/s).
    joined : (float, float)
        Position (m) and velocity (m/s) distances from the reference within which the catch-up
        ends.

    Attributes
    ----------
    engaged_at : float or None
        When the shaper started (on the reference, or catching up) since the last :meth:`reset`
        (s); None while the reference passes unchanged.
    joined_at : float or None
        When a catch-up ended on the reference (s); None if none did.
    """

    def __init__(self, vehicle, settings, catchup_settings=None, far_share=2.0, joined=(0.05, 0.1)):
        if not isinstance(settings, MPCSettings):
            raise TypeError(f"settings: expected MPCSettings, got {type(settings).__name__}")
        self.vehicle = vehicle
        self.mpc = LinearMPC(vehicle, settings)
        self.catchup_mpc = None if catchup_settings is None else LinearMPC(vehicle, catchup_settings)
        self.far_share = float(far_share)
        self.joined = (float(joined[0]), float(joined[1]))
        self.reset()

    def reset(self):
        """Forget the shaped trajectory: the next :meth:`shape` waits for a feasible reference."""
        self.mpc.reset()
        if self.catchup_mpc is not None:
            self.catchup_mpc.reset()
        self.catching_up = False
        self._x = None        # the shaper's model state [p, v, a, j] (3, 4) at the next plan, once started
        self._t = None
        self.engaged_at = None
        self.joined_at = None

    def _radius(self, scale):
        """The shaping MPC's thrust-ball radius (m/s^2) at thrust scale ``scale``."""
        st, v = self.mpc.settings, self.vehicle
        return scale * st.thrust_fraction * v.thrust_max / v.mass

    def _feasible(self, D, offset, scale):
        """Whether the reference state D[:, 0] is inside the shaping MPC's thrust ball (a
        reference on the ball's surface, as a circle at the ball's full reach, counts as inside:
        |c| and the radius are each computed to a few units of round-off, 1e-12 relative covers
        them with a wide margin)."""
        c = D[2, 0] + np.array([0.0, 0.0, G]) - offset
        return bool(np.linalg.norm(c) <= self._radius(scale) * (1.0 + 1e-12))

    def shape(self, t, D, offset=None, scale=None, vehicle_state=None):
        """The reference window ``D`` (5, N+1, 3: position ... snap at t + k Ts, k = 0 ... N,
        world frame; N and Ts the shaping MPC's) shaped to the vehicle's limits: the shaping
        MPC's plan from its own state at ``t``, sampled the same way (the snap row the snap of
        each interval). Returns ``D`` itself until the shaper has started.
        ``vehicle_state`` (3, 2): the vehicle's position and velocity (columns) at ``t``, which
        the first plan compares with the reference's for the catch-up (None: no catch-up).

        ``offset`` (m/s^2, world) and ``scale`` are the tracking MPC's ``accel_offset`` and
        ``thrust_scale`` (the estimated external acceleration and thrust scale), so that the
        shaped trajectory is feasible for the thrust the vehicle has."""
        st = self.mpc.settings
        N, Ts = st.N, st.Ts
        D = np.asarray(D, dtype=float)
        if D.shape != (5, N + 1, 3):
            raise ValueError(f"D: expected shape (5, {N + 1}, 3), got {D.shape}")
        off = np.zeros(3) if offset is None else np.asarray(offset, dtype=float)
        k = 1.0 if scale is None else float(scale)
        t = float(t)
        if self._t is not None and abs(t - (self._t + Ts)) > 1e-9 * max(1.0, abs(t)):
            self.reset()
        first = self._t is None
        self._t = t
        if self.catching_up:   # joined: on the reference from here (a step of at most `joined`)
            x = self._x
            if (np.linalg.norm(x[:, 0] - D[0, 0]) <= self.joined[0]
                    and np.linalg.norm(x[:, 1] - D[1, 0]) <= self.joined[1]):
                self.catching_up = False
                self.engaged_at = None
                self.joined_at = t
        if self.engaged_at is None:
            if not self._feasible(D, off, k):
                return D
            if first and self.catchup_mpc is not None and vehicle_state is not None:
                vs = np.asarray(vehicle_state, dtype=float)
                if vs.shape != (3, 2):
                    raise ValueError(f"vehicle_state: expected shape (3, 2), got {vs.shape}")
                if np.linalg.norm(vs[:, 1] - D[1, 0]) > self.far_share * Ts * self._radius(k):
                    # from the vehicle: its position and velocity, no acceleration or jerk
                    self.catchup_mpc.reset()
                    self._x = np.zeros((3, 4))
                    self._x[:, 0:2] = vs
                    self.catching_up = True
                    self.engaged_at = t
        if self.engaged_at is None:
            # on the reference as if it had followed it: its state, and its snap before t
            self.mpc.reset(u_prev=D[4, 0])
            self._x = np.ascontiguousarray(D[0:4, 0].T)
            self.engaged_at = t
        x = self._x
        mpc = self.catchup_mpc if self.catching_up else self.mpc
        rpm, rate = motor_inputs_for_thrust(self.vehicle, x[:, 2] - off, x[:, 3])
        plan = mpc.solve(t, x[:, 0], x[:, 1], x[:, 2], x[:, 3], D[0, 1:], rpm, rate, accel_offset=off,
                         ref_derivatives=D, thrust_scale=k)
        states = plan._states                            # (N+1, 3, 4): [p, v, a, j] at the samples
        out = np.empty_like(D)
        out[0:4] = np.transpose(states, (2, 0, 1))
        out[4, :N] = plan.snaps
        out[4, N] = plan.snaps[N - 1]
        self._x = np.ascontiguousarray(states[1])     # the state the first snap reaches (Eq. 9)
        return out


# ---------------------------------------------------------------------------------------
# Compiled form (numba): ReferenceShaper.shape over the compiled solve, step for step
# ---------------------------------------------------------------------------------------
import math  # noqa: E402
from typing import NamedTuple  # noqa: E402

from numba import njit  # noqa: E402

from ..._nbvec import NB, pymax, pymin  # noqa: E402
from .compiled_solve import (SOLVE_OK, MPCConstants, MPCSolveState, reset_mpc_nb, reset_mpc_on_nb,  # noqa: E402
                             solve_mpc_full_nb)


class ShaperConstants(NamedTuple):
    """What :func:`shape_nb` reads: the shaping MPC's and the catch-up MPC's constants (the
    shaping MPC's twice without a catch-up, ``has_catchup`` False), the thrust ball's
    ``thrust_fraction``, the vehicle's ``thrust_max`` (N), ``mass`` (kg), ``k_f``, ``omega_min``,
    ``omega_max`` (:func:`~.constraints.motor_inputs_for_thrust`), ``g``, ``far_share`` and
    ``joined`` (m, m/s) of :class:`ReferenceShaper`."""

    mpc: MPCConstants
    catchup: MPCConstants
    has_catchup: bool
    thrust_fraction: float
    thrust_max: float
    mass: float
    k_f: float
    omega_min: float
    omega_max: float
    g: float
    far_share: float
    joined_p: float
    joined_v: float


class ShaperState(NamedTuple):
    """:class:`ReferenceShaper`'s state as arrays: the two MPCs' compiled states, the model state
    ``x`` (3, 4) [p, v, a, j], ``t`` (1,) the last plan's time (NaN: none since the reset),
    ``flags`` (1,) catching up (0/1), ``engaged_at`` and ``joined_at`` (1,) each (NaN: None),
    the shaped window ``out`` (5, N+1, 3) and scratch."""

    mpc: MPCSolveState
    catchup: MPCSolveState
    x: np.ndarray
    t: np.ndarray
    flags: np.ndarray
    engaged_at: np.ndarray
    joined_at: np.ndarray
    out: np.ndarray
    rpm: np.ndarray
    rate: np.ndarray
    a: np.ndarray
    p: np.ndarray
    v: np.ndarray
    j: np.ndarray
    refpos: np.ndarray


def shaper_compiled(shaper):
    """(ShaperConstants, ShaperState) of ``shaper`` (reset), or None where its MPCs' settings are
    not covered by the compiled solve."""
    main = shaper.mpc.compiled_solver()
    catch = shaper.catchup_mpc.compiled_solver() if shaper.catchup_mpc is not None else None
    if main is None or (shaper.catchup_mpc is not None and catch is None):
        return None
    if catch is None:
        catch = shaper.mpc.compiled_solver()
    v, st = shaper.vehicle, shaper.mpc.settings
    N = st.N
    k = ShaperConstants(main[0], catch[0], shaper.catchup_mpc is not None, float(st.thrust_fraction),
                        float(v.thrust_max), float(v.mass), float(v.k_f), float(v.omega_min), float(v.omega_max),
                        float(G), shaper.far_share, shaper.joined[0], shaper.joined[1])
    s = ShaperState(main[1], catch[1], np.zeros((3, 4)), np.full(1, np.nan), np.zeros(1), np.full(1, np.nan),
                    np.full(1, np.nan), np.zeros((5, N + 1, 3)), np.zeros(4), np.zeros(4), np.zeros(3), np.zeros(3),
                    np.zeros(3), np.zeros(3), np.zeros((N, 3)))
    return k, s


def adopt_compiled_shaper(shaper, s):
    """After a flight whose plans :func:`shape_nb` shaped: ``shaper`` takes over their state."""
    shaper.mpc.adopt_compiled(s.mpc, float(s.t[0]), "solved")
    if shaper.catchup_mpc is not None:
        shaper.catchup_mpc.adopt_compiled(s.catchup, float(s.t[0]), "solved")
    none = lambda a: None if math.isnan(a[0]) else float(a[0])  # noqa: E731
    shaper.catching_up = bool(s.flags[0])
    shaper._t, shaper.engaged_at, shaper.joined_at = none(s.t), none(s.engaged_at), none(s.joined_at)
    shaper._x = None if shaper._t is None else s.x.copy()


@njit(**NB)
def reset_shaper_nb(k, s):
    """:meth:`ReferenceShaper.reset`. Returns the lowest DAQP setup flag."""
    worst = reset_mpc_nb(k.mpc, s.mpc)
    if k.has_catchup:
        worst = min(worst, reset_mpc_nb(k.catchup, s.catchup))
    s.flags[0] = 0.0
    s.t[0] = np.nan
    s.engaged_at[0] = np.nan
    s.joined_at[0] = np.nan
    return worst


@njit(**NB)
def _norm3(a0, a1, a2):
    return math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)


@njit(**NB)
def shape_nb(t, D, off, scale, p, v, has_vehicle, k, s):
    """:meth:`ReferenceShaper.shape(t, D, off, scale, column_stack([p, v]) if has_vehicle else
    None) <ReferenceShaper.shape>`: returns (code, shaped): ``code`` SOLVE_OK or the index of a
    non-finite input of the shaping solve; ``shaped`` whether the shaped window is ``s.out``
    (else ``D`` passes unchanged)."""
    Ts = k.mpc.Ts
    N = s.out.shape[1] - 1
    if not math.isnan(s.t[0]) and abs(t - (s.t[0] + Ts)) > 1e-9 * pymax(1.0, abs(t)):
        reset_shaper_nb(k, s)
    first = math.isnan(s.t[0])
    s.t[0] = t
    x = s.x
    if s.flags[0] != 0.0:   # joined: on the reference from here
        if (_norm3(x[0, 0] - D[0, 0, 0], x[1, 0] - D[0, 0, 1], x[2, 0] - D[0, 0, 2]) <= k.joined_p
                and _norm3(x[0, 1] - D[1, 0, 0], x[1, 1] - D[1, 0, 1], x[2, 1] - D[1, 0, 2]) <= k.joined_v):
            s.flags[0] = 0.0
            s.engaged_at[0] = np.nan
            s.joined_at[0] = t
    radius = scale * k.thrust_fraction * k.thrust_max / k.mass
    if math.isnan(s.engaged_at[0]):
        # _feasible: the reference state inside the thrust ball
        if not (_norm3(D[2, 0, 0] - off[0], D[2, 0, 1] - off[1], D[2, 0, 2] + k.g - off[2]) <= radius * (1.0 + 1e-12)):
            return SOLVE_OK, False
        if first and k.has_catchup and has_vehicle:
            if _norm3(v[0] - D[1, 0, 0], v[1] - D[1, 0, 1], v[2] - D[1, 0, 2]) > k.far_share * Ts * radius:
                reset_mpc_nb(k.catchup, s.catchup)     # from the vehicle: its p and v, no a or j
                for i in range(3):
                    x[i, 0], x[i, 1], x[i, 2], x[i, 3] = p[i], v[i], 0.0, 0.0
                s.flags[0] = 1.0
                s.engaged_at[0] = t
    if math.isnan(s.engaged_at[0]):
        # on the reference as if it had followed it: its state, and its snap before t
        for i in range(3):
            s.a[i] = D[4, 0, i]
        reset_mpc_on_nb(k.mpc, s.mpc, s.a)
        for i in range(3):
            for c in range(4):
                x[i, c] = D[c, 0, i]
        s.engaged_at[0] = t
    catching = s.flags[0] != 0.0
    # motor_inputs_for_thrust(vehicle, x[:, 2] - off, x[:, 3])
    c0, c1, c2 = x[0, 2] - off[0], x[1, 2] - off[1], (x[2, 2] - off[2]) + k.g
    norm_c = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
    T = k.mass * norm_c
    w = pymin(pymax(math.sqrt(T / (4.0 * k.k_f)), k.omega_min), k.omega_max)
    dT = k.mass * (c0 * x[0, 3] + c1 * x[1, 3] + c2 * x[2, 3]) / norm_c if norm_c > 0.0 else 0.0
    wd = dT / (8.0 * k.k_f * w) if w > 0.0 else 0.0
    for i in range(4):
        s.rpm[i], s.rate[i] = w, wd
    for i in range(3):
        s.p[i], s.v[i], s.a[i], s.j[i] = x[i, 0], x[i, 1], x[i, 2], x[i, 3]
    for r in range(N):
        for i in range(3):
            s.refpos[r, i] = D[0, r + 1, i]
    if catching:
        code = solve_mpc_full_nb(t, s.p, s.v, s.a, s.j, s.refpos, D, s.rpm, s.rate, k.catchup, s.catchup, True, off,
                                 scale)
        ms = s.catchup
    else:
        code = solve_mpc_full_nb(t, s.p, s.v, s.a, s.j, s.refpos, D, s.rpm, s.rate, k.mpc, s.mpc, True, off, scale)
        ms = s.mpc
    if code != SOLVE_OK:
        return code, False
    out = s.out
    for r in range(N + 1):
        for i in range(3):
            for c in range(4):
                out[c, r, i] = ms.states[r, i, c]
    for r in range(N):
        for i in range(3):
            out[4, r, i] = ms.snaps[r, i]
    for i in range(3):
        out[4, N, i] = ms.snaps[N - 1, i]
        for c in range(4):
            x[i, c] = ms.states[1, i, c]
    return SOLVE_OK, True
