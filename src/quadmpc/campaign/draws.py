"""The perturbed world of one campaign flight around a scenario of Sec. 4 (Sec. 4.2.4 is the model).

The draw for one seed (:class:`DrawSettings` holds the numbers):

* observation error amplitudes: each of the scenario's five (Table 6 for Sec. 4.2.4)
  times its own ``U(0.5, 1.5)``; a scenario without observation errors keeps none;
* external force: direction uniform on the unit sphere, magnitude ``U(0, 2 |f|)`` with
  ``f`` the scenario's force (Sec. 4.2.4: [2.5, 2, 1.5] N, so up to 7.07 N), onset
  ``U(0.1, 0.7) T`` and duration ``U(0.025, 0.2) T`` for a flight of ``T`` seconds
  (``T = 20`` s: onset in [2, 14] s, duration in [0.5, 4] s); a scenario without a force
  keeps none;
* true vehicle: mass and each principal moment of inertia times ``1 + U(-0.1, 0.1)``,
  ``k_f`` times ``1 + U(-0.05, 0.05)``; the controller keeps the nominal vehicle
  (Table 1), so it does not know these errors.

The draws come from ``numpy.random.default_rng(SeedSequence([seed, DRAW_SALT]))`` in a
fixed order, every value drawn even when the scenario does not use it, so a seed gives
the same world on every machine, in every process, whatever the number of workers.

A campaign may add wind (:class:`WindDraw`, :func:`flight_wind`): a mean wind drawn per flight
(speed and direction uniform in given ranges, optionally with Dryden turbulence over it) on a
stream of its own, so a campaign with wind has the same noise, force and vehicle draws as one
without.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

__all__ = ["DRAW_SALT", "DRAW_VERSION", "DrawSettings", "DEFAULT_DRAW", "FlightDraw", "draw_flight", "WindDraw",
           "flight_wind", "wind_row", "WIND_COLUMNS"]

DRAW_SALT = 0x71756164  # b"quad": keeps campaign draws apart from the flights' own seed streams
DRAW_VERSION = 1
"""Raised whenever the order or the distributions of :func:`draw_flight` change, so an old
store is refused instead of being silently mixed with new draws."""

AXES = ("x", "y", "z")
"""World axes, in the order of the row's per-axis columns."""
NOISE_FIELDS = ("position", "velocity", "acceleration", "attitude", "rate")
"""The observation error amplitudes of :class:`~quadmpc.sensors.ObservationNoise`, in draw order."""


@dataclass(frozen=True)
class DrawSettings:
    """The distributions of one campaign flight around its scenario.

    Attributes
    ----------
    noise_scale : (low, high)
        Each observation error amplitude of the scenario is multiplied by ``U(low, high)``.
    force_scale_max : float
        Force magnitude ``U(0, force_scale_max * |f|)``, N, ``f`` the scenario's force.
    onset_share : (low, high)
        Force onset ``U(low, high) * t_final``, s.
    duration_share : (low, high)
        Force duration ``U(low, high) * t_final``, s.
    mass_error, inertia_error, k_f_error : float
        Relative errors of the true vehicle, each ``U(-e, e)`` (inertia: per principal moment).
    """

    noise_scale: tuple = (0.5, 1.5)
    force_scale_max: float = 2.0
    onset_share: tuple = (0.1, 0.7)
    duration_share: tuple = (0.025, 0.2)
    mass_error: float = 0.10
    inertia_error: float = 0.10
    k_f_error: float = 0.05


DEFAULT_DRAW = DrawSettings()


@dataclass(frozen=True)
class FlightDraw:
    """What one seed draws: the perturbed world of one campaign flight.

    Attributes
    ----------
    seed : int
    noise : ObservationNoise, the observation error amplitudes of this flight
    force_W : (3,) tuple, N, world frame, or None (scenario without a force)
    t_on, t_off : float, s, or None
    mass_error : float, relative (true mass = nominal * (1 + mass_error))
    inertia_error : (3,) tuple, relative, per principal moment (body axes for a diagonal J)
    k_f_error : float, relative
    """

    seed: int
    noise: object
    force_W: tuple | None
    t_on: float | None
    t_off: float | None
    mass_error: float
    inertia_error: tuple
    k_f_error: float

    @property
    def force_magnitude(self):
        """``|f|``, N (0 without a force)."""
        return 0.0 if self.force_W is None else float(np.linalg.norm(self.force_W))

    def vehicle(self, nominal):
        """The true vehicle: ``nominal`` with this draw's mass, inertia and k_f errors."""
        J = np.array(nominal.inertia)
        e = 1.0 + np.array(self.inertia_error)
        if np.count_nonzero(J - np.diag(np.diag(J))) == 0:
            J_true = np.diag(np.diag(J) * e)
        else:  # scale the principal moments, keep the principal axes
            lam, V = np.linalg.eigh(J)
            J_true = V @ np.diag(lam * e) @ V.T
            J_true = 0.5 * (J_true + J_true.T)
        return nominal.with_(mass=nominal.mass * (1.0 + self.mass_error), J=J_true,
                             k_f=nominal.k_f * (1.0 + self.k_f_error), name=f"{nominal.name}-seed{self.seed}")

    def apply(self, scenario):
        """``scenario`` with this draw's observation errors and force."""
        force = None if self.force_W is None else (self.force_W, self.t_on, self.t_off)
        return replace(scenario, noise=self.noise, force=force)

    def as_row(self):
        """The drawn parameters as columns of a results row."""
        f = self.force_W
        row = {f"noise_{k}": float(getattr(self.noise, k)) for k in NOISE_FIELDS}
        row.update({f"force_{a}": None if f is None else float(f[i]) for i, a in enumerate(AXES)})
        row.update(force_magnitude=self.force_magnitude, force_t_on=self.t_on, force_t_off=self.t_off,
                   mass_error=self.mass_error, k_f_error=self.k_f_error)
        row.update({f"inertia_error_{a}": float(self.inertia_error[i]) for i, a in enumerate(AXES)})
        return row


def as_scenario(scenario):
    """``scenario`` itself, or the scenario of that name (ValueError if unknown)."""
    from ..scenarios import Scenario, get_scenario
    if isinstance(scenario, Scenario):
        return scenario
    return get_scenario(scenario)


def _check_seed(seed):
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: expected an integer >= 0, got {seed!r}")
    return int(seed)


def draw_flight(scenario, seed, settings=DEFAULT_DRAW):
    """The perturbed world of campaign flight ``seed`` on ``scenario`` (module docstring).

    Parameters
    ----------
    scenario : Scenario or str
        Its noise, force and ``t_final`` are the centre of the draw.
    seed : int >= 0
    settings : DrawSettings

    Returns
    -------
    FlightDraw
        The same for the same (scenario, seed, settings) in any process on any machine.
    """
    from ..sensors import ObservationNoise
    sc = as_scenario(scenario)
    seed = _check_seed(seed)
    s = settings
    rng = np.random.default_rng(np.random.SeedSequence([seed, DRAW_SALT]))
    # fixed order, everything drawn every time: adding a source never shifts another's draws
    noise_k = rng.uniform(*s.noise_scale, size=len(NOISE_FIELDS))
    direction = rng.normal(size=3)
    u_mag, u_on, u_dur = rng.uniform(size=3)
    mass_e = float(rng.uniform(-s.mass_error, s.mass_error))
    inertia_e = tuple(float(v) for v in rng.uniform(-s.inertia_error, s.inertia_error, size=3))
    k_f_e = float(rng.uniform(-s.k_f_error, s.k_f_error))

    noise = ObservationNoise(**{k: float(getattr(sc.noise, k) * noise_k[i])
                                for i, k in enumerate(NOISE_FIELDS)})
    force_W = t_on = t_off = None
    if sc.force is not None:
        f0 = float(np.linalg.norm(sc.force[0]))
        norm = float(np.linalg.norm(direction))
        unit = direction / norm if norm > 1e-12 else np.asarray(sc.force[0], float) / max(f0, 1e-300)
        force_W = tuple(float(v) for v in s.force_scale_max * f0 * u_mag * unit)
        T = float(sc.t_final)
        t_on = T * (s.onset_share[0] + (s.onset_share[1] - s.onset_share[0]) * float(u_on))
        t_off = t_on + T * (s.duration_share[0] + (s.duration_share[1] - s.duration_share[0]) * float(u_dur))
    return FlightDraw(seed, noise, force_W, t_on, t_off, mass_e, inertia_e, k_f_e)


# ---------------------------------------------------------------------------------------
# Wind: a campaign's own draws, on a stream of their own (the draws above never shift)
# ---------------------------------------------------------------------------------------
WIND_SALT = 0x77696E64  # b"wind"
WIND_COLUMNS = ("wind_mean_x", "wind_mean_y", "wind_mean_z", "wind_rms")
"""Row columns of a campaign with wind: the flight's wind averaged over the flight (world frame,
m/s) and the RMS of its deviation from that mean (norm, m/s), sampled at 100 Hz."""
TWENTY_FEET = 6.096
"""m: the altitude at which MIL-F-8785C's low-altitude model takes its wind speed W20."""


def _pair(value, what, lo_ok):
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{what}: expected (low, high), got {value!r}") from None
    if not (np.isfinite(lo) and np.isfinite(hi) and lo_ok(lo) and hi >= lo):
        raise ValueError(f"{what}: expected finite low <= high{' with low >= 0' if what.endswith('speed') else ''}, "
                         f"got {value!r}")
    return (lo, hi)


@dataclass(frozen=True)
class WindDraw:
    """A mean wind drawn per campaign flight: horizontal, speed ``U(*speed)`` m/s, blowing
    towards the direction ``U(*direction)`` degrees from world x towards world y; with
    ``turbulence``, Dryden turbulence over it (MIL-F-8785C low altitude at ``altitude`` m, W20 the
    drawn speed, seeded by the flight's seed: ``--wind dryden:...`` at the drawn mean)."""

    speed: tuple = (0.0, 0.0)
    direction: tuple = (0.0, 360.0)
    turbulence: bool = False
    altitude: float = TWENTY_FEET

    def __post_init__(self):
        object.__setattr__(self, "speed", _pair(self.speed, "wind speed", lambda x: x >= 0.0))
        object.__setattr__(self, "direction", _pair(self.direction, "wind direction", lambda x: True))
        if not (isinstance(self.altitude, (int, float)) and np.isfinite(self.altitude) and self.altitude > 0):
            raise ValueError(f"wind altitude: must be a positive height in metres, got {self.altitude!r}")

    def mean(self, seed):
        """The mean wind (3,) m/s, world frame, of flight ``seed``."""
        rng = np.random.default_rng(np.random.SeedSequence([_check_seed(seed), DRAW_SALT, WIND_SALT]))
        u_speed, u_dir = rng.uniform(size=2)
        speed = self.speed[0] + (self.speed[1] - self.speed[0]) * float(u_speed)
        d = np.deg2rad(self.direction[0] + (self.direction[1] - self.direction[0]) * float(u_dir))
        return np.array([speed * np.cos(d), speed * np.sin(d), 0.0])


def flight_wind(seed, spec=None, draw=None):
    """The wind of campaign flight ``seed``: the ``--wind`` text ``spec`` (:func:`quadmpc.wind.
    wind_from_spec`, its Dryden seeded by ``seed``) plus the :class:`WindDraw` ``draw``'s mean
    wind (and turbulence); None when neither is given."""
    from ..wind import ConstantWind, DrydenWind, wind_from_spec
    seed = _check_seed(seed)
    total = wind_from_spec(spec, seed=seed) if spec else None
    if draw is not None:
        mean = draw.mean(seed)
        speed = float(np.linalg.norm(mean))
        if draw.turbulence and speed > 0.0:
            turb_seed = int(np.random.SeedSequence([seed, WIND_SALT]).generate_state(1)[0])
            w = DrydenWind(mean, altitude=draw.altitude, w20=speed, seed=turb_seed)
        else:
            w = ConstantWind(mean)
        total = w if total is None else total + w
    return total


def wind_row(wind, t_final):
    """The :data:`WIND_COLUMNS` of a flight's wind (None: still air) over ``[0, t_final]`` s."""
    if wind is None:
        return dict(zip(WIND_COLUMNS, (0.0, 0.0, 0.0, 0.0)))
    ts = np.linspace(0.0, float(t_final), max(2, int(round(100 * float(t_final))) + 1))
    w = np.asarray(wind.many(ts), dtype=float)
    m = w.mean(axis=0)
    rms = float(np.sqrt(np.mean(np.sum((w - m) ** 2, axis=1))))
    return {"wind_mean_x": float(m[0]), "wind_mean_y": float(m[1]), "wind_mean_z": float(m[2]), "wind_rms": rms}
