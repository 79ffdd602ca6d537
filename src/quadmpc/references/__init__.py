"""Reference trajectories of Sec. 4 (Eqs. 44-47) and user waypoints.

A position reference gives the flat outputs of Eq. (34), ``sigma = [p, psi]``, and
their derivatives: position up to snap (the MPC of Sec. 3.1 plans snap, and Eqs.
(35)-(42) map ``a, j, s`` to ``R^d, w^d, dw^d``) and yaw up to its second derivative.

* ``base``: the samples, the :class:`Reference` interface, :class:`TabulatedReference`
  and :class:`InvalidReferenceError`.
* ``closed_form``: Eq. (45), Eq. (46) and a yawing helix, exact through the jet
  arithmetic of ``jets``, defined for all ``t``; :class:`AttitudeReference`, the
  attitude-only test of Sec. 4.1 (Eq. 44).
* ``splines``: the acrobatic loop of Eq. (47) and user waypoints, a degree-7 (C^6)
  interpolating B-spline, so snap is continuous; outside the waypoint times they hold the
  first / last waypoint with zero derivatives.
* ``paths``: points without times flown at a mean speed, a minimum-snap trajectory
  (C^6) at rest at both ends (:class:`PathReference`, :func:`path_reference`).
* ``files``: waypoints or a path from a CSV file.
* ``feasibility``: whether a vehicle can fly a reference (the thrust it needs).

Units: s, m, rad throughout; world frame with z up.
"""
from .base import AttitudeSample, InvalidReferenceError, Reference, ReferenceSample, TabulatedReference
from .closed_form import AggressiveReference, AttitudeReference, HelixReference, LemniscateReference
from .feasibility import reference_warning, required_thrust_acceleration
from .files import load_waypoints_csv
from .paths import DEFAULT_PATH_SPEED, PathReference, path_reference
from .splines import SPLINE_DEGREE, YAW_SPLINE_DEGREE, AcrobaticLoopReference, WaypointReference

__all__ = [
    "ReferenceSample", "TabulatedReference", "AttitudeSample", "Reference", "InvalidReferenceError",
    "AggressiveReference", "LemniscateReference", "HelixReference",
    "AcrobaticLoopReference", "WaypointReference", "AttitudeReference",
    "load_waypoints_csv", "SPLINE_DEGREE", "YAW_SPLINE_DEGREE", "reference_warning",
    "required_thrust_acceleration", "PathReference", "path_reference", "DEFAULT_PATH_SPEED",
]
