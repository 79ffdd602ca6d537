"""Whether a vehicle can fly a reference: the thrust acceleration it needs against the rotors'.

Eq. (5) gives the thrust a reference needs: T z_b = m (a + g z_w), so at every time the
vehicle must produce |a + g z_w| <= T_max / m (thrust-to-weight ratio times g). A
reference that asks for more somewhere cannot be tracked there, whatever the controller;
:func:`reference_warning` says so in one line before the flight.
"""
from __future__ import annotations

import numpy as np

from ..vehicle import G

__all__ = ["required_thrust_acceleration", "reference_warning"]


def required_thrust_acceleration(reference, t_final, dt=0.01):
    """(times, ``|a + g z_w|``) of ``reference`` on ``[0, t_final]`` every ``dt`` s, m/s^2."""
    ts = np.arange(0.0, float(t_final) + 0.5 * dt, dt)
    D, _ = reference.sample_many(ts)
    c = D[2] + np.array([0.0, 0.0, G])
    return ts, np.linalg.norm(c, axis=-1)


def reference_warning(reference, vehicle, t_final, dt=0.01):
    """One warning line if ``vehicle`` cannot fly ``reference`` over ``[0, t_final]``, else None.

    The line names the time of the largest excess, the thrust acceleration needed there and
    the vehicle's limit T_max / m (its thrust-to-weight ratio times g). References without
    position derivatives (attitude tests) give None.
    """
    if not hasattr(reference, "sample_many"):
        return None
    ts, need = required_thrust_acceleration(reference, t_final, dt)
    limit = vehicle.thrust_max / vehicle.mass
    k = int(np.argmax(need))
    if need[k] <= limit:
        return None
    return (f"warning: the reference needs {need[k]:.3g} m/s^2 of thrust acceleration at t={ts[k]:.2f} s; "
            f"vehicle '{vehicle.name}' gives at most {limit:.3g} m/s^2 (thrust-to-weight {limit / G:.2f}), "
            f"so it cannot track it there")
