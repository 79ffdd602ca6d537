"""Offboard flight of a Crazyflie: a quadmpc reference streamed as cflib full-state setpoints.

The Crazyflie's own controller (Mellinger, Lee, Brescianini or PID; ``stabilizer.controller``)
tracks the setpoints. What quadmpc supplies is the reference and its flat outputs (Sec. 3.3):
position, velocity and acceleration of any :class:`~quadmpc.references.base.Reference` (the
paper's scenarios, waypoints, paths), and the attitude and body rates that differential
flatness gives from its derivatives (:func:`quadmpc.control.flatness.flat_to_attitude`,
Eqs. 35-38).

Units on the wire (docs/design/crazyflie.md "Full-state packet"): cflib's
``Commander.send_full_state_setpoint`` packs ``int(1000 * value)`` into int16 for every one of
position, velocity, acceleration and the three rates, and the firmware's ``fullStateDecoder``
reads the rates as milliradians per second. The rates are therefore passed to cflib in rad/s,
although cflib's docstring says degrees/s. The quaternion is ``[x, y, z, w]``, body to world,
compressed by cflib to 32 bits (``quatcompress``).

Stop behaviour (docs/guide/crazyflie.md "Stopping"): the whole stream is computed and
range-checked before the first packet, so a bad reference sends nothing. At the end of the
reference or on :meth:`FullStateStreamer.stop` the streamer sends ``send_notify_setpoint_stop``
(the setpoint's priority drops so the high-level commander may take over, e.g. to land); on an
exception while streaming it first sends ``send_stop_setpoint`` (motors off) and re-raises. Without new
setpoints the firmware's supervisor levels the vehicle after 500 ms and stops the motors after
2 s (``COMMANDER_WDT_TIMEOUT_STABILIZE`` / ``_SHUTDOWN`` in ``supervisor.c``).

cflib is the ``crazyflie`` extra (``pip install 'quadmpc[crazyflie]'``); only :func:`fly`
imports it. The streamer itself takes any object with cflib's ``Commander`` methods.
"""
from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass

import numpy as np

from ..control.flatness import flat_to_attitude
from ..so3 import rot_to_quat

__all__ = ["RATE_HZ", "FullStateSetpoint", "SetpointRangeError", "full_state_setpoint", "send_full_state",
           "FullStateStreamer", "StreamResult", "fly", "ON_END"]

RATE_HZ = 100.0
"""The setpoint rate (Hz): the firmware's position loop and high-level commander rate."""

ON_END = ("notify", "stop")
"""What the streamer sends when the reference ends or :meth:`FullStateStreamer.stop` is called:
``notify`` (``send_notify_setpoint_stop``, hand over to the high-level commander) or ``stop``
(``send_stop_setpoint``, motors off, then ``send_notify_setpoint_stop``)."""

_WIRE_SCALE = 1000.0   # cflib: int(value * 1000) -> int16 (mm, mm/s, mm/s^2, mrad/s)
_INT16_MAX = 32767


class SetpointRangeError(ValueError):
    """A setpoint value that the full-state packet's int16 fields cannot carry (names the field)."""


@dataclass(frozen=True)
class FullStateSetpoint:
    """One full-state setpoint, in quadmpc's frames and SI units.

    Attributes
    ----------
    t : float
        Reference time (s).
    p_W, v_W, a_W : numpy.ndarray
        (3,) position (m), velocity (m/s), acceleration (m/s^2), world frame, z up.
    q_WB_xyzw : numpy.ndarray
        (4,) attitude body to world as a unit quaternion ``[x, y, z, w]`` with ``w >= 0``
        (cflib's and the firmware's order), from R^d of Eq. (35).
    w_B : numpy.ndarray
        (3,) body rates (rad/s), body frame (x forward, y left, z up), Eqs. (36) and (38).
    """

    t: float
    p_W: np.ndarray
    v_W: np.ndarray
    a_W: np.ndarray
    q_WB_xyzw: np.ndarray
    w_B: np.ndarray


def full_state_setpoint(reference, t, y_prev=None):
    """The full-state setpoint of ``reference`` at time ``t`` (s) and its desired y_b.

    Parameters
    ----------
    reference : Reference
        Anything with ``sample(t)`` returning a ReferenceSample.
    t : float, s
    y_prev : (3,), optional
        The previous setpoint's desired body y axis: R^d stays on the branch continuous with
        it (a loop through inverted flight); ``None`` takes Eq. (35)'s upright branch.

    Returns
    -------
    (FullStateSetpoint, numpy.ndarray)
        The setpoint and its y_b (pass it back as ``y_prev`` for the next one).
    """
    s = reference.sample(t)
    # R^d and w^d do not depend on the mass: T and h scale together (Eq. 36).
    flat = flat_to_attitude(s.a, s.j, s.s, s.yaw, s.yaw_rate, s.yaw_acc, mass=1.0, y_prev=y_prev)
    w, x, y, z = rot_to_quat(flat.R)
    sp = FullStateSetpoint(float(t), np.array(s.p, float), np.array(s.v, float), np.array(s.a, float),
                           np.array([x, y, z, w]), np.array(flat.w, float))
    return sp, flat.R[:, 1].copy()


def _check_range(name, vec):
    for i, v in enumerate(vec):
        if not math.isfinite(v) or abs(int(v * _WIRE_SCALE)) > _INT16_MAX:
            raise SetpointRangeError(f"full-state setpoint: {name}[{i}] = {v!r} does not fit the packet's "
                                     f"int16 field (|value| <= {_INT16_MAX / _WIRE_SCALE})")


def send_full_state(commander, sp):
    """Send ``sp`` through cflib's ``commander.send_full_state_setpoint``.

    The rates are handed over in rad/s: cflib packs ``int(1000 * rate)`` and the firmware reads
    milliradians per second (module docstring). Raises :class:`SetpointRangeError` before
    sending if a value does not fit its int16 field.
    """
    for name in ("p_W", "v_W", "a_W", "w_B"):
        _check_range(name, getattr(sp, name))
    q = sp.q_WB_xyzw
    if not np.all(np.isfinite(q)):
        raise SetpointRangeError(f"full-state setpoint: q_WB_xyzw = {q!r} is not finite")
    commander.send_full_state_setpoint(
        [float(v) for v in sp.p_W], [float(v) for v in sp.v_W], [float(v) for v in sp.a_W],
        [float(v) for v in q], float(sp.w_B[0]), float(sp.w_B[1]), float(sp.w_B[2]))


@dataclass(frozen=True)
class StreamResult:
    """What a stream did.

    Attributes
    ----------
    sent : int
        Setpoints sent.
    skipped : int
        Periods skipped because the loop woke more than one period late (their setpoints were
        never sent: the stream resumes at the current time instead of bursting).
    t_last : float
        Reference time of the last setpoint sent (s), or NaN if none.
    reason : str
        ``"end"`` (the reference's end), ``"stopped"`` (:meth:`FullStateStreamer.stop`) or the
        exception's type name.
    """

    sent: int
    skipped: int
    t_last: float
    reason: str


class FullStateStreamer:
    """Streams a reference as full-state setpoints at a fixed rate.

    Parameters
    ----------
    commander : cflib.crazyflie.commander.Commander or alike
        Used for ``send_full_state_setpoint``, ``send_notify_setpoint_stop`` and
        ``send_stop_setpoint``.
    reference : Reference
    t_final : float, optional
        Last reference time to send (s); default ``reference.duration``.
    rate_hz : float
        Setpoint rate (Hz), default :data:`RATE_HZ`.
    on_end : {"notify", "stop"}
        See :data:`ON_END`.
    clock, sleep : callables
        ``clock()`` returns seconds (monotonic), ``sleep(dt)`` waits ``dt`` seconds; tests inject
        a simulated clock.
    """

    def __init__(self, commander, reference, t_final=None, rate_hz=RATE_HZ, on_end="notify",
                 clock=time.monotonic, sleep=time.sleep):
        if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz > 0.0):
            raise ValueError(f"rate_hz must be a positive number, got {rate_hz!r}")
        if on_end not in ON_END:
            raise ValueError(f"on_end must be one of {', '.join(ON_END)}, got {on_end!r}")
        t_final = getattr(reference, "duration", None) if t_final is None else t_final
        if t_final is None or not math.isfinite(float(t_final)) or float(t_final) < 0.0:
            raise ValueError(f"t_final must be a finite time >= 0 s, got {t_final!r}")
        self.commander, self.reference = commander, reference
        self.t_final, self.period = float(t_final), 1.0 / float(rate_hz)
        self.on_end, self.clock, self.sleep = on_end, clock, sleep
        self._stop = threading.Event()

    def stop(self):
        """Ask :meth:`run` to end before its next setpoint (safe from another thread)."""
        self._stop.set()

    def _send_end(self):
        if self.on_end == "stop":
            self.commander.send_stop_setpoint()
        self.commander.send_notify_setpoint_stop()

    def setpoints(self):
        """Every setpoint of the stream, k = 0 ... t_final * rate_hz, computed and range-checked.

        :meth:`run` calls this before it sends anything, so a reference that fails or leaves the
        packet's range is refused while the vehicle is still under its previous commander.
        """
        n_last = int(math.floor(self.t_final / self.period + 1e-9))
        out, y_prev = [], None
        for k in range(n_last + 1):
            sp, y_prev = full_state_setpoint(self.reference, k * self.period, y_prev)
            for name in ("p_W", "v_W", "a_W", "w_B"):
                _check_range(name, getattr(sp, name))
            out.append(sp)
        return out

    def run(self):
        """Stream until the reference's end, :meth:`stop` or an exception; returns a StreamResult.

        The setpoints are computed first (:meth:`setpoints`; an error there sends nothing).
        Setpoint ``k`` carries the reference at ``t = k / rate_hz`` and is sent once the clock
        has reached ``t0 + t``. A wake-up more than one period late skips to the current period.
        """
        table = self.setpoints()
        self._stop.clear()
        sent = skipped = 0
        t_last = math.nan
        n_last = len(table) - 1
        t0 = self.clock()
        k = 0
        try:
            while k <= n_last:
                if self._stop.is_set():
                    self._send_end()
                    return StreamResult(sent, skipped, t_last, "stopped")
                due = t0 + k * self.period
                now = self.clock()
                if now < due:
                    self.sleep(due - now)
                    now = self.clock()
                late = int(math.floor((now - due) / self.period))
                if late >= 1:               # woke a period late or more: resume at the present
                    late = min(late, n_last - k)
                    skipped += late
                    k += late
                send_full_state(self.commander, table[k])
                sent, t_last = sent + 1, table[k].t
                k += 1
        except BaseException:
            self.commander.send_stop_setpoint()
            self.commander.send_notify_setpoint_stop()
            raise
        self._send_end()
        return StreamResult(sent, skipped, t_last, "end")


def fly(uri, reference, t_final=None, rate_hz=RATE_HZ, on_end="notify"):
    """Connect to the Crazyflie at ``uri`` with cflib and stream ``reference`` (blocking).

    The vehicle must already be flying where the reference starts (e.g. after a high-level
    ``takeoff``), with an estimator that knows its position; see docs/guide/crazyflie.md.
    Returns the StreamResult; raises ConnectionError (one line) if the link does not open.
    """
    try:
        import cflib.crtp
        from cflib.crazyflie import Crazyflie
        from cflib.crazyflie.syncCrazyflie import SyncCrazyflie
    except ImportError:
        from ..extras import MissingExtraError
        raise MissingExtraError("Crazyflie flights", "cflib", "crazyflie") from None
    streamer_args = (reference, t_final, rate_hz, on_end)
    FullStateStreamer(None, *streamer_args)          # refuse bad settings before connecting
    # cflib logs link errors with tracebacks; without a handler of the user's, Python's last-resort
    # handler would print them beside our one-line error (records still reach the user's handlers)
    logging.getLogger("cflib").addHandler(logging.NullHandler())
    cflib.crtp.init_drivers()
    scf = SyncCrazyflie(uri, cf=Crazyflie())
    try:
        scf.open_link()
    except Exception as e:  # cflib raises bare Exceptions for a missing radio or no answer
        first = (str(e).strip().splitlines() or [type(e).__name__])[0]   # cflib appends a traceback
        raise ConnectionError(f"could not connect to the Crazyflie at {uri}: {first}") from None
    try:
        return FullStateStreamer(scf.cf.commander, *streamer_args).run()
    finally:
        scf.close_link()
