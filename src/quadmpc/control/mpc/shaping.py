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
