"""Fault injection in the manner of PX4's ``failure`` command: ``UNIT:TYPE[=VALUE]@START[-END]``.

A :class:`Fault` names what fails (a measured channel of Table 6, or one motor), how, and
when; the loops (:mod:`quadmpc.sim`) inject it, identically in the Python and the compiled
loop, and the controllers meet it with the behaviour they declare
(``fault_responses`` over :data:`quadmpc.interfaces.FAULT_KINDS`, docs/design/guard-and-faults.md "Declared responses").

Sensor units are the channels of :data:`quadmpc.interfaces.CHANNELS`:

* ``stuck``: the channel holds the last value it gave before ``START``;
* ``garbage``: at each step NaN or a wild value (uniform within +-:data:`GARBAGE_SCALE` of
  the channel, a random rotation for the attitude), from the flight's own random stream;
  it arrives with ``valid`` True (the sensor does not know);
* ``delayed``: the value measured ``VALUE`` seconds earlier (default 0.02 s, rounded to
  whole attitude steps);
* ``off``: no value: ``valid`` False and the values NaN.

Motor units are ``motor1`` ... ``motor4`` (the mixer's columns, docs/design/plant-and-vehicle.md "Mixer"):

* ``weak``: the motor gives ``VALUE`` (default 0.8) of its thrust and of its drag torque
  (its columns of Eq. 3 scaled) at the same speed;
* ``off``: no thrust and no drag torque.

A fault without ``END`` lasts to the end of the flight. It acts from the first attitude
step at or after ``START`` to the last step before ``END`` (steps of the loop's
``dt_attitude``); :func:`fault_steps` gives these indices, the one rule both loops use.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from .interfaces import CHANNELS, DEFAULT_WEAK

__all__ = ["Fault", "parse_fault", "parse_faults", "SENSOR_FAULTS", "MOTOR_FAULTS", "MOTOR_UNITS", "UNITS",
           "GARBAGE_SCALE", "DEFAULT_DELAY", "DEFAULT_WEAK", "FaultTables", "fault_tables", "fault_steps",
           "STUCK", "GARBAGE", "DELAYED", "OFF", "FaultError", "motor_scale_nb", "GARBAGE_DRAWS"]

SENSOR_FAULTS = ("stuck", "garbage", "delayed", "off")
"""Fault types of a sensor unit (:data:`~quadmpc.interfaces.CHANNELS`)."""
MOTOR_FAULTS = ("weak", "off")
"""Fault types of a motor unit."""
MOTOR_UNITS = ("motor1", "motor2", "motor3", "motor4")
UNITS = CHANNELS + MOTOR_UNITS

STUCK, GARBAGE, DELAYED, OFF = range(4)
"""Codes of the sensor fault types in the loops' tables (the order of :data:`SENSOR_FAULTS`)."""

DEFAULT_DELAY = 0.02
"""s, the delay of ``delayed`` without a value."""
GARBAGE_DRAWS = 4 * len(CHANNELS)
"""Uniforms a flight with a garbage fault draws per measured step (4 per channel: NaN or
not, then three values), from its own stream (:func:`quadmpc.sensors.garbage_stream`)."""
MAX_DELAY = 1.0
"""s, the longest delay accepted (the loops keep a buffer that long)."""

GARBAGE_SCALE = np.array([1e3, 1e2, 1e2, math.pi, 1e2])
"""Half-widths of a ``garbage`` value per channel: position 1000 m, velocity 100 m/s,
acceleration 100 m/s^2, attitude pi rad (a rotation vector, so any attitude), rate 100 rad/s."""


class FaultError(ValueError):
    """A fault specification that cannot be flown; the message is one line naming the problem."""


@dataclass(frozen=True)
class Fault:
    """One injected fault.

    Attributes
    ----------
    unit : str
        A channel of :data:`~quadmpc.interfaces.CHANNELS` or a motor of :data:`MOTOR_UNITS`.
    kind : str
        A type of :data:`SENSOR_FAULTS` (sensor units) or :data:`MOTOR_FAULTS` (motors).
    start : float, s
        First time the fault acts.
    end : float, s
        The fault acts before this time; ``inf``: to the end of the flight.
    value : float or None
        ``delayed``: the delay, s (default :data:`DEFAULT_DELAY`); ``weak``: the share of
        thrust kept (default :data:`DEFAULT_WEAK`); None for the other types.
    """

    unit: str
    kind: str
    start: float
    end: float = math.inf
    value: float | None = None

    def __post_init__(self):
        if self.unit not in UNITS:
            raise FaultError(f"unknown unit '{self.unit}' (known: {', '.join(CHANNELS)}, motor1-motor4)")
        kinds = SENSOR_FAULTS if self.unit in CHANNELS else MOTOR_FAULTS
        if self.kind not in kinds:
            raise FaultError(f"unknown type '{self.kind}' for {self.unit} (known: {', '.join(kinds)})")
        start, end = self.start, self.end
        if isinstance(start, bool) or not isinstance(start, (int, float)) or not math.isfinite(start) or start < 0:
            raise FaultError(f"start: must be a time >= 0 s, got {start!r}")
        if isinstance(end, bool) or not isinstance(end, (int, float)) or math.isnan(end) or end <= start:
            raise FaultError(f"end: must be a time after the start ({start:g} s), got {end!r}")
        value = self.value
        if self.kind == "delayed":
            value = DEFAULT_DELAY if value is None else value
            if not (isinstance(value, (int, float)) and math.isfinite(value) and 0 < value <= MAX_DELAY):
                raise FaultError(f"delayed={value!r}: the delay must be in (0, {MAX_DELAY:g}] s")
        elif self.kind == "weak":
            value = DEFAULT_WEAK if value is None else value
            if not (isinstance(value, (int, float)) and math.isfinite(value) and 0 <= value < 1):
                raise FaultError(f"weak={value!r}: the share of thrust kept must be in [0, 1)")
        elif value is not None:
            raise FaultError(f"{self.kind} takes no value, got {self.kind}={value!r}")
        object.__setattr__(self, "start", float(start))
        object.__setattr__(self, "end", float(end))
        object.__setattr__(self, "value", None if value is None else float(value))

    @property
    def is_sensor(self):
        return self.unit in CHANNELS

    @property
    def label(self):
        """``UNIT TYPE`` as a status names it (``"position stuck"``)."""
        return f"{self.unit} {self.kind}"

    def __str__(self):
        """The canonical ``UNIT:TYPE[=VALUE]@START[-END]`` (parses back to an equal Fault)."""
        value = "" if self.value is None else f"={self.value:g}"
        end = "" if math.isinf(self.end) else f"-{self.end:g}"
        return f"{self.unit}:{self.kind}{value}@{self.start:g}{end}"


_NUMBER = r"(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+]?\d+)?"
_SPEC = re.compile(rf"^(?P<unit>[A-Za-z0-9_]+):(?P<kind>[A-Za-z_]+)(?:=(?P<value>[^@]*))?"
                   rf"@(?P<start>[^-]*)(?:-(?P<end>.*))?$")


def _time(text, what, spec):
    if not text.strip():
        raise FaultError(f"fault '{spec}': missing or negative {what} time (expected seconds >= 0, e.g. 8 or 8.5)")
    if not re.fullmatch(_NUMBER, text.strip()):
        raise FaultError(f"fault '{spec}': bad {what} time '{text}' (expected seconds, e.g. 8 or 8.5)")
    return float(text)


def parse_fault(spec):
    """A :class:`Fault` from ``UNIT:TYPE[=VALUE]@START[-END]`` (``"position:stuck@8-8.5"``,
    ``"rate:delayed=0.03@10"``, ``"motor2:weak=0.7@5"``); a Fault is returned as it is.

    Raises
    ------
    FaultError
        One line naming the unknown unit or type, the bad value or the bad time.
    """
    if isinstance(spec, Fault):
        return spec
    if not isinstance(spec, str):
        raise FaultError(f"a fault is a 'UNIT:TYPE@START[-END]' string or a Fault, got {spec!r}")
    text = spec.strip()
    m = _SPEC.match(text)
    if not m:
        raise FaultError(f"fault '{spec}': expected UNIT:TYPE[=VALUE]@START[-END], e.g. position:stuck@8-8.5")
    unit, kind = m["unit"].lower(), m["kind"].lower()
    value = None
    if m["value"] is not None:
        try:
            value = float(m["value"])
        except ValueError:
            raise FaultError(f"fault '{spec}': bad value '{m['value']}' (expected a number)") from None
    start = _time(m["start"], "start", spec)
    end = math.inf if m["end"] is None else _time(m["end"], "end", spec)
    try:
        return Fault(unit, kind, start, end, value)
    except FaultError as e:
        raise FaultError(f"fault '{spec}': {e}") from None


def parse_faults(specs, t_final=None):
    """A tuple of :class:`Fault` from strings or Faults, checked together.

    Two faults of one unit must not overlap in time; with ``t_final`` (s), a fault must start
    before the flight ends. Raises :class:`FaultError` naming the fault otherwise.
    """
    faults = tuple(parse_fault(s) for s in (specs or ()))
    for i, a in enumerate(faults):
        if t_final is not None and a.start >= t_final:
            raise FaultError(f"fault '{a}': starts at {a.start:g} s, not before the flight's end ({t_final:g} s)")
        for b in faults[i + 1:]:
            if a.unit == b.unit and a.start < b.end and b.start < a.end:
                raise FaultError(f"faults '{a}' and '{b}' act on {a.unit} at the same time")
    return faults


def fault_steps(fault, dt):
    """(k0, k1): the attitude steps ``k0 <= k < k1`` of step ``dt`` (s) at which ``fault`` acts,
    the first at or after its start and the last before its end (k1 = 2**62 without an end)."""
    eps = 1e-9
    k0 = int(math.ceil(fault.start / dt - eps))
    k1 = (1 << 62) if math.isinf(fault.end) else int(math.ceil(fault.end / dt - eps))
    return k0, max(k1, k0)


class FaultTables(NamedTuple):
    """The faults of one flight as arrays, for both loops.

    Attributes
    ----------
    s_unit, s_kind : int64 (n,)
        Sensor faults: the channel (index in CHANNELS) and the type (:data:`STUCK` ...).
    s_k0, s_k1 : int64 (n,)
        Their steps, :func:`fault_steps`.
    s_delay : int64 (n,)
        ``delayed``: the delay in attitude steps (>= 1); 0 otherwise.
    m_unit, m_k0, m_k1 : int64 (m,)
        Motor faults: the motor (0-3) and the steps.
    m_scale : float64 (m,)
        The share of thrust and drag the motor keeps (0 when off).
    n_ring : int
        Depth of the buffer of past measurements a delay needs (the largest delay + 1).
    garbage : bool
        Whether a garbage fault is present (its loops draw 20 uniforms per step).
    """

    s_unit: np.ndarray
    s_kind: np.ndarray
    s_k0: np.ndarray
    s_k1: np.ndarray
    s_delay: np.ndarray
    m_unit: np.ndarray
    m_k0: np.ndarray
    m_k1: np.ndarray
    m_scale: np.ndarray
    n_ring: int
    garbage: bool


def fault_tables(faults, dt):
    """:class:`FaultTables` of ``faults`` (Faults or strings) for attitude step ``dt`` (s)."""
    faults = parse_faults(faults)
    sensors = [f for f in faults if f.is_sensor]
    motors = [f for f in faults if not f.is_sensor]
    steps_s = [fault_steps(f, dt) for f in sensors]
    steps_m = [fault_steps(f, dt) for f in motors]
    delays = [max(1, int(round(f.value / dt))) if f.kind == "delayed" else 0 for f in sensors]
    i64 = lambda xs: np.array(xs, dtype=np.int64).reshape(-1)  # noqa: E731
    return FaultTables(i64([CHANNELS.index(f.unit) for f in sensors]),
                       i64([SENSOR_FAULTS.index(f.kind) for f in sensors]),
                       i64([k0 for k0, _ in steps_s]), i64([k1 for _, k1 in steps_s]), i64(delays),
                       i64([MOTOR_UNITS.index(f.unit) for f in motors]),
                       i64([k0 for k0, _ in steps_m]), i64([k1 for _, k1 in steps_m]),
                       np.array([0.0 if f.kind == "off" else f.value for f in motors], dtype=float).reshape(-1),
                       max(delays, default=0) + 1, any(f.kind == "garbage" for f in sensors))


@njit(cache=True, fastmath=False)
def motor_scale_nb(k, tab, out):
    """Each motor's share of its thrust and drag at attitude step ``k`` (into ``out`` (4,));
    returns whether any motor fault acts."""
    any_ = False
    for i in range(4):
        out[i] = 1.0
    for f in range(len(tab.m_unit)):
        if tab.m_k0[f] <= k < tab.m_k1[f]:
            out[tab.m_unit[f]] = tab.m_scale[f]
            any_ = True
    return any_


class FaultWork(NamedTuple):
    """Work buffers of a flight's faults in a compiled loop (the simulator's and the gymnasium
    environment's): the motors' shares (4,) and the mixer they give (4, 4), the last values
    given per channel (5, 9), the past measurements (n_ring, 5, 9), the garbage uniforms
    (n_steps + 1, or 1 without a garbage fault, by 20), and scratch: the step's values and
    those given (2, 5, 9) (the compiled loop allocates nothing per step)."""

    scale: np.ndarray
    D: np.ndarray
    hold: np.ndarray
    ring: np.ndarray
    G: np.ndarray
    vals: np.ndarray


def fault_work(tables, D, n_steps, garbage_rng):
    """Fresh :class:`FaultWork` of ``tables`` (:class:`FaultTables`) for the mixer ``D`` (4, 4)
    and ``n_steps + 1`` steps; ``garbage_rng`` (a numpy Generator) draws row k, the 20
    uniforms the sensor uses at step k, only if a garbage fault is present."""
    G = np.zeros((1, GARBAGE_DRAWS))
    if tables.garbage:
        G = garbage_rng.uniform(-1.0, 1.0, size=(n_steps + 1, GARBAGE_DRAWS))
    return FaultWork(np.ones(4), np.array(D, dtype=float), np.zeros((5, 9)), np.zeros((tables.n_ring, 5, 9)), G,
                     np.zeros((2, 5, 9)))


@njit(cache=True, fastmath=False)
def plant_mixer_nb(k, tab, D, work):
    """Sets ``work.D`` to the mixer the plant flies at attitude step ``k``: ``D`` with each
    motor's column scaled by its share at ``k`` (``work.D`` starts as ``D``, so without a motor
    fault it is left as it is). The plant's kernels always read ``work.D`` (one array type; a
    kernel that returns an array it did not get as an argument cannot be compiled without
    numba's reference counts, docs/design/simulation-loops.md "One controller interface, one compiled path")."""
    if len(tab.m_unit) == 0:
        return
    motor_scale_nb(k, tab, work.scale)
    for i in range(4):
        for j in range(4):
            work.D[i, j] = D[i, j] * work.scale[j]
