"""What an episode flies: the task built from ``reset(options=...)``.

The option names are the command line's where it has one (``scenario``, ``waypoints``,
``start``, ``vehicle``); the others name the :func:`quadmpc.sim.simulate` argument they set
(``reference``, ``x0``, ``t_final``, ``noise``, ``disturbance``, ``wind``), and ``aero`` is
``quadmpc run --aero`` as a bool (True by default: the vehicle's aerodynamics, if it has them). :func:`build_task` checks
them and says in one line what is wrong (ValueError).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..plant import NO_DISTURBANCE, STATE_SIZE, Disturbance, constant_force_window, make_state
from ..references import Reference, ReferenceSample, load_waypoints_csv
from ..sensors import NO_NOISE, ObservationNoise
from ..so3 import exp_so3, quat_to_rot, rot_to_quat
from ..vehicle import PAPER, Vehicle, load_vehicle

__all__ = ["Task", "StartSpread", "HoverReference", "TASK_OPTIONS", "build_task", "HOVER_POINT",
           "HOVER_DURATION", "HOVER_SPREAD"]

TASK_OPTIONS = ("scenario", "waypoints", "start", "reference", "vehicle", "x0", "t_final", "noise",
                "disturbance", "faults", "sensor_seed", "wind", "aero")
"""The keys ``reset(options=...)`` accepts; any other is an error that names it."""

HOVER_POINT = (0.0, 0.0, 1.0)
"""m: where ``quadmpc/Hover-v0`` holds, world frame, z up."""

HOVER_DURATION = 5.0
"""s: the length of a ``quadmpc/Hover-v0`` episode."""


class HoverReference(Reference):
    """A fixed point and yaw: every derivative zero.

    Parameters
    ----------
    p : (3,) m, world frame
    yaw : float, rad
    duration : float, s
    """

    def __init__(self, p=HOVER_POINT, yaw=0.0, duration=HOVER_DURATION):
        self.p = np.array(p, dtype=float).reshape(3)
        self.yaw = float(yaw)
        self.duration = float(duration)
        if not (np.all(np.isfinite(self.p)) and np.isfinite(self.yaw) and self.duration > 0.0):
            raise ValueError(f"hover reference: need a finite point and yaw and a positive duration, got "
                             f"{self.p.tolist()}, {self.yaw}, {self.duration}")

    def sample(self, t):
        z = np.zeros(3)
        return ReferenceSample(float(t), self.p.copy(), z, z.copy(), z.copy(), z.copy(), self.yaw, 0.0, 0.0)

    def positions(self, ts):
        return np.tile(self.p, (np.atleast_1d(ts).size, 1))

    def yaws(self, ts):
        return np.full(np.atleast_1d(ts).size, self.yaw)

    def sample_many(self, ts):
        n = np.atleast_1d(ts).size
        D = np.zeros((5, n, 3))
        D[0] = self.p
        Y = np.zeros((3, n))
        Y[0] = self.yaw
        return D, Y


@dataclass(frozen=True)
class StartSpread:
    """A random start around the task's initial state, drawn from ``env.np_random`` at reset.

    Each entry is drawn uniformly within +-amplitude per axis; the attitude as a rotation
    vector in the body frame (``R0 exp(hat(delta))``). Motor speeds stay as they are.

    Attributes
    ----------
    position : float, m
    velocity : float, m/s
    attitude : float, rad
    rate : float, rad/s
    """

    position: float = 0.0
    velocity: float = 0.0
    attitude: float = 0.0
    rate: float = 0.0

    def __post_init__(self):
        for k in ("position", "velocity", "attitude", "rate"):
            v = getattr(self, k)
            if not (np.isfinite(v) and v >= 0.0):
                raise ValueError(f"start spread {k}: must be a finite amplitude >= 0, got {v}")

    @property
    def is_zero(self):
        return not any((self.position, self.velocity, self.attitude, self.rate))

    def draw(self, x0, rng):
        """``x0`` moved by one draw of 12 uniforms from ``rng`` (p, v, attitude, rates, in that order)."""
        e = rng.uniform(-1.0, 1.0, size=12)
        x = np.array(x0, dtype=float)
        x[0:3] += self.position * e[0:3]
        x[3:6] += self.velocity * e[3:6]
        x[6:10] = rot_to_quat(quat_to_rot(x[6:10]) @ exp_so3(self.attitude * e[6:9]))
        x[10:13] += self.rate * e[9:12]
        return x


HOVER_SPREAD = StartSpread(position=0.5, velocity=0.5, attitude=0.2, rate=0.5)
"""The random start of ``quadmpc/Hover-v0``: within 0.5 m, 0.5 m/s, 0.2 rad, 0.5 rad/s."""


@dataclass(frozen=True)
class Task:
    """One episode's flight.

    Attributes
    ----------
    name : str
        The scenario's name, the waypoint file's stem, "hover" or "reference".
    reference : a position reference (``sample``, ``positions``, ``sample_many``)
    vehicle : Vehicle
        The true vehicle (and the nominal one an expert builds its controller for).
    x0 : ndarray, shape (17,)
        The initial state before the start spread.
    t_final : float, s
    noise : ObservationNoise
    disturbance : Disturbance
    mpc_overrides : dict
        The scenario's MPCSettings fields (the acrobatic loop plans inverted flight), for an expert.
    sensor_seed : int or None
        Take the sensor's uniforms from ``rng_streams(sensor_seed, 1)[0]``, the stream
        :func:`quadmpc.sim.simulate` uses for ``seed=sensor_seed``; None: from ``env.np_random``.
    faults : tuple of Fault
        Injected faults (:mod:`quadmpc.faults`, times from the episode's start), as
        ``simulate(faults=...)``: the same sensor and motor faults, in the kernel's tables.
    wind : Wind or None
        The wind (:mod:`quadmpc.wind`), as ``simulate(wind=...)``: it acts through the vehicle's
        aerodynamic terms only.
    """

    name: str
    reference: object
    vehicle: Vehicle
    x0: np.ndarray
    t_final: float
    noise: ObservationNoise = NO_NOISE
    disturbance: Disturbance = NO_DISTURBANCE
    mpc_overrides: dict = field(default_factory=dict)
    sensor_seed: int | None = None
    faults: tuple = ()
    wind: object = None


def _start(text, what):
    try:
        p = np.array([float(v) for v in text.split(",")]) if isinstance(text, str) else np.asarray(text, float)
    except (TypeError, ValueError):
        raise ValueError(f"options['{what}']: expected x,y,z in metres, got {text!r}") from None
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"options['{what}']: expected three finite numbers x,y,z (m), got {text!r}")
    return p


def _vehicle(value):
    if value is None:
        return PAPER
    if isinstance(value, Vehicle):
        return value
    if isinstance(value, (str, Path)):
        return load_vehicle(value)
    raise ValueError(f"options['vehicle']: expected a Vehicle or a TOML file, got {type(value).__name__}")


def build_task(options):
    """The :class:`Task` of ``options`` (a mapping with keys of :data:`TASK_OPTIONS`).

    Exactly one of ``scenario`` (a name of :data:`quadmpc.scenarios.SCENARIOS` with a position
    reference), ``waypoints`` (a CSV file, as ``quadmpc run --waypoints``) and ``reference`` (an
    object with ``sample``, ``positions`` and ``sample_many``) gives the reference; none: the
    hover task. Raises ValueError naming the option for anything wrong.
    """
    options = dict(options or {})
    unknown = sorted(set(options) - set(TASK_OPTIONS))
    if unknown:
        raise ValueError(f"options: unknown key '{unknown[0]}' (known: {', '.join(TASK_OPTIONS)})")
    given = [k for k in ("scenario", "waypoints", "reference") if options.get(k) is not None]
    if len(given) > 1:
        raise ValueError(f"options: give one of 'scenario', 'waypoints', 'reference', got {' and '.join(given)}")
    vehicle = _vehicle(options.get("vehicle"))
    noise, disturbance, overrides = NO_NOISE, NO_DISTURBANCE, {}
    start = None
    if options.get("start") is not None:
        if not options.get("waypoints"):
            raise ValueError("options['start'] applies to 'waypoints' tasks only (as quadmpc run --start)")
        start = _start(options["start"], "start")
    if options.get("scenario") is not None:
        from ..scenarios import get_scenario
        sc = get_scenario(options["scenario"])      # unknown name: ValueError listing the known ones
        if sc.attitude_only:
            raise ValueError(f"options['scenario']: '{sc.name}' is an attitude test (Sec. 4.1, Eq. 44) without a "
                             "position reference; the environment tracks positions")
        name, reference, t_final = sc.name, sc.make_reference(), float(sc.t_final)
        p0 = np.array(sc.p0, dtype=float)
        noise = sc.noise
        if sc.force is not None:
            disturbance = Disturbance(force_W=constant_force_window(*sc.force))
        overrides = dict(sc.mpc_overrides)
    elif options.get("waypoints") is not None:
        path = options["waypoints"]
        reference = load_waypoints_csv(path)        # InvalidReferenceError (a ValueError) names file and line
        if reference.duration <= 0.0:
            raise ValueError(f"{path}: the waypoints span no time (last t = {reference.duration:g} s)")
        name, t_final = Path(path).stem, float(reference.duration)
        p0 = start if start is not None else np.asarray(reference.positions([0.0]), float)[0]
    elif options.get("reference") is not None:
        reference = options["reference"]
        for attr in ("sample", "positions", "sample_many"):
            if not callable(getattr(reference, attr, None)):
                raise ValueError(f"options['reference']: a position reference needs {attr}() "
                                 f"(quadmpc.references.Reference), {type(reference).__name__} has none")
        name = "reference"
        t_final = float(getattr(reference, "duration", np.nan))
        p0 = np.asarray(reference.positions([0.0]), float)[0]
    else:
        name, reference, t_final = "hover", HoverReference(), HOVER_DURATION
        p0 = np.array(HOVER_POINT)
    if options.get("t_final") is not None:
        t_final = float(options["t_final"])
    if not (np.isfinite(t_final) and t_final > 0.0):
        raise ValueError(f"options['t_final']: the episode needs a positive finite duration (s), got {t_final}")
    x0 = make_state(p=p0, vehicle=vehicle)
    if options.get("x0") is not None:
        x0 = np.array(options["x0"], dtype=float)
        if x0.shape != (STATE_SIZE,) or not np.all(np.isfinite(x0)):
            raise ValueError(f"options['x0']: expected {STATE_SIZE} finite numbers (quadmpc.plant layout), "
                             f"got shape {x0.shape}")
    if "noise" in options:
        noise = options["noise"] if options["noise"] is not None else NO_NOISE
        if not isinstance(noise, ObservationNoise):
            raise ValueError(f"options['noise']: expected a quadmpc.sensors.ObservationNoise, "
                             f"got {type(noise).__name__}")
    if "disturbance" in options:
        disturbance = options["disturbance"] if options["disturbance"] is not None else NO_DISTURBANCE
        if not isinstance(disturbance, Disturbance):
            raise ValueError(f"options['disturbance']: expected a quadmpc.plant.Disturbance, "
                             f"got {type(disturbance).__name__}")
    faults = ()
    if options.get("faults") is not None:   # as simulate(faults=...): the same strings, the same tables
        from ..faults import FaultError, parse_faults
        specs = options["faults"]
        specs = [specs] if isinstance(specs, str) else specs
        try:
            faults = parse_faults(specs, t_final)
        except (FaultError, TypeError, AttributeError) as e:
            raise ValueError(f"options['faults']: {e}") from None
    seed = options.get("sensor_seed")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0):
        raise ValueError(f"options['sensor_seed']: expected an integer >= 0 (simulate's seed), got {seed!r}")
    aero = options.get("aero", True)
    if not isinstance(aero, (bool, np.bool_)):
        raise ValueError(f"options['aero']: expected True or False (the vehicle's aerodynamic terms), got {aero!r}")
    if not aero and vehicle.has_aero:
        from ..vehicle import AERO_FIELDS
        vehicle = vehicle.with_(**{f: 0.0 for f in AERO_FIELDS})
    wind = options.get("wind")
    if isinstance(wind, str):     # quadmpc run --wind's text, its Dryden seeded by sensor_seed (else 0)
        from ..wind import wind_from_spec
        wind = wind_from_spec(wind, seed=0 if seed is None else int(seed))   # ValueError names the text
    elif wind is not None and not callable(getattr(wind, "many", None)) and not callable(wind):
        raise ValueError(f"options['wind']: expected a quadmpc.wind wind, a --wind text or None, "
                         f"got {type(wind).__name__}")
    if wind is not None and not vehicle.has_aero:
        import warnings
        warnings.warn(f"options['wind']: no effect on vehicle {vehicle.name!r}: "
                      + ("its aerodynamics are off" if not aero else "it has no aerodynamic coefficients"),
                      stacklevel=3)
        wind = None
    return Task(name, reference, vehicle, x0, t_final, noise, disturbance, overrides,
                None if seed is None else int(seed), tuple(faults), wind)
