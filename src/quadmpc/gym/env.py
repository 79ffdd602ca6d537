"""quadmpc's simulated quadrotor as a ``gymnasium.Env`` (``quadmpc/Track-v0``, ``quadmpc/Hover-v0``).

One ``step`` is one attitude step of the closed loop of :func:`quadmpc.sim.simulate` (5 ms,
200 Hz, Sec. 4.2) with the plant's RK4 substeps (1 ms) inside, in one compiled call
(:mod:`quadmpc.gym._kernel`): the plant, the sensor and the state checks are the simulator's
own kernels, so an episode flown with a controller's commands is that controller's flight
(:class:`~quadmpc.gym.ExpertPolicy`, docs/design/gymnasium.md "Gymnasium environment").

Observation (float32, :class:`ObservationLayout`; ``n`` preview points, 10 by default)::

    [0:3]    p_meas - p_ref(t)                  m, world frame (z up)
    [3:6]    v_meas - v_ref(t)                  m/s, world frame
    [6:10]   measured attitude, quaternion w, x, y, z (scalar FIRST; RotorPy and crazyflow
             put it last), body to world, w >= 0
    [10:13]  measured body rates                rad/s, body frame
    [13:17]  motor speeds, normalised as the motors action: -1 omega_min, +1 omega_max
    [17:17+4n] preview point i = 1..n at t + i preview_dt (0.1 s): p_ref - p_meas (m, 3) and
             yaw_ref - yaw_meas wrapped into [-pi, pi) (rad, 1)
    [-1]     time remaining, s

Actions (always a float32 Box in [-1, 1]^4, clipped there; ``normalize_action`` and
``denormalize_action`` convert): ``motors`` the four motor-speed commands, ``omega_min +
(a + 1) / 2 (omega_max - omega_min)`` RPM; ``ctbr`` the collective thrust over
[thrust_min, thrust_max] (N) and the body rates over +-rate_limits (rad/s), flown by an inner
rate loop, the allocation of Eq. (43) and the motor lead.
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Callable, NamedTuple

import gymnasium
import numpy as np
from gymnasium import spaces

from ..control.allocation import Allocator
from ..control.controllers import LeadParams
from ..interfaces import Measurement, command_buffers, lost_status, measurement_buffers
from ..plant import P, RPM, Plant, aero_constants, plant_constants
from ..references import TabulatedReference
from ..faults import fault_tables, fault_work
from ..sensors import garbage_stream, rng_streams
from ..sim.check import flight_status
from . import _kernel as K
from .tasks import StartSpread, Task, build_task

__all__ = ["QuadrotorEnv", "ACTION_MODES", "RewardWeights", "ObservationLayout", "observation_layout", "lost_status",
           "DEFAULT_RATE_LIMITS", "DEFAULT_RATE_GAIN", "ENVELOPE"]

ACTION_MODES = ("motors", "ctbr")
"""``gymnasium.make(..., action_mode=MODE)``: motor speeds, or collective thrust and body rates."""

DEFAULT_RATE_LIMITS = (15.0, 15.0, 10.0)
"""rad/s: the ``ctbr`` body rates at action +-1 (roll, pitch, yaw axes of the body frame). The
paper's flights ask for at most 14.2 rad/s (pitch, Eq. 47's loop) and 6.6 rad/s (yaw, Eq. 45)."""

DEFAULT_RATE_GAIN = (40.0, 40.0, 20.0)
"""1/s: the ``ctbr`` rate loop's gain (a 25 ms time constant on roll and pitch, 50 ms on yaw;
docs/design/gymnasium.md "Actions" gives the measurements behind it)."""

ENVELOPE = 10.0
"""m: an episode whose true position is farther than this from the reference is lost."""


@dataclass(frozen=True)
class RewardWeights:
    """The default reward ``exp(-(e^T Q e + du^T R du))``, and ``-termination_penalty`` on the
    step that terminates.

    ``e`` are the true errors at the new time, ``du`` the change of the (clipped, normalised)
    action since the previous step (at the first step: since the action that holds the start).

    Attributes
    ----------
    position : float, 1/m^2, Q's weight on each axis of p - p_ref
    velocity : float, s^2/m^2, on v - v_ref
    yaw : float, 1/rad^2, on the yaw error wrapped into [-pi, pi)
    action : float, R's weight on each component of du
    termination_penalty : float
    """

    position: float = 1.0
    velocity: float = 0.1
    yaw: float = 0.1
    action: float = 0.01
    termination_penalty: float = 10.0

    def __post_init__(self):
        for k in ("position", "velocity", "yaw", "action", "termination_penalty"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.0):
                raise ValueError(f"reward weight {k}: must be a finite number >= 0, got {v!r}")

    def array(self):
        """The weights of Q and R as the kernel reads them: position, velocity, yaw, action."""
        return np.array([self.position, self.velocity, self.yaw, self.action], float)


class ObservationLayout(NamedTuple):
    """Named slices of the observation vector (see the module docstring for units).

    Attributes
    ----------
    position_error, velocity_error, quaternion_wxyz, body_rates, motor_speeds : slice
    preview : slice
        ``obs[preview].reshape(n_preview, 4)``: per point p_ref - p_meas (3) and the yaw offset.
    time_remaining : slice
    n_preview : int
    """

    position_error: slice
    velocity_error: slice
    quaternion_wxyz: slice
    body_rates: slice
    motor_speeds: slice
    preview: slice
    time_remaining: slice
    n_preview: int

    @property
    def size(self):
        return self.time_remaining.stop


def observation_layout(n_preview):
    """The :class:`ObservationLayout` with ``n_preview`` preview points."""
    p = K.O_PREVIEW + K.PREVIEW_WIDTH * n_preview
    return ObservationLayout(slice(K.O_PERR, K.O_PERR + 3), slice(K.O_VERR, K.O_VERR + 3),
                             slice(K.O_QUAT, K.O_QUAT + 4), slice(K.O_RATE, K.O_RATE + 3),
                             slice(K.O_MOTOR, K.O_MOTOR + 4), slice(K.O_PREVIEW, p), slice(p, p + 1), n_preview)


_SCALARS = {"t", "step", "yaw_ref", "thrust_cmd", "saturated", "reward_position", "reward_velocity", "reward_yaw",
            "reward_action"}


class _Built(NamedTuple):
    """A task and its tables (all but the sensor's uniforms), for the options that gave them."""

    options: dict
    task: Task
    reference: TabulatedReference
    n_steps: int
    F: np.ndarray
    TAU: np.ndarray
    WND: np.ndarray


class _VehicleParts(NamedTuple):
    """What the kernel needs of a vehicle: its plant constants, Eq. (43)'s arrays, the rate loop's
    motor lead and what actions -1 and +1 command."""

    plant: object
    alloc: object
    aero: object
    lead: LeadParams
    action_lo: np.ndarray
    action_hi: np.ndarray


class QuadrotorEnv(gymnasium.Env):
    """A quadrotor flying a reference, one attitude step per ``step``.

    Parameters
    ----------
    action_mode : "motors" or "ctbr"
    options : mapping, optional
        The task of every episode (:func:`quadmpc.gym.tasks.build_task`); ``reset(options=...)``
        overrides keys for one episode. Empty: the hover task (``quadmpc/Track-v0`` registers
        ``{"scenario": "aggressive"}``).
    dt_attitude, dt_physics : float, s
        One step, and the RK4 substep inside it (a whole fraction of it).
    preview_points : int
        Reference points in the observation (0: none).
    preview_dt : float, s
        Between two preview points; a whole multiple of ``dt_attitude``.
    rate_limits : (3,) rad/s
        ``ctbr``: body rates at action +-1.
    rate_gain : (3,) 1/s
        ``ctbr``: gain of the rate loop.
    start_spread : StartSpread
        A random start around the task's initial state, from ``self.np_random``.
    envelope : float, m
        Terminate when the true position is farther than this from the reference.
    max_position, max_speed, max_rate : float
        The limits of :class:`quadmpc.sim.SimConfig` (m per axis, m/s, rad/s).
    reward_weights : RewardWeights
    reward_fn : callable, optional
        ``reward_fn(info, terminated) -> float`` replaces the default reward; ``info`` holds
        every term (:attr:`info_keys`).
    render_mode : None
        No rendering.
    """

    metadata = {"render_modes": []}

    def __init__(self, action_mode="motors", options=None, *, dt_attitude=5e-3, dt_physics=1e-3, preview_points=10,
                 preview_dt=0.1, rate_limits=DEFAULT_RATE_LIMITS, rate_gain=DEFAULT_RATE_GAIN,
                 start_spread=StartSpread(), envelope=ENVELOPE, max_position=1e3, max_speed=100.0, max_rate=200.0,
                 reward_weights=RewardWeights(), reward_fn: Callable | None = None, render_mode=None):
        if action_mode not in ACTION_MODES:
            raise ValueError(f"action_mode: expected one of {', '.join(ACTION_MODES)}, got {action_mode!r}")
        if render_mode is not None:
            raise ValueError(f"render_mode: this environment does not render, got {render_mode!r}")
        self.render_mode = None
        self.action_mode = action_mode
        self._mode = ACTION_MODES.index(action_mode)
        self.dt = _positive("dt_attitude", dt_attitude)
        self.dt_physics = _positive("dt_physics", dt_physics)
        self._n_sub = _whole("dt_attitude", self.dt / self.dt_physics, "dt_physics")
        if isinstance(preview_points, bool) or not isinstance(preview_points, (int, np.integer)) or preview_points < 0:
            raise ValueError(f"preview_points: expected an integer >= 0, got {preview_points!r}")
        self.preview_points = int(preview_points)
        self.preview_dt = _positive("preview_dt", preview_dt)
        self._stride = _whole("preview_dt", self.preview_dt / self.dt, "dt_attitude")
        self.rate_limits = _positive_vector("rate_limits", rate_limits)
        self.rate_gain = _positive_vector("rate_gain", rate_gain)
        if not isinstance(start_spread, StartSpread):
            raise ValueError(f"start_spread: expected a quadmpc.gym.StartSpread, got {type(start_spread).__name__}")
        self.start_spread = start_spread
        self._limits = np.array([_positive("max_position", max_position), _positive("max_speed", max_speed),
                                 _positive("max_rate", max_rate), _positive("envelope", envelope)])
        if not isinstance(reward_weights, RewardWeights):
            raise ValueError(f"reward_weights: expected a quadmpc.gym.RewardWeights, "
                             f"got {type(reward_weights).__name__}")
        self.reward_weights = reward_weights
        if reward_fn is not None and not callable(reward_fn):
            raise ValueError(f"reward_fn: expected a callable reward_fn(info, terminated), got {reward_fn!r}")
        self.reward_fn = reward_fn
        self._default_options = dict(options or {})
        self.layout = observation_layout(self.preview_points)
        n = self.layout.size
        low, high = np.full(n, -np.inf, np.float32), np.full(n, np.inf, np.float32)
        for sl in (self.layout.quaternion_wxyz, self.layout.motor_speeds):
            low[sl], high[sl] = -1.0, 1.0
        low[self.layout.time_remaining] = 0.0
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        self._info_keys = [(k, s, k in _SCALARS) for k, s in _info_slices()
                           if k != "reward" and not (k == "w_cmd" and self._mode == K.MOTORS)]
        self._built = None          # the last _Built
        self._in_use = None         # the _Built of the constants and tables in use
        self._handle = None
        self._per_vehicle = {}
        self.episode = 0
        self._done = True
        self._use_task(self._task_for(self._default_options))  # checks the default options now

    # ------------------------------------------------------------------------------
    # Tasks and tables
    # ------------------------------------------------------------------------------
    def _task_for(self, options):
        """The task of ``options`` and its tables, rebuilt only when the options change."""
        if self._built is not None and _same_options(self._built.options, options):
            return self._built
        task = build_task(options)
        n_steps = int(round(task.t_final / self.dt))
        if n_steps < 1:
            raise ValueError(f"options['t_final']: {task.t_final:g} s is shorter than one step ({self.dt:g} s)")
        n_table = n_steps + 1 + self.preview_points * self._stride
        reference = TabulatedReference(task.reference, 0.0, self.dt, n_table)
        stages = 2 * self._n_sub + 1
        d = task.disturbance
        if d.force_W is None and d.torque_B is None:
            F = TAU = np.zeros((n_steps + 1, stages, 3))
        else:
            plant = Plant(task.vehicle, self.dt_physics, d)
            F, TAU = np.empty((n_steps + 1, stages, 3)), np.empty((n_steps + 1, stages, 3))
            for k in range(n_steps + 1):
                F[k], TAU[k] = plant.disturbance_samples(k * self.dt, self._n_sub)
        if task.wind is None or not task.vehicle.has_aero:
            WND = np.zeros((n_steps + 1, stages, 3))
        else:   # Plant.wind_samples' RK4 stage times of every step, as the compiled loop samples them
            offsets = np.arange(stages) * (0.5 * self.dt_physics)
            WND = Plant(task.vehicle, self.dt_physics, wind=task.wind).winds(
                (np.arange(n_steps + 1) * self.dt)[:, None] + offsets[None, :])
        self._built = _Built(dict(options), task, reference, n_steps, F, TAU, np.ascontiguousarray(WND))
        return self._built

    def _vehicle_parts(self, vehicle):
        parts = self._per_vehicle.get(vehicle)
        if parts is None:
            pc = plant_constants(vehicle)
            alloc = Allocator(vehicle).arrays
            lead = LeadParams(math.exp(-vehicle.k_m * self.dt), True, float(vehicle.omega_min),
                              float(vehicle.omega_max), self.dt, True)
            if self._mode == K.MOTORS:
                lo, hi = np.full(4, vehicle.omega_min), np.full(4, vehicle.omega_max)
            else:
                lo = np.array([vehicle.thrust_min, *(-self.rate_limits)])
                hi = np.array([vehicle.thrust_max, *self.rate_limits])
            parts = self._per_vehicle[vehicle] = _VehicleParts(pc, alloc, aero_constants(vehicle), lead, lo, hi)
        return parts

    def _use_task(self, built):
        self._in_use = built
        task = built.task
        self._faults = fault_tables(task.faults, self.dt)
        self.task, self.reference, self.n_steps = task, built.reference, built.n_steps
        v = self._vehicle_parts(task.vehicle)
        self._action_lo, self._action_hi = v.action_lo, v.action_hi
        self._consts = K.EnvConstants(v.plant, v.alloc, v.lead, self._mode, self._n_sub, self.dt_physics, self.dt,
                                      built.n_steps, v.action_lo, v.action_hi, self.rate_gain, self._limits,
                                      not task.noise.is_zero, task.noise.amplitudes(), self.preview_points,
                                      self._stride, self.reward_weights.array(), v.aero)
        self._F, self._TAU, self._WND = built.F, built.TAU, built.WND

    # ------------------------------------------------------------------------------
    # The gymnasium API
    # ------------------------------------------------------------------------------
    def reset(self, *, seed=None, options=None):
        """Start an episode. ``options`` (keys of :data:`quadmpc.gym.tasks.TASK_OPTIONS`) override
        the constructor's for this episode (one naming a reference replaces the constructor's).
        Draws, in this order, from ``self.np_random``: the start spread (12 uniforms, if any), then
        the sensor's uniforms ((n_steps + 1) x 15, if the task has observation errors and no
        ``sensor_seed``), then a garbage fault's ((n_steps + 1) x 20, if the task has one and no
        ``sensor_seed``)."""
        self._start(seed, options)
        return self._obs.copy(), self._info(K.OK)

    def _start(self, seed, options):
        """:meth:`reset` without its ``info``."""
        self._done = True            # until this reset has succeeded
        state, tables, same_task = self._episode(seed, options)
        c = self._consts
        # the same task and layout: the new episode's numbers go into the handle's arrays (typing a
        # new handle's named tuples and looking up its entry point was most of a profiled reset)
        if not (same_task and self._handle is not None and _refill((self._state, self._tables), (state, tables))):
            self._state, self._tables = state, tables
            self._handle = K.make_handle(c, state, tables)
            self._step_kernel = _entry_point(K.step_handle, (np.zeros(4), 0, self._handle))
            self._observe_kernel = _entry_point(K.observe_handle, (0, self._handle))
        code = self._observe_kernel(0, self._handle)
        if code != K.OK:
            raise self._unflyable(code)
        self._k, self._done = 0, False
        self._obs = self._state.obs.copy()

    def _unflyable(self, code):
        """The error of a reset whose initial state fails the checks (code ``code``)."""
        return ValueError(f"options: the initial state cannot be flown "
                          f"({flight_status(code, 0.0, self._state.value, self._limits)})")

    def _episode(self, seed, options):
        """A new episode's draws and initial numbers: ``(EnvState, EnvTables, same_task)``, fresh
        arrays (the observation not yet made), ``same_task`` whether the task's constants and
        tables are those of the last episode (a vector environment's worlds start this way, then
        copy the arrays into their rows)."""
        super().reset(seed=seed)
        merged = _merge(self._default_options, options)
        built = self._task_for(merged)
        same_task = built is self._in_use
        if not same_task:
            self._use_task(built)
        task, c = self.task, self._consts
        x = np.array(task.x0, dtype=float)
        if not self.start_spread.is_zero:
            x = self.start_spread.draw(x, self.np_random)
        n_rows = self.n_steps + 1
        if not c.noisy:
            E = _NO_UNIFORMS                    # never read
        elif task.sensor_seed is not None:   # simulate(seed=sensor_seed)'s stream, drawn as the compiled loop does
            E = rng_streams(task.sensor_seed, 1)[0].uniform(-1.0, 1.0, size=(n_rows, 15))
        else:
            E = self.np_random.uniform(-1.0, 1.0, size=(n_rows, 15))
        ref = self.reference
        ft = self._faults
        garbage = garbage_stream(task.sensor_seed) if task.sensor_seed is not None else self.np_random
        fw = fault_work(ft, c.plant.D, self.n_steps, garbage)     # draws only with a garbage fault
        tables = K.EnvTables(ref.D, ref.Y, E, self._F, self._TAU, ft, fw, self._WND)
        info = np.zeros(K.INFO_SIZE)
        action0 = self.normalize_action(self._holding_command(x), dtype=np.float64)
        info[K.I_ACTION:K.I_ACTION + 4] = action0
        state = K.EnvState(x, measurement_buffers(), action0.copy(), np.zeros(8), np.zeros(18), np.eye(3),
                           command_buffers(), np.zeros(self.layout.size, np.float32), info, np.zeros(1), np.zeros(6),
                           np.zeros((6, 17)))
        info[K.I_RPMCMD:K.I_RPMCMD + 4] = x[13:17]          # the command that holds the start
        wrench = task.vehicle.mixer @ (x[13:17] ** 2)
        info[K.I_TORQUE:K.I_TORQUE + 3], info[K.I_THRUST] = wrench[:3], wrench[3]
        if self._mode == K.CTBR:
            info[K.I_WCMD:K.I_WCMD + 3] = x[10:13]
        self.episode += 1
        return state, tables, same_task

    def step(self, action):
        """One attitude step under ``action`` (4 numbers in [-1, 1], clipped; float64 actions are
        used as given, float32 ones exactly as float32)."""
        if self._done:
            raise RuntimeError("step: the episode is over (or not started); call reset()")
        a = np.ascontiguousarray(action, dtype=np.float64)
        if a.shape != (4,):
            raise ValueError(f"action: expected 4 numbers in [-1, 1], got shape {a.shape}")
        code = self._step_kernel(a, self._k, self._handle)
        if code not in (K.BAD_COMMAND, K.ALLOCATION):
            self._k += 1
        obs = self._state.obs        # a non-finite state's: zeros where non-finite (step_handle)
        terminated = code != K.OK
        truncated = not terminated and self._k == self.n_steps
        self._done = terminated or truncated
        info = self._info(code)
        if self.reward_fn is None:
            reward = -self.reward_weights.termination_penalty if terminated else float(self._state.info[K.I_REWARD])
        else:
            reward = float(self.reward_fn(info, terminated))
        self._obs = obs.copy()
        return obs.copy(), reward, terminated, truncated, info

    def _info(self, code):
        buf = self._state.info.copy()
        values = buf.tolist()        # one conversion for every scalar
        info = {k: (values[s] if scalar else buf[s]) for k, s, scalar in self._info_keys}
        state = info["state"]
        info["p"], info["rpm"] = state[P], state[RPM]
        info["step"] = int(values[K.I_STEP])
        info["saturated"] = bool(values[K.I_SAT])
        info["termination_reason"] = flight_status(code, info["t"], self._state.value, self._limits)
        return info

    def _twin(self):
        """A new environment with this one's settings, sharing its task tables (read only) until a
        reset's options differ, not yet reset: a vector environment's next world."""
        twin = copy.copy(self)
        twin._np_random, twin._np_random_seed = None, None
        twin.episode, twin._done, twin._handle = 0, True, None
        return twin

    # ------------------------------------------------------------------------------
    # Actions, state, measurement
    # ------------------------------------------------------------------------------
    def normalize_action(self, command, dtype=np.float32):
        """The action (in [-1, 1], clipped) that commands ``command``: ``motors`` 4 motor speeds
        (RPM); ``ctbr`` [thrust (N), wx, wy, wz (rad/s, body frame)]."""
        u = np.asarray(command, dtype=np.float64)
        a = 2.0 * (u - self._action_lo) / (self._action_hi - self._action_lo) - 1.0
        return np.clip(a, -1.0, 1.0).astype(dtype)

    def denormalize_action(self, action):
        """The command (RPM, or [N, rad/s x 3]) an action in [-1, 1] gives (clipped first)."""
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        return self._action_lo + (a + 1.0) * 0.5 * (self._action_hi - self._action_lo)

    def _holding_command(self, x):
        """The command that holds state ``x``: its motor speeds, or its thrust and body rates."""
        if self._mode == K.MOTORS:
            return x[13:17]
        rpm2 = x[13:17] ** 2
        return np.array([float(self.task.vehicle.mixer[3] @ rpm2), *x[10:13]])

    @property
    def action_bounds(self):
        """``(lo, hi)``: the commands actions -1 and +1 give (copies; RPM, or [N, rad/s x 3])."""
        return self._action_lo.copy(), self._action_hi.copy()

    @property
    def state(self):
        """The true state (17,), :mod:`quadmpc.plant` layout (a copy)."""
        return self._state.x.copy()

    def set_state(self, x):
        """Overwrite the true state (17,) as it is, unchecked (perturbation and fault experiments);
        the next ``step`` integrates from it and checks the result."""
        x = np.asarray(x, dtype=float)
        if x.shape != (17,):
            raise ValueError(f"set_state: expected 17 numbers (quadmpc.plant layout), got shape {x.shape}")
        self._state.x[:] = x

    @property
    def measurement(self):
        """The latest :class:`~quadmpc.interfaces.Measurement`: what a controller in
        :func:`quadmpc.sim.simulate` sees at this step."""
        mb = self._state.mb
        return Measurement(self._k * self.dt, mb.p_W.copy(), mb.v_W.copy(), mb.a_W.copy(), mb.R_WB.copy(),
                           mb.w_B.copy(), mb.valid.astype(bool))

    @property
    def compiled_step(self):
        """``(kernel, handle)``: ``kernel(action, k, handle) -> code`` is this episode's step as
        ``step`` calls it (``action`` float64 (4,), ``k`` the step index), for benchmarks."""
        return self._step_kernel, self._handle

    @property
    def kernel_arguments(self):
        """The episode's ``(EnvConstants, EnvState, EnvTables)``, the named tuples behind the handle
        (``_kernel.env_step(action, k, *kernel_arguments)`` is the step), for benchmarks and tests."""
        return self._consts, self._state, self._tables

    @property
    def step_index(self):
        """Attitude steps flown in this episode (the index of the latest measurement)."""
        return self._k

    @property
    def observation(self):
        """The latest observation (a copy)."""
        return self._obs.copy()

    @property
    def info_keys(self):
        """The keys of ``info`` (docs/guide/gymnasium.md)."""
        return tuple(k for k, _, _ in self._info_keys) + ("p", "rpm", "termination_reason")


_ENTRIES = {}

_NO_UNIFORMS = np.zeros((1, 15))
"""The sensor's uniforms of a task without observation errors (the kernel reads row 0 only with
errors, as the compiled loop)."""


def _entry_point(kernel, example):
    """The compiled function of ``kernel`` for the types of ``example``, looked up once: the
    dispatcher would resolve the types again at every call."""
    from numba import typeof
    sig = tuple(typeof(a) for a in example)
    entry = _ENTRIES.get(sig)
    if entry is None:
        kernel.compile(sig)
        entry = _ENTRIES[sig] = kernel.overloads[sig].entry_point
    return entry


def _refill(old, new, skip=()):
    """Copies every array of ``new`` into the same place of ``old`` (named tuples of arrays, nested)
    and returns True, or returns False and copies nothing when their layouts differ (a shape, a
    dtype, a non-array field). Arrays of ``old`` in ``skip`` (by identity) are left as they are."""
    pairs = []

    def walk(a, b):
        if isinstance(a, np.ndarray):
            if not (isinstance(b, np.ndarray) and a.shape == b.shape and a.dtype == b.dtype):
                return False
            if not any(a is x for x in skip):
                pairs.append((a, b))
            return True
        if isinstance(a, tuple):
            return type(a) is type(b) and len(a) == len(b) and all(walk(x, y) for x, y in zip(a, b))
        return type(a) is type(b) and a == b

    if not walk(old, new):
        return False
    for a, b in pairs:
        if a is not b:
            a[...] = b
    return True


def _info_slices():
    offsets = K._offsets(K.INFO_LAYOUT)
    return [(k, slice(o, o + n)) if n > 1 else (k, o) for (k, n), o in zip(K.INFO_LAYOUT, offsets)]


def _positive(name, value):
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a positive number, got {value!r}") from None
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"{name}: expected a positive number, got {value!r}")
    return v


def _positive_vector(name, value):
    try:
        v = np.array(value, dtype=float).reshape(3)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected 3 positive numbers, got {value!r}") from None
    if not (np.all(np.isfinite(v)) and np.all(v > 0.0)):
        raise ValueError(f"{name}: expected 3 positive numbers, got {value!r}")
    return v


def _whole(name, ratio, of):
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ValueError(f"{name}: must be a whole multiple of {of}")
    return int(round(ratio))


_SOURCES = ("scenario", "waypoints", "reference")


def _merge(defaults, options):
    """The constructor's options overridden by ``options``; one that names a reference (a
    scenario, waypoints, a reference object) replaces the constructor's reference."""
    options = dict(options or {})
    if any(options.get(k) is not None for k in _SOURCES):
        defaults = {k: v for k, v in defaults.items() if k not in _SOURCES}
    return {**defaults, **options}


def _same_options(a, b):
    """Whether two option mappings give the same task (values compared by identity, or by value for
    plain data), so a reset with the same options reuses the tables."""
    if a.keys() != b.keys():
        return False
    for k in a:
        x, y = a[k], b[k]
        if x is y:
            continue
        if isinstance(x, (str, int, float, tuple, type(None))) and type(x) is type(y) and x == y:
            continue
        if isinstance(x, np.ndarray) and isinstance(y, np.ndarray) and np.array_equal(x, y):
            continue
        return False
    return True
