"""Vehicle parameters (Table 1) and the mixer of Eqs. (3)-(4).

Motor speeds are in RPM everywhere in quadmpc, because Table 1 gives ``k_f`` and
``k_n`` per RPM^2; the flight log keeps RPM too.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from importlib import resources
from pathlib import Path

import numpy as np

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = ["Vehicle", "VehicleError", "PAPER", "EGO_PLANNER", "CRAZYFLIE", "HUMMINGBIRD", "PRESETS",
           "PRESET_SOURCES", "get_vehicle", "load_vehicle", "vehicle_from_dict", "vehicle_from_rotorpy",
           "rotorpy_params", "mixer_matrix", "AERO_FIELDS", "plus_layout", "x_layout", "G", "RAD_S_TO_RPM"]

G = 9.81
"""Gravitational acceleration (m/s^2), Sec. 2 with the world z axis up."""


class VehicleError(ValueError):
    """An invalid vehicle parameter; the message names the parameter."""


def plus_layout(arm):
    """Rotor positions and spin signs of the '+' frame of Figure 1 and Eq. (4).

    Motor 1 on +x, 2 on +y, 3 on -x, 4 on -y. ``spin = +1`` means the rotor turns
    counter-clockwise seen from above, so its drag torque on the body is
    ``-k_n omega^2`` about z_b: motors 1 and 3, as the signs of Eq. (4)'s third row say.
    """
    pos = ((arm, 0.0, 0.0), (0.0, arm, 0.0), (-arm, 0.0, 0.0), (0.0, -arm, 0.0))
    return pos, (1, -1, 1, -1)


def x_layout(arm):
    """An 'x' frame with the arms at 45 degrees: motors front-left, front-right... in turn.

    Motor 1 at (+,+)/sqrt2 (CCW), 2 at (-,+) (CW), 3 at (-,-) (CCW), 4 at (+,-) (CW).
    """
    a = arm / math.sqrt(2.0)
    pos = ((a, a, 0.0), (-a, a, 0.0), (-a, -a, 0.0), (a, -a, 0.0))
    return pos, (1, -1, 1, -1)


AERO_FIELDS = ("c_Dx", "c_Dy", "c_Dz", "k_d", "k_z", "k_h", "k_flap")
"""The aerodynamic coefficients of :class:`Vehicle` (all 0: no aerodynamics)."""


def _as_tuple3x3(J):
    J = np.asarray(J, dtype=float)
    if J.shape == (3,):
        J = np.diag(J)
    if J.shape != (3, 3):
        raise VehicleError(f"J: expected 3 values (diagonal) or a 3x3 matrix, got shape {J.shape}")
    return tuple(tuple(float(x) for x in row) for row in J)


@dataclass(frozen=True)
class Vehicle:
    """A quadrotor's rigid-body, motor and geometry parameters, validated on creation.

    Attributes
    ----------
    mass : float
        m, kg (Table 1).
    J : tuple of tuples
        Inertia tensor in the body frame, kg m^2 (Table 1), symmetric positive definite.
    k_f : float
        Thrust coefficient, N/RPM^2: f_i = k_f omega_i^2 (Eq. 1).
    k_n : float
        Drag-torque coefficient, N m/RPM^2: n_i = k_n omega_i^2 (Eq. 1).
    k_m : float
        Motor response rate, 1/s: omega_dot = k_m (omega_cmd - omega) (Eq. 1 read as
        first order, docs/design/plant-and-vehicle.md "Motor model").
    arm : float
        l, distance from a rotor axis to the centre of mass, m (Eq. 4).
    omega_min, omega_max : float
        Motor speed limits, RPM (Eq. 2 and Eq. 43).
    rotor_positions : tuple
        Rotor positions in the body frame, m; ``None`` gives the '+' frame of Figure 1.
    rotor_spins : tuple
        +1 for a counter-clockwise rotor (drag torque -k_n omega^2 about z_b), -1 otherwise.
    name : str
        A label for logs and reports.
    c_Dx, c_Dy, c_Dz : float
        Parasitic drag coefficients along the body axes, N/(m/s)^2: the frame's drag is
        ``-|v_a| diag(c_Dx, c_Dy, c_Dz) v_a`` at the centre of mass, ``v_a`` the body-frame
        airspeed (docs/design/aerodynamics-and-wind.md "Aerodynamics and wind"). 0 by default, as every coefficient below.
    k_d, k_z : float
        Rotor drag (H force) coefficients, N/(m/s)/RPM: rotor i feels
        ``-omega_i diag(k_d, k_d, k_z) u_i`` at its hub, ``u_i`` the hub's body-frame airspeed.
    k_h : float
        Translational lift coefficient, N/(m/s)^2: rotor i's thrust gains
        ``k_h (u_ix^2 + u_iy^2)`` along z_b.
    k_flap : float
        Blade-flapping moment coefficient, N m/(m/s)/RPM: rotor i adds the moment
        ``-k_flap omega_i (u_i x z_b)``.
    """

    mass: float = 0.98
    J: tuple = ((2.64e-3, 0.0, 0.0), (0.0, 2.64e-3, 0.0), (0.0, 0.0, 4.96e-3))
    k_f: float = 8.98132e-9
    k_n: float = 1.1694e-10
    k_m: float = 10.0
    arm: float = 0.26
    omega_min: float = 1200.0
    omega_max: float = 42000.0
    rotor_positions: tuple | None = None
    rotor_spins: tuple = (1, -1, 1, -1)
    name: str = "paper"
    c_Dx: float = 0.0
    c_Dy: float = 0.0
    c_Dz: float = 0.0
    k_d: float = 0.0
    k_z: float = 0.0
    k_h: float = 0.0
    k_flap: float = 0.0
    _J: np.ndarray = field(init=False, repr=False, compare=False)
    _J_inv: np.ndarray = field(init=False, repr=False, compare=False)
    _D: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 - frozen dataclass
        set_("J", _as_tuple3x3(self.J))
        if self.rotor_positions is None:
            set_("rotor_positions", plus_layout(self.arm)[0])
        for name in ("mass", "k_f", "k_n", "k_m", "arm", "omega_min", "omega_max") + AERO_FIELDS:
            val = getattr(self, name)
            if isinstance(val, bool) or not isinstance(val, (int, float)):
                raise VehicleError(f"{name}: expected a number, got {val!r}")
            if not math.isfinite(val):
                raise VehicleError(f"{name}: must be finite, got {val}")
            set_(name, float(val))
        for name in ("mass", "k_f", "k_n", "k_m", "arm", "omega_max"):
            if getattr(self, name) <= 0.0:
                raise VehicleError(f"{name}: must be positive, got {getattr(self, name)}")
        for name in ("omega_min",) + AERO_FIELDS:
            if getattr(self, name) < 0.0:
                raise VehicleError(f"{name}: must be >= 0, got {getattr(self, name)}")
        if self.omega_min >= self.omega_max:
            raise VehicleError(f"omega_min ({self.omega_min}) must be < omega_max ({self.omega_max})")
        J = np.array(self.J)
        if not np.all(np.isfinite(J)):
            raise VehicleError("J: must be finite")
        if not np.allclose(J, J.T, rtol=1e-9, atol=1e-15):
            raise VehicleError("J: must be symmetric")
        if np.min(np.linalg.eigvalsh(J)) <= 0.0:
            raise VehicleError("J: must be positive definite")
        pos = np.asarray(self.rotor_positions, dtype=float)
        if pos.shape != (4, 3) or not np.all(np.isfinite(pos)):
            raise VehicleError(f"rotor_positions: expected 4 finite (x, y, z) rows, got {self.rotor_positions!r}")
        if len(self.rotor_spins) != 4 or any(s not in (1, -1) for s in self.rotor_spins):
            raise VehicleError(f"rotor_spins: expected four values of +1 or -1, got {self.rotor_spins!r}")
        set_("rotor_positions", tuple(tuple(float(c) for c in r) for r in pos))
        set_("rotor_spins", tuple(int(s) for s in self.rotor_spins))
        D = _mixer(pos, self.rotor_spins, self.k_f, self.k_n)
        Dn = D / np.linalg.norm(D, axis=1, keepdims=True)  # rows scaled: units differ by 1e2
        if np.linalg.cond(Dn) > 1e8:
            raise VehicleError("rotor_positions: the layout cannot produce independent thrust and torques")
        set_("_J", J)
        set_("_J_inv", np.linalg.inv(J))
        set_("_D", D)

    # Derived quantities -------------------------------------------------------
    @property
    def inertia(self):
        """J as a 3x3 array, kg m^2."""
        return self._J

    @property
    def inertia_inv(self):
        return self._J_inv

    @property
    def mixer(self):
        """D of Eq. (3): maps squared speeds (RPM^2) to [tau_x, tau_y, tau_z, T] (N m, N)."""
        return self._D

    @property
    def has_aero(self):
        """Whether any aerodynamic coefficient (:data:`AERO_FIELDS`) is non-zero: only then do
        airspeed and wind enter the plant."""
        return any(getattr(self, name) != 0.0 for name in AERO_FIELDS)

    @property
    def thrust_min(self):
        """Smallest total thrust, N: 4 k_f omega_min^2."""
        return 4.0 * self.k_f * self.omega_min ** 2

    @property
    def thrust_max(self):
        """Largest total thrust, N: 4 k_f omega_max^2."""
        return 4.0 * self.k_f * self.omega_max ** 2

    @property
    def hover_rpm(self):
        """Speed at which four equal rotors carry the weight, RPM."""
        return math.sqrt(self.mass * G / (4.0 * self.k_f))

    @property
    def thrust_to_weight(self):
        """Largest total thrust over the weight, T_max / (m g), dimensionless."""
        return self.thrust_max / (self.mass * G)

    @property
    def motor_time_constant(self):
        """Time constant of the first-order motors, 1 / k_m, s."""
        return 1.0 / self.k_m

    def with_(self, **changes):
        """A copy with some parameters changed (validated again)."""
        if changes.get("arm") is not None and "rotor_positions" not in changes:
            # keep the layout's shape, scaled to the new arm
            scale = changes["arm"] / self.arm
            changes["rotor_positions"] = tuple(tuple(c * scale for c in r) for r in self.rotor_positions)
        return replace(self, **changes)


def _mixer(pos, spins, k_f, k_n):
    """D of Eq. (3) from the geometry: tau_i = r_i x (0, 0, k_f w^2) - spin_i k_n w^2 z_b."""
    D = np.zeros((4, 4))
    for i, (r, s) in enumerate(zip(pos, spins)):
        D[0, i] = r[1] * k_f           # (r x f z_b)_x = y f
        D[1, i] = -r[0] * k_f          # (r x f z_b)_y = -x f
        D[2, i] = -s * k_n             # rotor drag reacts against the spin
        D[3, i] = k_f
    return D


def mixer_matrix(vehicle):
    """D of Eqs. (3)-(4) for ``vehicle``."""
    return vehicle.mixer


PAPER = Vehicle()
"""Table 1 of the paper. omega_min = 1200 RPM, from the simulator of reference [28]
that Table 1 comes from (the paper gives none; docs/design/plant-and-vehicle.md "omega_min")."""

EGO_PLANNER = Vehicle(k_m=30.0, omega_min=1200.0, omega_max=35000.0, name="ego-planner")
"""The simulator of reference [28]: Table 1's body, motors with a 1/30 s lag, 1200-35000 RPM."""

_TOML_KEYS = {f.name for f in fields(Vehicle) if not f.name.startswith("_")} | {"preset", "layout"}


def vehicle_from_dict(data, source="vehicle"):
    """Build a :class:`Vehicle` from a mapping (a parsed TOML file).

    Keys are the :class:`Vehicle` fields, plus ``preset`` (a name of :data:`PRESETS`
    to start from) and ``layout`` ("+" or "x", rotor positions from ``arm``).
    """
    data = dict(data)
    for key in data:
        if key not in _TOML_KEYS:
            raise VehicleError(f"{source}: unknown key '{key}' (known: {', '.join(sorted(_TOML_KEYS))})")
    preset = data.pop("preset", "paper")
    if not isinstance(preset, str) or preset not in PRESETS:
        raise VehicleError(f"{source}: unknown preset '{preset}' (known: {', '.join(PRESETS)})")
    base = PRESETS[preset]
    layout = data.pop("layout", None)
    if "name" in data and not isinstance(data["name"], str):
        raise VehicleError(f"{source}: name: expected a string, got {data['name']!r}")
    arm = data.get("arm", base.arm)
    if layout is not None:
        if layout == "+":
            data.setdefault("rotor_positions", plus_layout(arm)[0])
        elif layout == "x":
            data.setdefault("rotor_positions", x_layout(arm)[0])
        else:
            raise VehicleError(f"{source}: layout: expected '+' or 'x', got {layout!r}")
    try:
        if "arm" in data and "rotor_positions" not in data:
            data["rotor_positions"] = tuple(tuple(c * arm / base.arm for c in r) for r in base.rotor_positions)
        return replace(base, **data)
    except VehicleError as e:
        raise VehicleError(f"{source}: {e}") from None
    except (TypeError, ValueError) as e:
        raise VehicleError(f"{source}: {e}") from None


def load_vehicle(path):
    """Read a vehicle from a TOML file; any problem raises :class:`VehicleError` naming it."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise VehicleError(f"{path}: cannot read ({e.strerror or e})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise VehicleError(f"{path}: not valid TOML ({e})") from None
    for key, val in data.items():
        if isinstance(val, float) and not math.isfinite(val):
            raise VehicleError(f"{path}: {key}: must be finite, got {val}")
    return vehicle_from_dict(data, source=str(path))


RAD_S_TO_RPM = 60.0 / (2.0 * math.pi)
"""RPM per rad/s: RotorPy gives rotor speeds in rad/s, quadmpc in RPM."""

_ROTORPY_KEYS = ("mass", "Ixx", "Iyy", "Izz", "Ixy", "Ixz", "Iyz", "num_rotors", "rotor_pos",
                 "rotor_directions", "k_eta", "k_m", "tau_m", "rotor_speed_min", "rotor_speed_max")


def vehicle_from_rotorpy(quad_params, name="rotorpy"):
    """Our :class:`Vehicle` from a RotorPy vehicle parameter dictionary.

    The same vehicle then flies in both simulators (docs/design/rotorpy.md "Plant cross-check").

    Parameters
    ----------
    quad_params : mapping
        A RotorPy ``quad_params`` dict (``rotorpy.vehicles.crazyflie_params.quad_params``
        and the like): rotor speeds in rad/s, ``k_eta`` in N/(rad/s)^2, ``k_m`` in
        N m/(rad/s)^2, ``tau_m`` in s, ``rotor_pos`` a dict of four body-frame vectors, m.
    name : str
        Label of the vehicle.

    Returns
    -------
    Vehicle

    Notes
    -----
    * Units: ``k_f = k_eta (2 pi / 60)^2`` and ``k_n = k_m (2 pi / 60)^2`` (per RPM^2),
      ``omega = omega_rad_s * 60 / (2 pi)``, motor rate ``k_m = 1 / tau_m``.
    * Spins: RotorPy's yaw moment of rotor i is ``+rotor_directions[i] k_m omega_i^2`` about
      z_b; ours is ``-rotor_spins[i] k_n omega_i^2``, so ``rotor_spins = -rotor_directions``.
    * Rotors keep RotorPy's order (the order of ``rotor_pos``), so motor i is RotorPy's motor i.
    * Aerodynamics (absent keys are 0, as in RotorPy): ``c_Dx, c_Dy, c_Dz`` and ``k_h`` keep
      their units; ``k_d``, ``k_z`` and ``k_flap`` multiply a rotor speed, so they are divided by
      ``60 / (2 pi)`` (per RPM instead of per rad/s). Motor noise has no counterpart and is ignored.
    """
    missing = [k for k in _ROTORPY_KEYS if k not in quad_params]
    if missing:
        raise VehicleError(f"{name}: RotorPy parameters lack {', '.join(missing)}")
    q = quad_params
    if q["num_rotors"] != 4:
        raise VehicleError(f"{name}: num_rotors: quadmpc flies quadrotors, got {q['num_rotors']}")
    pos = [np.asarray(r, dtype=float) for r in q["rotor_pos"].values()]
    dirs = [float(d) for d in np.asarray(q["rotor_directions"]).ravel()]
    if len(pos) != 4 or len(dirs) != 4:
        raise VehicleError(f"{name}: rotor_pos and rotor_directions: expected 4 entries each")
    if any(d not in (1.0, -1.0) for d in dirs):
        raise VehicleError(f"{name}: rotor_directions: expected +1 or -1, got {dirs}")
    J = ((q["Ixx"], q["Ixy"], q["Ixz"]), (q["Ixy"], q["Iyy"], q["Iyz"]), (q["Ixz"], q["Iyz"], q["Izz"]))
    per_rpm2 = (1.0 / RAD_S_TO_RPM) ** 2  # (rad/s)^2 per RPM^2
    try:
        return Vehicle(
            mass=float(q["mass"]), J=J,
            k_f=float(q["k_eta"]) * per_rpm2, k_n=float(q["k_m"]) * per_rpm2,
            k_m=1.0 / float(q["tau_m"]),
            arm=float(np.mean([math.hypot(r[0], r[1]) for r in pos])),
            omega_min=float(q["rotor_speed_min"]) * RAD_S_TO_RPM,
            omega_max=float(q["rotor_speed_max"]) * RAD_S_TO_RPM,
            rotor_positions=tuple(tuple(r) for r in pos),
            rotor_spins=tuple(-int(d) for d in dirs),
            name=name,
            c_Dx=float(q.get("c_Dx", 0.0)), c_Dy=float(q.get("c_Dy", 0.0)), c_Dz=float(q.get("c_Dz", 0.0)),
            k_h=float(q.get("k_h", 0.0)),
            **{k: float(q.get(k, 0.0)) / RAD_S_TO_RPM for k in ("k_d", "k_z", "k_flap")})
    except (VehicleError, TypeError, ValueError, ZeroDivisionError) as e:
        raise VehicleError(f"{name}: {e}") from None


# Presets ---------------------------------------------------------------------------------

_ROTORPY_PRESET_FILES = {"crazyflie": "rotorpy_crazyflie.toml", "hummingbird": "rotorpy_hummingbird.toml"}


def _read_rotorpy_preset(name):
    """(quad_params, source) of a RotorPy preset stored in ``quadmpc/data`` (RotorPy's own units)."""
    text = resources.files("quadmpc").joinpath("data", _ROTORPY_PRESET_FILES[name]).read_text()
    data = tomllib.loads(text)
    q = dict(data["quad_params"])
    # RotorPy writes rotor_pos = d * np.array(unit); the same product gives the same floats
    q["rotor_pos"] = {k: data["d"] * np.array(v) for k, v in q.pop("rotor_pos_over_d").items()}
    q["rotor_directions"] = np.array(q["rotor_directions"])
    q["rI"] = np.array(q["rI"])
    return q, data["source"]


def rotorpy_params(name):
    """RotorPy's published parameter dict of a preset, as RotorPy's module defines it.

    Parameters
    ----------
    name : str
        ``"crazyflie"`` (RotorPy 3.0.0 ``rotorpy/vehicles/crazyflie_params.py``) or
        ``"hummingbird"`` (``hummingbird_params.py``).

    Returns
    -------
    dict
        ``quad_params`` with the same keys, values and numpy types as RotorPy's (rotor speeds
        rad/s, ``k_eta`` N/(rad/s)^2, ``rotor_pos`` a dict of (3,) arrays, m); read from the
        data stored in quadmpc, so RotorPy need not be installed. A fresh copy on every call.
    """
    if name not in _ROTORPY_PRESET_FILES:
        raise VehicleError(f"unknown RotorPy preset '{name}' (known: {', '.join(_ROTORPY_PRESET_FILES)})")
    return _read_rotorpy_preset(name)[0]


CRAZYFLIE = vehicle_from_rotorpy(rotorpy_params("crazyflie"), name="crazyflie")
"""Bitcraze Crazyflie 2.0 (30 g, 'x' frame, thrust-to-weight 1.95, tau_m 72 ms), from RotorPy's
published parameters through :func:`vehicle_from_rotorpy`, aerodynamic coefficients included."""

HUMMINGBIRD = vehicle_from_rotorpy(rotorpy_params("hummingbird"), name="hummingbird")
"""AscTec Hummingbird (0.5 kg, 'x' frame, thrust-to-weight 10.2, tau_m 5 ms), from RotorPy's
published parameters through :func:`vehicle_from_rotorpy`, aerodynamic coefficients included."""

PRESETS = {"paper": PAPER, "ego-planner": EGO_PLANNER, "crazyflie": CRAZYFLIE, "hummingbird": HUMMINGBIRD}
"""Vehicles by name: ``--vehicle NAME`` on the command line, ``preset = "NAME"`` in a TOML file."""

PRESET_SOURCES = {
    "paper": "Table 1 of Xu et al. (Drones 2023); omega_min from its ref. [28]",
    "ego-planner": "the simulator of the paper's ref. [28]: Table 1 body, 1/30 s motors",
    "crazyflie": _read_rotorpy_preset("crazyflie")[1],
    "hummingbird": _read_rotorpy_preset("hummingbird")[1],
}
"""Where each preset's numbers come from, one line each."""


def get_vehicle(spec):
    """A vehicle from a preset name or a TOML file: what ``--vehicle NAME|FILE.toml`` accepts.

    Parameters
    ----------
    spec : str, os.PathLike or Vehicle
        A key of :data:`PRESETS`, or the path of a vehicle TOML file (:func:`load_vehicle`);
        a :class:`Vehicle` is returned as it is.

    Raises
    ------
    VehicleError
        One line naming the unknown name, or what is wrong in the file.
    """
    if isinstance(spec, Vehicle):
        return spec
    text = str(spec)
    if text in PRESETS:
        return PRESETS[text]
    path = Path(text)
    if path.suffix.lower() == ".toml" or path.exists():
        return load_vehicle(path)
    raise VehicleError(f"unknown vehicle '{text}' (presets: {', '.join(PRESETS)}; or a FILE.toml)")
