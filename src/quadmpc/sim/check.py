"""When a flight ends, and the words that say why: the one state check and the one status
function of every loop (the Python loop :func:`quadmpc.sim.simulate`, the compiled loop of
``quadmpc.sim.compiled``, the gymnasium environment's kernel ``quadmpc.gym._kernel``).

:func:`check_state_nb` returns a code, :func:`flight_status` turns a code into the status
string a :class:`~quadmpc.sim.FlightResult` or an episode's ``termination_reason`` carries.
The check's order is part of its meaning, since a state can break several limits at once
(docs/design/simulation-loops.md):

1. a non-finite state (:data:`NONFINITE`);
2. the true position farther than the envelope from the reference position (:data:`LOST`);
3. a position coordinate beyond ``max_position`` (:data:`POSITION`);
4. the speed above ``max_speed`` (:data:`SPEED`);
5. the body rate above ``max_rate`` (:data:`RATE`).

The remaining codes are the loops' own stops, named here so that every code has one string:
a non-finite motor command (:data:`BAD_COMMAND`) and a kernel's error code (:data:`KERNEL`).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .._nbvec import NB
from ..interfaces import STATUS_OK, controller_stopped, kernel_status, lost_status

__all__ = ["OK", "NONFINITE", "POSITION", "SPEED", "RATE", "BAD_COMMAND", "LOST", "KERNEL", "check_state_nb",
           "state_limits", "flight_status"]

OK, NONFINITE, POSITION, SPEED, RATE, BAD_COMMAND, LOST, KERNEL = range(8)
"""Codes of :func:`check_state_nb` (``OK``, ``NONFINITE``, ``LOST``, ``POSITION``, ``SPEED``,
``RATE``) and of the loops' own stops (``BAD_COMMAND``: a non-finite motor command; ``KERNEL``:
a kernel's error code, read by :func:`flight_status` from ``value``)."""


def state_limits(max_position, max_speed, max_rate, envelope=None):
    """The (4,) ``lim`` of :func:`check_state_nb`: max_position (m, per axis), max_speed
    (m/s), max_rate (rad/s), envelope (m; None: no envelope, infinity)."""
    return np.array([max_position, max_speed, max_rate, np.inf if envelope is None else envelope], dtype=float)


@njit(**NB)
def check_state_nb(x, p_ref, lim, value):
    """The code of the first limit the true state ``x`` (17,) breaks, in the module's order,
    or :data:`OK`.

    ``p_ref`` (3,) is the reference position (m; NaN: none, no envelope test), ``lim`` is
    :func:`state_limits`' (max_position, max_speed, max_rate, envelope). ``value[0]`` gets the
    position error (m), speed (m/s) or rate (rad/s) the broken limit is about."""
    for i in range(17):
        if not math.isfinite(x[i]):
            return NONFINITE
    e0, e1, e2 = x[0] - p_ref[0], x[1] - p_ref[1], x[2] - p_ref[2]
    err = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    if err > lim[3]:       # False for a NaN reference
        value[0] = err
        return LOST
    if max(abs(x[0]), abs(x[1]), abs(x[2])) > lim[0]:
        return POSITION
    speed = math.sqrt(x[3] * x[3] + x[4] * x[4] + x[5] * x[5])
    if speed > lim[1]:
        value[0] = speed
        return SPEED
    rate = math.sqrt(x[10] * x[10] + x[11] * x[11] + x[12] * x[12])
    if rate > lim[2]:
        value[0] = rate
        return RATE
    return OK


def flight_status(code, t, value, lim):
    """The status string of ``code`` at time ``t`` (s): :data:`~quadmpc.interfaces.STATUS_OK`,
    the state check's reasons (``value[0]`` the number :func:`check_state_nb` reported, ``lim``
    its limits), the non-finite motor command's, or for :data:`KERNEL` the kernel's
    (:func:`~quadmpc.interfaces.kernel_status` of code ``value[0]``, its fault's time ``value[1]``)."""
    if code == OK:
        return STATUS_OK
    if code == NONFINITE:
        return f"non-finite state at t={t:.3f} s"
    if code == LOST:
        return lost_status(t, value[0])
    if code == POSITION:
        return f"diverged at t={t:.3f} s: position beyond {lim[0]:g} m"
    if code == SPEED:
        return f"diverged at t={t:.3f} s: speed {value[0]:.3g} m/s above {lim[1]:g}"
    if code == RATE:
        return f"diverged at t={t:.3f} s: body rate {value[0]:.3g} rad/s above {lim[2]:g}"
    if code == BAD_COMMAND:
        return controller_stopped(t, "non-finite motor command")
    if code == KERNEL:
        return kernel_status(value[0], t, value[1] if len(value) > 1 else math.nan)
    raise ValueError(f"flight_status: unknown code {code!r}")
