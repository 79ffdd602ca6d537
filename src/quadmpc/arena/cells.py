"""The arena's experiments, trajectories, vehicles and cells, and the flight of one cell.

A :class:`Cell` is one experiment at one intensity on one trajectory and one vehicle (in
quadmpc's world or RotorPy's). :func:`fly_cell` flies one seeded trial of one controller in
it and returns a campaign row (:func:`quadmpc.campaign.row_columns`), so the campaign engine
(:func:`quadmpc.campaign.run_campaign` with ``flight=``) flies, stores and resumes the
arena's flights. docs/design/arena.md defines every experiment's intensity.

Units: s, m, m/s, N, N m; world frame, z up.
"""
from __future__ import annotations

import math
import os
import socket
import time
from dataclasses import dataclass, fields, replace

import numpy as np

from ..references.base import Reference, ReferenceSample

__all__ = ["Experiment", "EXPERIMENTS", "TRAJECTORIES", "VEHICLES", "WORLDS", "Cell", "cell_scenario", "fly_cell",
           "HoverReference", "random_path", "steady_window", "skip_reason", "ROTORPY_TRAJECTORY"]


@dataclass(frozen=True)
class Experiment:
    """One kind of disturbance, with an intensity parameter.

    Attributes
    ----------
    name : str
    meaning : str, what the intensity ``I`` is (one line, with its unit)
    levels : tuple of float, the intensities of the full matrix
    quick : tuple of float, those of ``--quick``
    search_max : float or None, the top of the failure search (None: not searched)
    needs_aero : bool, acts only through a vehicle's aerodynamic coefficients
    """

    name: str
    meaning: str
    levels: tuple
    quick: tuple
    search_max: float | None
    needs_aero: bool = False


FAULT_START = 1.0
"""s, when the step disturbances (force, torque, rotor loss) start: after the first second."""

EXPERIMENTS = {e.name: e for e in [
    Experiment("nominal", "no disturbance (I is ignored)", (0.0,), (0.0,), None),
    Experiment("wind", "constant wind along world x, I m/s", (2.0, 4.0, 8.0), (4.0,), 20.0, needs_aero=True),
    Experiment("dryden", "Dryden turbulence (MIL-F-8785C, 10 m altitude, no mean wind), W20 = I m/s",
               (3.0, 7.7, 15.0), (7.7,), 40.0, needs_aero=True),
    Experiment("mass", "true mass (1 + I) times the controller's", (0.1, 0.2, 0.3), (0.2,), 2.0),
    Experiment("inertia", "true inertia (1 + I) times the controller's", (0.25, 0.5, 1.0), (0.5,), 4.0),
    Experiment("thrust-coefficient", "true k_f (and k_n) (1 - I) times the controller's", (0.1, 0.2, 0.3),
               (0.2,), 0.95),
    Experiment("force", "world-x force of I m g from t = 1 s", (0.1, 0.2, 0.4), (0.2,), 1.5),
    Experiment("torque", "body-x torque of I m g l (l the arm) from t = 1 s", (0.02, 0.05, 0.1), (0.05,), 1.0),
    Experiment("rotor-loss", "motor1 gives 1 - I of its thrust and drag torque from t = 1 s",
               (0.1, 0.2, 0.3), (0.2,), 0.95),
    Experiment("delay", "every measured channel delayed I s (whole attitude steps)", (0.01, 0.02, 0.04),
               (0.02,), 0.25),
    Experiment("noise", "Table 6's observation errors times I", (0.5, 1.0, 2.0), (1.0,), 10.0),
    Experiment("aero", "the vehicle's aerodynamic coefficients times I (0: off, 1: on), plant and controller",
               (0.0, 1.0), (0.0, 1.0), None, needs_aero=True),
]}

PAPER_TRAJECTORIES = ("aggressive", "lemniscate", "acrobatic", "aggressive-disturbed")
TRAJECTORIES = PAPER_TRAJECTORIES + ("random", "hover")
"""The paper's four position scenarios (Sec. 4.2, with their own noise and force where they
have them), a seeded family of random minimum-snap paths, and hover."""
VEHICLES = ("paper", "crazyflie", "hummingbird")
WORLDS = ("quadmpc", "rotorpy")
ROTORPY_TRAJECTORY = "circle"
"""The trajectory of the RotorPy matrix: RotorPy's own ThreeDCircularTraj (radius 1 m at 1 m
height, 0.2 Hz: 1.26 m/s)."""

HOVER_POINT = (0.0, 0.0, 1.0)
HOVER_T = 6.0
RANDOM_T = 10.0
RANDOM_PATH_T = 8.0
"""s: a random path takes 8 s (its mean speed set from its length), then holds its end point."""
ROTORPY_T = 6.0
START_OFFSET = 0.05
"""m: trial seed k > 0 starts off the reference's start by up to this much per axis (seed 0
starts on it), so trials of a deterministic cell differ."""


class HoverReference(Reference):
    """Hold a point with yaw 0: every derivative zero."""

    def __init__(self, point=HOVER_POINT, duration=HOVER_T):
        self.point = np.array(point, dtype=float)
        self.duration = float(duration)

    def sample(self, t):
        z = np.zeros(3)
        return ReferenceSample(float(t), self.point.copy(), z, z.copy(), z.copy(), z.copy(), 0.0, 0.0, 0.0)

    def positions(self, ts):
        return np.tile(self.point, (len(np.atleast_1d(ts)), 1))

    def yaws(self, ts):
        return np.zeros(len(np.atleast_1d(ts)))

    def sample_many(self, ts):
        n = np.atleast_1d(ts).size
        D = np.zeros((5, n, 3))
        D[0] = self.point
        return D, np.zeros((3, n))


def random_path(seed):
    """Seeded random minimum-snap path: from (0, 0, 1) through 4 points drawn uniformly in
    [-2, 2] x [-2, 2] x [0.5, 2] m, at rest at both ends, timed to take
    :data:`RANDOM_PATH_T` s (:func:`quadmpc.references.path_reference`)."""
    from ..references.paths import path_reference
    rng = np.random.default_rng([int(seed), 0xA7E4A])
    pts = np.vstack([HOVER_POINT, rng.uniform((-2.0, -2.0, 0.5), (2.0, 2.0, 2.0), size=(4, 3))])
    first = path_reference(pts, speed=1.0)
    return path_reference(pts, speed=first.duration / RANDOM_PATH_T)


@dataclass(frozen=True)
class Cell:
    """One experiment at one intensity, on one trajectory and vehicle, in one world."""

    experiment: str
    intensity: float
    trajectory: str
    vehicle: str
    world: str = "quadmpc"
    t_final: float | None = None

    def __post_init__(self):
        if self.experiment not in EXPERIMENTS:
            raise ValueError(f"unknown experiment '{self.experiment}' (known: {', '.join(EXPERIMENTS)})")
        if self.vehicle not in VEHICLES:
            raise ValueError(f"unknown vehicle '{self.vehicle}' (known: {', '.join(VEHICLES)})")
        if self.world not in WORLDS:
            raise ValueError(f"unknown world '{self.world}' (known: {', '.join(WORLDS)})")
        known = (ROTORPY_TRAJECTORY,) if self.world == "rotorpy" else TRAJECTORIES
        if self.trajectory not in known:
            raise ValueError(f"unknown trajectory '{self.trajectory}' in the {self.world} world "
                             f"(known: {', '.join(known)})")
        if not (isinstance(self.intensity, (int, float)) and math.isfinite(self.intensity) and self.intensity >= 0):
            raise ValueError(f"{self.experiment}: intensity must be a finite number >= 0, got {self.intensity!r}")

    @property
    def id(self):
        """A name unique to the cell, also its store's scenario name and folder."""
        t = "" if self.t_final is None else f"-T{self.t_final:g}"
        return f"{self.world}-{self.vehicle}-{self.trajectory}-{self.experiment}-{self.intensity:.6g}{t}"

    def as_json(self):
        return {"id": self.id, "experiment": self.experiment, "intensity": float(self.intensity),
                "trajectory": self.trajectory, "vehicle": self.vehicle, "world": self.world,
                "t_final": duration(self)}


def duration(cell):
    """The cell's flight time, s."""
    if cell.t_final is not None:
        return float(cell.t_final)
    if cell.world == "rotorpy":
        return ROTORPY_T
    if cell.trajectory == "hover":
        return HOVER_T
    if cell.trajectory == "random":
        return RANDOM_T
    from ..scenarios import SCENARIOS
    return float(SCENARIOS[cell.trajectory].t_final)


def steady_window(cell):
    """The steady part of a flight: its second half, (T/2, T) s."""
    T = duration(cell)
    return (T / 2.0, T)


OFF_START = ("aggressive", "aggressive-disturbed", "acrobatic")
PAPER_ENVELOPE = 10.0
"""m: the tube of the paper's trajectories that start off their reference (Eq. 45 3.6 m away,
Eq. 47 at 10.7 m/s from rest), so a tighter tube would fail every controller at the start: the
campaigns' tube."""


def cell_envelope(cell, envelope):
    """The tube a cell's flights must stay in (m): ``envelope``, or on the trajectories of
    :data:`OFF_START` the larger of it and :data:`PAPER_ENVELOPE`."""
    if cell.world == "quadmpc" and cell.trajectory in OFF_START and envelope is not None:
        return max(float(envelope), PAPER_ENVELOPE)
    return envelope


def nominal_vehicle(name):
    from ..vehicle import get_vehicle
    return get_vehicle(name)


def skip_reason(cell):
    """Why a cell is not flown (None: it is): an aerodynamic experiment on a vehicle without
    aerodynamic coefficients has no effect."""
    exp = EXPERIMENTS[cell.experiment]
    if exp.needs_aero and cell.world == "quadmpc" and not nominal_vehicle(cell.vehicle).has_aero:
        return f"no effect: vehicle '{cell.vehicle}' has no aerodynamic coefficients"
    return None


def _ref_factory(cell):
    import functools
    if cell.trajectory in ("hover", ROTORPY_TRAJECTORY):
        # a RotorPy cell flies RotorPy's own trajectory (_fly_rotorpy); its stored scenario's
        # reference only serves the engine's warm-up flight in quadmpc's loop
        return functools.partial(HoverReference, HOVER_POINT, duration(cell))
    if cell.trajectory == "random":
        return functools.partial(random_path, 0)
    from ..scenarios import SCENARIOS
    return SCENARIOS[cell.trajectory].make_reference


def cell_scenario(cell):
    """The :class:`~quadmpc.scenarios.Scenario` the campaign engine stores the cell as: its
    name is the cell's id, its windows the whole flight and the steady part."""
    from ..scenarios import SCENARIOS, Scenario
    from ..sensors import NO_NOISE
    T = duration(cell)
    windows = ((0.0, T), steady_window(cell))
    if cell.world == "quadmpc" and cell.trajectory in SCENARIOS:
        base = SCENARIOS[cell.trajectory]
        return replace(base, name=cell.id, t_final=T, windows=windows, paper={}, table="")
    p0 = HOVER_POINT
    return Scenario(cell.id, cell.id, "arena", _ref_factory(cell), p0, T, windows, (), noise=NO_NOISE)


def _scaled_aero(vehicle, k):
    from ..vehicle import AERO_FIELDS
    return replace(vehicle, **{f: getattr(vehicle, f) * k for f in AERO_FIELDS})


def cell_world(cell, nominal):
    """(true vehicle, controller's vehicle, wind, Disturbance or None, faults, noise scale or None)."""
    from ..plant import Disturbance, constant_force_window
    I = float(cell.intensity)
    e = cell.experiment
    true, ctrl = nominal, nominal
    wind, dist, faults, noise = None, None, (), None
    T = duration(cell)
    if e == "wind":
        from ..wind import ConstantWind
        wind = ConstantWind((I, 0.0, 0.0))
    elif e == "dryden":
        wind = "dryden"          # seeded per trial, see fly_cell
    elif e == "mass":
        true = replace(nominal, mass=nominal.mass * (1.0 + I))
    elif e == "inertia":
        J = np.array(nominal.J) * (1.0 + I)
        true = replace(nominal, J=tuple(map(tuple, J)))
    elif e == "thrust-coefficient":
        true = replace(nominal, k_f=nominal.k_f * (1.0 - I), k_n=nominal.k_n * (1.0 - I))
    elif e == "force":
        dist = Disturbance(force_W=constant_force_window((I * nominal.mass * 9.81, 0.0, 0.0), FAULT_START, 1e9))
    elif e == "torque":
        dist = Disturbance(torque_B=constant_force_window((I * nominal.mass * 9.81 * nominal.arm, 0.0, 0.0),
                                                          FAULT_START, 1e9))
    elif e == "rotor-loss":
        if I > 0:
            faults = (f"motor1:weak={max(1.0 - I, 0.0):.6g}@{FAULT_START:g}",) if I < 1 else \
                (f"motor1:off@{FAULT_START:g}",)
    elif e == "delay":
        from ..interfaces import CHANNELS
        if I > 0:
            faults = tuple(f"{c}:delayed={I:.6g}@0" for c in CHANNELS)
    elif e == "noise":
        noise = I
    elif e == "aero":
        true = ctrl = _scaled_aero(nominal, I)
    if T <= FAULT_START and e in ("force", "torque", "rotor-loss"):
        pass   # a flight shorter than the onset flies undisturbed; the cell says what it is
    return true, ctrl, wind, dist, faults, noise


def _blank_row(sc, controller, seed):
    from ..campaign.store import row_columns, window_labels
    row = dict.fromkeys(name for name, _ in row_columns(window_labels(sc)))
    row.update(scenario=sc.name, controller=str(controller), seed=int(seed), status="error: not flown", success=0)
    return row


def _start_offset(seed):
    if int(seed) == 0:
        return np.zeros(3)
    return np.random.default_rng([int(seed), 0x0FF5E7]).uniform(-START_OFFSET, START_OFFSET, 3)


def fly_cell(scenario, controller, seed, *, cell, faults=(), envelope=2.0, vehicle=None):
    """Fly trial ``seed`` of ``controller`` in ``cell``; one campaign row (the engine's
    flight function: ``functools.partial(fly_cell, cell=cell)``).

    The seed draws the trial's start offset (:data:`START_OFFSET`), its observation errors,
    its Dryden realisation and, on the ``random`` trajectory, its path. ``faults`` are added
    to the cell's own. Never raises: an exception becomes the status ``"error: ..."``.
    """
    from ..campaign.store import result_fields
    wall0 = time.perf_counter()
    sc = scenario
    row = _blank_row(sc, controller, seed)
    try:
        nominal = nominal_vehicle(cell.vehicle)
        true, ctrl_vehicle, wind, dist, cell_faults, noise_scale = cell_world(cell, nominal)
        row.update(mass_error=true.mass / ctrl_vehicle.mass - 1.0, k_f_error=true.k_f / ctrl_vehicle.k_f - 1.0)
        for i, a in enumerate("xyz"):
            row[f"inertia_error_{a}"] = float(np.array(true.J)[i, i] / np.array(ctrl_vehicle.J)[i, i] - 1.0)
        if cell.world == "rotorpy":
            row.update(_fly_rotorpy(cell, sc, controller, seed, true, ctrl_vehicle, wind, envelope))
        else:
            row.update(_fly_quadmpc(cell, sc, controller, seed, true=true, ctrl_vehicle=ctrl_vehicle, wind=wind,
                                    dist=dist, faults=tuple(cell_faults) + tuple(str(f) for f in faults),
                                    noise_scale=noise_scale, envelope=envelope, result_fields=result_fields))
    except Exception as e:  # noqa: BLE001 - a flight never takes the arena down: its row says what happened
        row.update(status=f"error: {type(e).__name__}: {e}", success=0)
    row.update(wall_s=time.perf_counter() - wall0, finished_at=time.time(),
               worker=f"{socket.gethostname()}:{os.getpid()}")
    return row


def _fly_quadmpc(cell, sc, controller, seed, *, true, ctrl_vehicle, wind, dist, faults, noise_scale, envelope,
                 result_fields):
    from ..scenarios import run_scenario, scenario_controller
    from ..sim import SimConfig
    from ..sensors import TABLE6
    from ..interfaces import ObservationNoise
    flown = sc
    if cell.trajectory == "random":
        flown = replace(flown, make_reference=_random_factory(seed))
    if noise_scale is not None:
        flown = replace(flown, noise=ObservationNoise(**{f.name: getattr(TABLE6, f.name) * noise_scale
                                                         for f in fields(ObservationNoise)}))
    # the paper's scenarios keep their own start (Eq. 45 starts 3.6 m off its reference), the others
    # start on the reference's first point
    start = flown.p0 if cell.trajectory in PAPER_TRAJECTORIES else flown.make_reference().sample(0.0).p
    flown = replace(flown, p0=tuple(float(x) for x in np.asarray(start, float) + _start_offset(seed)))
    if wind == "dryden":
        from ..wind import DrydenWind
        wind = DrydenWind((0.0, 0.0, 0.0), 10.0, float(cell.intensity), airspeed=1.0, seed=int(seed))
    cfg = SimConfig(t_final=sc.t_final, envelope=envelope)
    ctrl = scenario_controller(flown, str(controller), ctrl_vehicle)
    r = run_scenario(flown, ctrl, seed=int(seed), vehicle=true, controller_vehicle=ctrl_vehicle, config=cfg,
                     faults=faults, wind=wind, disturbance=dist)
    return result_fields(r, cfg.dt_attitude)


def _random_factory(seed):
    import functools
    return functools.partial(random_path, int(seed))


def _fly_rotorpy(cell, sc, controller, seed, true, ctrl_vehicle, wind, envelope):
    """One trial in RotorPy's world (Multirotor with aerodynamics on) through
    :class:`quadmpc.integrations.rotorpy.RotorPyController`."""
    from rotorpy.environments import Environment
    from rotorpy.trajectories.circular_traj import ThreeDCircularTraj
    from rotorpy.vehicles.multirotor import Multirotor
    from rotorpy.wind.default_winds import ConstantWind as RPWind, NoWind

    from ..campaign.store import finite_or_none, mse_column
    from ..integrations.rotorpy import RotorPyController
    from ..metrics import format_window, window_mse
    from ..vehicle import rotorpy_params
    params = dict(rotorpy_params(cell.vehicle))
    plant = dict(params)
    if cell.experiment == "mass":
        plant["mass"] = params["mass"] * (1.0 + float(cell.intensity))
    elif cell.experiment not in ("nominal", "wind"):
        raise ValueError(f"the RotorPy matrix flies nominal, wind and mass only, not {cell.experiment}")
    traj = ThreeDCircularTraj(center=np.array([0.0, 0.0, 1.0]), radius=np.array([1.0, 1.0, 0.0]),
                              freq=np.array([0.2, 0.2, 0.0]))
    hover = math.sqrt(plant["mass"] * 9.81 / (4.0 * plant["k_eta"]))
    x0 = {"x": np.array(traj.update(0.0)["x"], float) + _start_offset(seed), "v": np.zeros(3),
          "q": np.array([0.0, 0.0, 0.0, 1.0]), "w": np.zeros(3), "wind": np.zeros(3),
          "rotor_speeds": np.full(4, hover)}
    ctrl = RotorPyController(params, controller=str(controller), trajectory=traj)
    w = RPWind(float(cell.intensity), 0.0, 0.0) if cell.experiment == "wind" else NoWind()
    env = Environment(vehicle=Multirotor(plant, initial_state=x0, aero=True), controller=ctrl, trajectory=traj,
                      wind_profile=w, sim_rate=100)
    res = env.run(t_final=sc.t_final, terminate=False, plot=False, animate_bool=False, verbose=False)
    t = np.asarray(res["time"], float)
    err = np.asarray(res["state"]["x"], float) - np.asarray(res["flat"]["x"], float)
    dist = np.linalg.norm(err, axis=1)
    bad = ~np.isfinite(dist) | (dist > (envelope if envelope is not None else np.inf))
    if bad.any():
        k = int(np.argmax(bad))
        status = f"lost at t={t[k]:.2f} s: position error {dist[k]:.3g} m"
    else:
        status = "ok"
    out = {"status": status, "success": int(status == "ok"), "t_end": float(t[-1])}
    for w0, w1 in sc.windows:
        m = window_mse(t, err, w0, w1)
        for i, a in enumerate("xyz"):
            out[mse_column(format_window((w0, w1)), a)] = None if m is None else finite_or_none(m[i])
    for i, a in enumerate("xyz"):
        out[f"max_error_{a}"] = finite_or_none(np.nanmax(np.abs(err[:, i])))
        out[f"rmse_{a}"] = finite_or_none(np.sqrt(np.nanmean(err[:, i] ** 2)))
    mpc = getattr(getattr(ctrl, "controller", None), "mpc", None)
    out["mpc_failures"] = int(getattr(mpc, "n_failures", 0) or 0)
    out["saturation_s"] = None
    return out
