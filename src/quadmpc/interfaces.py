"""What controllers, simulators and integrations share (Fig. 2's arrows as types).

A controller sees a :class:`Measurement` and answers a :class:`Command`; the loop that
drives it (quadmpc's simulator, the compiled loop, RotorPy, a gymnasium environment)
knows only the :class:`Controller` protocol below, never a concrete class. Frames and
units are in the names, as in :mod:`quadmpc.plant`: ``_W`` world frame (z up), ``_B``
body frame, ``R_WB`` the rotation from body to world.

A controller may also hand a loop a :class:`CompiledStep`: its attitude-rate step as a
numba kernel with its constants and state buffers, and its slow-rate part (the MPC's plan) as
a compiled plan kernel reading :class:`PlanBuffers`, or as a Python hook. Every compiled loop
drives every controller through that one protocol.

Statuses and errors of a flight are here too, so that every loop reports the same strings.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, NamedTuple, Protocol, runtime_checkable

import numpy as np

__all__ = ["Measurement", "Command", "Controller", "CompiledStep", "MeasurementBuffers",
           "ReferenceRow", "CommandBuffers", "PlanBuffers", "plan_buffers", "command_buffers", "measurement_buffers",
           "reference_row", "command_from_buffers", "run_compiled_step", "CHANNELS",
           "ControllerError", "AllocationError", "KERNEL_OK", "KERNEL_NONFINITE", "KERNEL_ALLOCATION",
           "KERNEL_ERRORS", "STATUS_OK", "controller_stopped", "THRUST", "SATURATED", "SOLVER_OK",
           "SOLVE_MS", "MPC_FAILURES", "FAULT_SINCE", "ControllerStop", "SENSOR_REASONS", "sensor_fault_code",
           "motor_fault_code", "kernel_status", "sensor_fault_status", "motor_fault_status", "lost_status",
           "status_kind", "FaultResponse", "FAULT_KINDS", "fault_response", "format_since", "SENSOR_FAULT_BASE",
           "MOTOR_FAULT_BASE", "MOTOR_REASONS", "ObservationNoise", "NO_NOISE", "TABLE6", "SEC41",
           "DEFAULT_WEAK", "LOST_TRACKING_BASE", "lost_tracking_status", "PLAN_NONFINITE_BASE", "PLAN_INPUTS"]

CHANNELS = ("position", "velocity", "acceleration", "attitude", "rate")
"""The measured channels of Table 6, in the order of :attr:`Measurement.valid`."""

_ALL_VALID = np.ones(len(CHANNELS), dtype=bool)
_ALL_VALID.setflags(write=False)


@dataclass(frozen=True)
class ObservationNoise:
    """Amplitudes of uniform observation errors (each field: +-amplitude per axis).

    Attributes
    ----------
    position : float, m
    velocity : float, m/s
    acceleration : float, m/s^2
    attitude : float, rad (rotation vector in the body frame)
    rate : float, rad/s
    """

    position: float = 0.0
    velocity: float = 0.0
    acceleration: float = 0.0
    attitude: float = 0.0
    rate: float = 0.0

    def __post_init__(self):
        for k in ("position", "velocity", "acceleration", "attitude", "rate"):
            val = getattr(self, k)
            if not (np.isfinite(val) and val >= 0):
                raise ValueError(f"noise {k}: must be a finite amplitude >= 0, got {val}")

    @property
    def is_zero(self):
        return not any((self.position, self.velocity, self.acceleration, self.attitude, self.rate))

    def amplitudes(self):
        """The five amplitudes as an array, in the order of :data:`quadmpc.interfaces.CHANNELS`."""
        return np.array([self.position, self.velocity, self.acceleration, self.attitude, self.rate],
                        dtype=float)


NO_NOISE = ObservationNoise()
TABLE6 = ObservationNoise(0.05, 0.05, 0.03, 0.02, 0.01)
"""Table 6 (Sec. 4.2.4): the world's sensors in the paper's campaigns, and the noise a
controller's filter assumes by default."""
SEC41 = ObservationNoise(attitude=0.1, rate=0.1)
"""Sec. 4.1: 'observation errors with an amplitude of 0.1' on attitude and angular rate."""
DEFAULT_WEAK = 0.8
"""Share of its thrust a ``weak`` motor keeps when the fault names no share (the fault
grammar's default, :mod:`quadmpc.faults`), and the share a controller's guard calls weak by default."""


@dataclass(frozen=True)
class Measurement:
    """What a controller sees at time ``t`` (Table 6's channels, possibly with errors).

    Attributes
    ----------
    t : float
        Time, s.
    p_W, v_W, a_W : ndarray, shape (3,)
        Position (m), velocity (m/s) and kinematic acceleration (m/s^2), world frame.
    R_WB : ndarray, shape (3, 3)
        Attitude, body to world.
    w_B : ndarray, shape (3,)
        Body rates, body frame, rad/s.
    valid : ndarray of bool, shape (5,)
        Per channel of :data:`CHANNELS`, whether a value arrived at this step. A channel
        that is off (a sensor fault) is False and its values are NaN: the controller must
        predict it or stop. A wrong value that arrived (garbage) is True: the sensor does
        not know it is wrong.
    """

    t: float
    p_W: np.ndarray
    v_W: np.ndarray
    a_W: np.ndarray
    R_WB: np.ndarray
    w_B: np.ndarray
    valid: np.ndarray = field(default_factory=lambda: _ALL_VALID)


@dataclass(frozen=True)
class Command:
    """What the attitude level returns, held until its next call.

    Attributes
    ----------
    rpm : ndarray, shape (4,)
        Commanded motor speeds, RPM.
    thrust : float
        Desired collective thrust, N.
    torque_B : ndarray, shape (3,)
        Desired body torque, N m.
    R_WB_des : ndarray, shape (3, 3)
        Desired attitude; ``w_B_des`` (rad/s), ``dw_B_des`` (rad/s^2) its body rates and
        angular acceleration.
    p_W_des, v_W_des, a_W_des : ndarray, shape (3,)
        The position level's plan at this time (m, m/s, m/s^2); NaN without one.
    solver_ok : bool
        Whether the last position-level solve succeeded.
    solve_ms : float
        Wall time of the last position-level solve, ms (NaN if none).
    saturated : bool
        Whether the allocation sits at a motor limit.
    mpc_failures : int
        Failed position-level solves so far.
    """

    rpm: np.ndarray
    thrust: float
    torque_B: np.ndarray
    R_WB_des: np.ndarray
    w_B_des: np.ndarray
    dw_B_des: np.ndarray
    p_W_des: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    v_W_des: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    a_W_des: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    solver_ok: bool = True
    solve_ms: float = float("nan")
    saturated: bool = False
    mpc_failures: int = 0


@runtime_checkable
class Controller(Protocol):
    """The interface every controller implements (the paper's, the baselines, ours).

    A loop calls ``reset`` before a flight, ``plan`` every ``plan_period`` seconds (the
    position level, 20 Hz in Sec. 4.2; never if it is None) and ``update`` at every
    attitude step (200 Hz). Both see the measurement and the reference; state a
    controller keeps is cleared by ``reset``.

    Attributes
    ----------
    name : str
        The registry name (:mod:`quadmpc.control.registry`).
    dt : float
        The attitude step the controller was built for, s (its motor model and integrators
        assume it); 5 ms by default (Sec. 4.2).
    plan_period : float or None
        Period of ``plan``, s; None for a controller without a slow-rate part; 50 ms by
        default (Sec. 4.2).

    A class that subclasses this protocol gets these defaults; one that only has the
    methods is a controller too (``isinstance(c, Controller)`` is structural).
    """

    name: str = "controller"
    dt: float = 5e-3
    plan_period: float | None = 5e-2

    def reset(self) -> None:
        ...

    def plan(self, t: float, meas: Measurement, reference: Any) -> None:
        ...

    def update(self, t: float, meas: Measurement, reference: Any) -> Command:
        ...


# ---------------------------------------------------------------------------------------
# The compiled-step protocol
# ---------------------------------------------------------------------------------------
class MeasurementBuffers(NamedTuple):
    """A :class:`Measurement` as the arrays a kernel reads (same fields; ``valid`` as 0/1)."""

    p_W: np.ndarray
    v_W: np.ndarray
    a_W: np.ndarray
    R_WB: np.ndarray
    w_B: np.ndarray
    valid: np.ndarray


class ReferenceRow(NamedTuple):
    """The reference at one attitude step, as a kernel reads it.

    Attributes
    ----------
    D : ndarray, shape (5, 3)
        Position and its derivatives up to snap at t, world frame (m ... m/s^4).
    Y : ndarray, shape (3,)
        Yaw, yaw rate, yaw acceleration at t (rad, rad/s, rad/s^2).
    Y_lead : ndarray, shape (3,)
        The same at ``t + CompiledStep.lead_time`` (equal to ``Y`` without a lead).
    """

    D: np.ndarray
    Y: np.ndarray
    Y_lead: np.ndarray


THRUST, SATURATED, SOLVER_OK, SOLVE_MS, MPC_FAILURES, FAULT_SINCE = range(6)
"""Slots of :attr:`CommandBuffers.scalars`."""


class CommandBuffers(NamedTuple):
    """A :class:`Command` as the arrays a kernel writes; ``scalars`` holds, at the slots
    :data:`THRUST` ... :data:`MPC_FAILURES`, thrust (N), saturated (0/1), solver_ok (0/1),
    solve_ms and mpc_failures, and at :data:`FAULT_SINCE` the time (s) since which the fault
    a stop code names has lasted (read only with such a code, :func:`kernel_status`)."""

    rpm: np.ndarray
    torque_B: np.ndarray
    R_WB_des: np.ndarray
    w_B_des: np.ndarray
    dw_B_des: np.ndarray
    p_W_des: np.ndarray
    v_W_des: np.ndarray
    a_W_des: np.ndarray
    scalars: np.ndarray


class PlanBuffers(NamedTuple):
    """What a loop hands a compiled plan (:attr:`CompiledStep.plan_kernel`) besides the
    measurement: the hand-off from the loop to the slow-rate step.

    Attributes
    ----------
    ref_positions : ndarray, shape (n, 3)
        The reference positions at ``t + CompiledStep.preview`` (m, world frame), written by
        the loop before each call.
    scalars : ndarray, shape (6,)
        As :attr:`CommandBuffers.scalars`: at :data:`FAULT_SINCE` the time (s) since which the
        fault a stop code names has lasted (read only with such a code).
    ref_derivatives : ndarray, shape (5, m, 3)
        The reference's position ... snap at ``t + CompiledStep.derivative_preview`` (world
        frame, as ``reference.sample`` gives them), written by the loop before each call (one
        unused sample without a derivative preview).
    """

    ref_positions: np.ndarray
    scalars: np.ndarray
    ref_derivatives: np.ndarray


def plan_buffers(n_preview, n_derivatives=1):
    """Fresh :class:`PlanBuffers` for ``n_preview`` previewed positions and ``n_derivatives``
    previewed samples of the derivatives."""
    return PlanBuffers(np.zeros((int(n_preview), 3)), np.full(6, np.nan), np.zeros((5, int(n_derivatives), 3)))


def command_buffers():
    """Fresh :class:`CommandBuffers` (the plan fields NaN, as a Command without a plan)."""
    nan3 = lambda: np.full(3, np.nan)  # noqa: E731
    return CommandBuffers(np.zeros(4), np.zeros(3), np.eye(3), np.zeros(3), np.zeros(3), nan3(), nan3(),
                          nan3(), np.array([0.0, 0.0, 1.0, np.nan, 0.0, np.nan]))


def measurement_buffers():
    """Fresh :class:`MeasurementBuffers` (zeros, level, every channel valid)."""
    return MeasurementBuffers(np.zeros(3), np.zeros(3), np.zeros(3), np.eye(3), np.zeros(3), np.ones(5))


def _c(x, shape):
    return np.ascontiguousarray(np.asarray(x, dtype=np.float64).reshape(shape))


def reference_row(reference, t, lead_time=0.0):
    """The :class:`ReferenceRow` of a position reference at ``t`` (``reference.sample``)."""
    s = reference.sample(t)
    D = np.stack([s.p, s.v, s.a, s.j, s.s]).astype(float)
    Y = np.array([s.yaw, s.yaw_rate, s.yaw_acc], dtype=float)
    if lead_time:
        e = reference.sample(t + lead_time)
        return ReferenceRow(D, Y, np.array([e.yaw, e.yaw_rate, e.yaw_acc], dtype=float))
    return ReferenceRow(D, Y, Y)


def command_from_buffers(out):
    """A :class:`Command` (copies) from the buffers a kernel wrote."""
    sc = out.scalars
    return Command(rpm=out.rpm.copy(), thrust=float(sc[THRUST]), torque_B=out.torque_B.copy(),
                   R_WB_des=out.R_WB_des.copy(), w_B_des=out.w_B_des.copy(), dw_B_des=out.dw_B_des.copy(),
                   p_W_des=out.p_W_des.copy(), v_W_des=out.v_W_des.copy(), a_W_des=out.a_W_des.copy(),
                   solver_ok=bool(sc[SOLVER_OK]), solve_ms=float(sc[SOLVE_MS]), saturated=bool(sc[SATURATED]),
                   mpc_failures=int(sc[MPC_FAILURES]))


class CompiledStep(NamedTuple):
    """A controller's attitude-rate step for compiled loops.

    The kernel is a numba function with the calling convention
    ``kernel(t, meas, ref, consts, state, out) -> code``: ``t`` float (s), ``meas`` a
    :class:`MeasurementBuffers`, ``ref`` a :class:`ReferenceRow`, ``consts`` and ``state``
    the two named tuples below, ``out`` a :class:`CommandBuffers` it writes; ``code`` is
    :data:`KERNEL_OK` or an error code of :data:`KERNEL_ERRORS`. The kernel must be
    compiled with ``cache=True``; loops call it through a function pointer, which cannot
    carry an exception, so it must not raise: it reports errors by code.

    Attributes
    ----------
    kernel : numba dispatcher
        The step.
    consts : NamedTuple
        Constants (floats, ints, bools, arrays, nested named tuples), never written.
    state : NamedTuple
        Arrays the kernel and ``plan`` update in place: everything the controller carries
        from one step to the next. They are the controller's own arrays, so after a
        compiled flight the Python object holds the final state.
    plan : callable or None
        ``plan(t, meas, reference)``, the Python hook of the slow-rate part, called every
        ``plan_period``; it writes what the kernel needs into ``state``. None: no slow part.
    plan_period : float or None
        s.
    dt : float
        The attitude step the kernel was built for, s.
    lead_time : float
        The kernel reads the reference's yaw at ``t + lead_time`` too (0: not).
    preview : ndarray or None
        Offsets (s) of the reference positions ``plan`` asks for at every call
        (``reference.positions(t + preview)``), so a loop can tabulate them up front.
    plan_kernel : numba dispatcher or None
        The slow-rate part compiled, ``plan_kernel(t, meas, buffers, plan_consts, plan_state)
        -> code`` (``meas`` a :class:`MeasurementBuffers`, ``buffers`` :class:`PlanBuffers` with
        the positions at ``t + preview``): what ``plan`` does, for a loop that calls no Python
        between steps. ``code`` is :data:`KERNEL_OK` or a code of :func:`kernel_status`. Same
        rules as ``kernel`` (``cache=True``, no exceptions). None: ``plan`` only.
    plan_consts, plan_state : NamedTuple or None
        Its constants and state; the state holds ``state``'s arrays where both write them.
    after : callable or None
        ``after()``, called by a loop once after a flight in which ``plan_kernel`` ran: the
        Python object takes over what the compiled plan kept (its last plan, its counters).
    derivative_preview : ndarray or None
        Offsets (s) at which ``plan_kernel`` reads the reference's position ... snap
        (:attr:`PlanBuffers.ref_derivatives`, as ``reference.sample(t + offset)`` gives them);
        None: it reads none.
    derivative_shift : float or None
        s: at a plan whose time is this after the previous plan's (within 1e-9 relative, as
        ``abs(t - (t_prev + shift)) <= 1e-9 max(1, |t|)``) ``plan_kernel`` reads only the last
        offset's sample (it shifts its window); at the others every offset's. None: always every
        offset's. A sample a plan does not read may be NaN.
    """

    kernel: Callable
    consts: tuple
    state: tuple
    plan: Callable | None
    plan_period: float | None
    dt: float
    lead_time: float = 0.0
    preview: np.ndarray | None = None
    plan_kernel: Callable | None = None
    plan_consts: tuple | None = None
    plan_state: tuple | None = None
    after: Callable | None = None
    derivative_preview: np.ndarray | None = None
    derivative_shift: float | None = None


# ---------------------------------------------------------------------------------------
# Statuses and errors
# ---------------------------------------------------------------------------------------
STATUS_OK = "ok"
"""The status of a flight flown to its end without a stop."""


class ControllerError(FloatingPointError):
    """A controller cannot produce a finite command (a non-finite torque, a failed solve it
    cannot recover from); a loop ends the flight with :func:`controller_stopped`."""


class AllocationError(RuntimeError):
    """The allocation's active-set iteration did not terminate (never expected: a bug to report)."""


KERNEL_OK = 0
KERNEL_NONFINITE = 1
KERNEL_ALLOCATION = 2
KERNEL_ERRORS = {KERNEL_NONFINITE: (ControllerError, "attitude law produced a non-finite torque or thrust"),
                 KERNEL_ALLOCATION: (AllocationError, "active-set allocation did not terminate; please report this")}
"""Kernel return codes -> (exception class, message) of the Python path's error."""


def controller_stopped(t, reason):
    """The status of a flight a controller ended: ``controller stopped at t=... s: reason``."""
    return f"controller stopped at t={t:.3f} s: {reason}"


def run_compiled_step(step, t, meas, reference, meas_buf=None, out=None):
    """One call of a :class:`CompiledStep`'s kernel from Python: the compiled path of a
    controller's ``update`` in a Python loop (quadmpc's with ``fast_loop=False``, RotorPy, a
    gymnasium environment). Raises the Python path's error for an error code."""
    mb = meas_buf if meas_buf is not None else measurement_buffers()
    mb.p_W[:], mb.v_W[:], mb.a_W[:] = meas.p_W, meas.v_W, meas.a_W
    mb.R_WB[:, :], mb.w_B[:] = meas.R_WB, meas.w_B
    mb.valid[:] = meas.valid
    out = out if out is not None else command_buffers()
    code = step.kernel(float(t), mb, reference_row(reference, t, step.lead_time), step.consts, step.state, out)
    if code != KERNEL_OK:
        if code in KERNEL_ERRORS:
            cls, message = KERNEL_ERRORS[code]
            raise cls(message)
        raise ControllerStop(kernel_status(code, t, out.scalars[FAULT_SINCE]))
    return command_from_buffers(out)


# ---------------------------------------------------------------------------------------
# Faults: the stops a controller may choose, and what it declares it does
# ---------------------------------------------------------------------------------------
class ControllerStop(ControllerError):
    """A controller ends the flight on purpose (a sensor or motor fault it will not fly
    through); ``status`` is the flight's status, the same string in every loop."""

    def __init__(self, status):
        super().__init__(status)
        self.status = status


SENSOR_REASONS = ("off", "garbage", "stuck")
"""What a controller can tell about a rejected channel: no value (``valid`` False), a value
that is not finite or not plausible, a value that does not change while the vehicle moves.
The words are the fault types of :mod:`quadmpc.faults` a controller would name."""

SENSOR_FAULT_BASE, MOTOR_FAULT_BASE, LOST_TRACKING_BASE, PLAN_NONFINITE_BASE = 16, 48, 64, 80
"""Kernel codes of fault stops: ``SENSOR_FAULT_BASE + 4 channel + reason``,
``MOTOR_FAULT_BASE + 2 motor + reason`` (:func:`sensor_fault_code`, :func:`motor_fault_code`),
``LOST_TRACKING_BASE + channel`` (:func:`lost_tracking_status`), ``PLAN_NONFINITE_BASE + input``
(a plan's non-finite input of :data:`PLAN_INPUTS`)."""
PLAN_INPUTS = ("p", "v", "a", "j", "ref_positions", "motor_rpm", "motor_rate", "ref_derivatives")
"""The MPC's inputs, in the order a plan checks them and names the first non-finite one."""
_SENSOR_BASE, _MOTOR_BASE = SENSOR_FAULT_BASE, MOTOR_FAULT_BASE
MOTOR_REASONS = ("weak", "off")


def sensor_fault_code(channel, reason):
    """The kernel code of a stop for a sensor fault: ``channel`` an index of
    :data:`CHANNELS`, ``reason`` an index of :data:`SENSOR_REASONS`."""
    return _SENSOR_BASE + 4 * channel + reason


def motor_fault_code(motor, reason):
    """The kernel code of a stop for a motor fault: ``motor`` 0-3, ``reason`` an index of
    ``("weak", "off")``."""
    return _MOTOR_BASE + 2 * motor + reason


def format_since(t):
    """A time as statuses print it: at least one decimal, at most three (8.0, 8.25, 8.005)."""
    text = f"{float(t):.3f}".rstrip("0")
    return text + "0" if text.endswith(".") else text


def sensor_fault_status(channel, reason, since):
    """``sensor fault: position stuck since 8.0 s``."""
    return f"sensor fault: {CHANNELS[channel]} {SENSOR_REASONS[reason]} since {format_since(since)} s"


def motor_fault_status(motor, reason, since):
    """``motor fault: motor2 off since 8.0 s``."""
    return f"motor fault: motor{motor + 1} {MOTOR_REASONS[reason]} since {format_since(since)} s"


def lost_tracking_status(channel, since):
    """``lost tracking: motors saturated since 0.15 s (then the velocity left its prediction)``:
    a channel's rejection that began while the motors had long been saturated is the vehicle out
    of control, not a sensor fault; the status names the saturation, the first cause."""
    return (f"lost tracking: motors saturated since {format_since(since)} s (then the {CHANNELS[channel]} left its "
            f"prediction)")


def lost_status(t, error):
    """The status of a flight whose true position left the envelope around the reference:
    ``lost at t=... s: position error ... m``."""
    return f"lost at t={t:.3f} s: position error {error:.4g} m"


def kernel_status(code, t, since):
    """The status string of a kernel's non-OK ``code`` at ``t`` (s); ``since`` (s) is
    ``out.scalars[FAULT_SINCE]`` for a fault stop."""
    code = int(code)
    if code in KERNEL_ERRORS:
        return controller_stopped(t, KERNEL_ERRORS[code][1])
    if _SENSOR_BASE <= code < _SENSOR_BASE + 4 * len(CHANNELS) and (code - _SENSOR_BASE) % 4 < len(SENSOR_REASONS):
        return sensor_fault_status((code - _SENSOR_BASE) // 4, (code - _SENSOR_BASE) % 4, since)
    if _MOTOR_BASE <= code < _MOTOR_BASE + 8:
        return motor_fault_status((code - _MOTOR_BASE) // 2, (code - _MOTOR_BASE) % 2, since)
    if LOST_TRACKING_BASE <= code < LOST_TRACKING_BASE + len(CHANNELS):
        return lost_tracking_status(code - LOST_TRACKING_BASE, since)
    if PLAN_NONFINITE_BASE <= code < PLAN_NONFINITE_BASE + len(PLAN_INPUTS):
        return controller_stopped(t, f"MPC input {PLAN_INPUTS[code - PLAN_NONFINITE_BASE]}: must be finite")
    return controller_stopped(t, f"unknown kernel code {code}")


def status_kind(status):
    """The kind a campaign counts a status by: ``"ok"``, ``"lost"``, ``"diverged"``,
    ``"non-finite state"``, ``"controller stopped"``, ``"error"``, or for a fault stop its
    fault (``"sensor fault: position stuck"``, ``"motor fault: motor1 off"``)."""
    if status == STATUS_OK:
        return STATUS_OK
    if status.startswith(("sensor fault: ", "motor fault: ")):
        return status.split(" since ")[0]
    for sep in (" at t=", ":"):
        if sep in status:
            return status.split(sep)[0]
    return status


class FaultResponse(NamedTuple):
    """What a controller does about one kind of fault (docs/design/guard-and-faults.md "Declared responses").

    Attributes
    ----------
    action : str
        ``"predict"``: it rejects the channel and flies on a prediction of it;
        ``"degrade"``: it flies on with the fault (it does not detect it, or needs no
        action), tracking worse; ``"stop"``: it ends the flight with a named status.
    stop_after : float, s
        ``"predict"``: it stops after predicting this long without the channel
        (``inf``: never); ``"stop"``: after this long from the fault's start.
    note : str
        How: the prediction used, why it degrades, what it names.
    """

    action: str
    stop_after: float = float("inf")
    note: str = ""


FAULT_KINDS = tuple((c, k) for c in CHANNELS for k in ("stuck", "garbage", "delayed", "off")) + (
    ("motor", "weak"), ("motor", "off"))
"""Every (unit, type) a controller declares a response to; the motors as one unit ``"motor"``."""


def fault_response(controller, unit, kind):
    """The :class:`FaultResponse` ``controller`` declares for a fault of ``unit`` (a channel
    or ``motor1``-``motor4``) and type ``kind``, or None if it declares none. A controller
    declares its responses as ``fault_responses``, a mapping ``(unit, kind) -> FaultResponse``
    over :data:`FAULT_KINDS`."""
    table = getattr(controller, "fault_responses", None)
    if table is None:
        return None
    return table.get(("motor" if unit.startswith("motor") else unit, kind))
