"""Watch a flight: a flight log as a 3D animation (matplotlib), written as GIF or MP4.

Each frame shows the reference path (the log's ``x_ref, y_ref, z_ref``), the trail flown
so far, the vehicle at its attitude (body axes x red, y green, z blue; arms and the four
rotor discs at the vehicle's rotor positions, drawn enlarged so that a 4 cm Crazyflie is
visible in a 6 m scene; the scale is printed) and a time stamp. By default the animation
plays in real time: frame ``k`` shows the log at ``t0 + k * interval``, with the frame
interval chosen so that there are at least :data:`MIN_FRAMES` and about
:data:`TARGET_FRAMES` frames (a 3D frame takes ~0.1 s to draw and encode).

GIF stores frame delays in hundredths of a second and browsers slow down delays below
20 ms, so the interval is a whole number of 10 ms from 20 to 100 ms; a flight shorter
than ``(MIN_FRAMES - 1) * 20 ms`` = 0.98 s plays slower than real time (the factor is
shown and returned).

No backend is chosen here (docs/design/results-and-output.md "Animations"); the CLI uses Agg. matplotlib is
imported on first use.
"""
from __future__ import annotations

import math
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["AnimationTiming", "animation_timing", "FlightScene", "flight_scene", "flight_animation", "save_animation",
           "write_flight_animation",
           "MIN_FRAMES", "TARGET_FRAMES", "VEHICLE_SCREEN_SHARE", "animation_format"]

MIN_FRAMES = 50
"""Fewest frames of an animation."""

TARGET_FRAMES = 200
"""Frames of a real-time animation where the interval allows (flights of 4 to 20 s); shorter
flights get 20 ms frames, longer ones 100 ms frames."""

_MIN_INTERVAL_MS = 20   # browsers play GIF delays below 20 ms at 100 ms
_MAX_INTERVAL_MS = 100  # 10 frames a second: slower looks jerky
_GIF_TICK_MS = 10       # GIF delays are in hundredths of a second

VEHICLE_SCREEN_SHARE = 0.1
"""The drawn arm length as a share of the scene's largest extent (the vehicle is enlarged to it,
never shrunk)."""

_AXIS_COLORS = ("tab:red", "tab:green", "tab:blue")


@dataclass(frozen=True)
class AnimationTiming:
    """When each frame is.

    Attributes
    ----------
    interval_ms : int
        Time between frames on screen, ms.
    frame_times : numpy.ndarray
        (n,) flight time shown by each frame, s.
    slowdown : float
        Screen time over flight time: 1.0 is real time.
    """

    interval_ms: int
    frame_times: np.ndarray
    slowdown: float

    @property
    def n_frames(self):
        return int(self.frame_times.size)


def animation_timing(t0, t1, interval_ms=None, min_frames=MIN_FRAMES):
    """Frame times for a flight from ``t0`` to ``t1`` (s), in real time where possible.

    Parameters
    ----------
    t0, t1 : float
        First and last time of the log, s.
    interval_ms : int, optional
        Frame interval, ms (a multiple of 10, at least 20). By default the multiple of 10 ms
        that gives about :data:`TARGET_FRAMES` frames, within 20 ... 100 ms.
    min_frames : int
        Fewest frames; a flight too short for them at 20 ms is slowed down.

    Returns
    -------
    AnimationTiming
    """
    span = float(t1) - float(t0)
    if not (math.isfinite(span) and span > 0.0):
        raise ValueError(f"animation: the log spans no time ({t0} to {t1} s)")
    if interval_ms is None:
        fit = _GIF_TICK_MS * math.ceil(1e3 * span / (TARGET_FRAMES - 1) / _GIF_TICK_MS - 1e-9)
        interval_ms = int(min(_MAX_INTERVAL_MS, max(_MIN_INTERVAL_MS, fit)))
    elif (isinstance(interval_ms, bool) or not isinstance(interval_ms, (int, np.integer))
          or interval_ms < _MIN_INTERVAL_MS or interval_ms % _GIF_TICK_MS):
        raise ValueError(f"animation interval: expected a multiple of 10 ms of at least 20 ms, got {interval_ms!r}")
    step = 1e-3 * interval_ms
    n = int(math.floor(span / step + 1e-9)) + 1
    if n >= min_frames:
        return AnimationTiming(int(interval_ms), float(t0) + step * np.arange(n), 1.0)
    times = np.linspace(float(t0), float(t1), min_frames)
    return AnimationTiming(int(interval_ms), times, step / (times[1] - times[0]))


def _rotor_circle(n=24):
    a = np.linspace(0.0, 2.0 * np.pi, n + 1)
    return np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], axis=-1)


@dataclass
class FlightScene:
    """The figure of a flight animation and how to draw its frames.

    Attributes
    ----------
    fig : matplotlib.figure.Figure
    timing : AnimationTiming
    vehicle_scale : float
        Drawing scale of the vehicle (1 = true size).
    draw : callable
        ``draw(k)`` puts frame ``k`` into ``fig`` and returns the artists it changed: the
        trail, the time stamp, the arms (one per rotor), the rotor discs, the body axes x, y, z.
    """

    fig: object
    timing: AnimationTiming
    vehicle_scale: float
    draw: object


def flight_animation(log, vehicle, title=None, interval_ms=None, figsize=(6.4, 5.6), scale=None):
    """A matplotlib animation of a flight (:func:`flight_scene` played frame after frame).

    Returns
    -------
    matplotlib.animation.FuncAnimation
        With the attributes ``timing`` (:class:`AnimationTiming`) and ``scene``
        (:class:`FlightScene`); save it with :func:`save_animation`.
    """
    from matplotlib.animation import FuncAnimation
    scene = flight_scene(log, vehicle, title=title, interval_ms=interval_ms, figsize=figsize, scale=scale)
    anim = FuncAnimation(scene.fig, scene.draw, frames=scene.timing.n_frames, interval=scene.timing.interval_ms,
                         blit=False, repeat=True)
    anim.timing, anim.scene = scene.timing, scene
    return anim


def flight_scene(log, vehicle, title=None, interval_ms=None, figsize=(6.4, 5.6), scale=None):
    """The figure of a flight animation, with a function that draws any frame (for stills too).

    Parameters
    ----------
    log : FlightLog
        The flight (``quadmpc.sim.FlightLog``): positions, quaternions and the reference.
    vehicle : Vehicle
        Its rotor positions draw the frame (``rotor_positions``, body frame, m).
    title : str, optional
    interval_ms : int, optional
        See :func:`animation_timing`; real time by default.
    figsize : (float, float), inches
    scale : float, optional
        Drawing scale of the vehicle (1 = true size); by default it is enlarged so that its
        arm is :data:`VEHICLE_SCREEN_SHARE` of the scene.

    Returns
    -------
    FlightScene
    """
    import matplotlib.pyplot as plt

    from .so3 import quat_to_rot

    t = np.asarray(log.t, dtype=float)
    if t.size < 2:
        raise ValueError("animation: the log has fewer than 2 rows")
    pos = np.asarray(log.position(), dtype=float)
    ref = np.asarray(log.reference_position(), dtype=float)
    quat = np.asarray(log[["qw", "qx", "qy", "qz"]], dtype=float)
    timing = animation_timing(t[0], t[-1], interval_ms)
    rows = np.clip(np.searchsorted(t, timing.frame_times - 1e-9), 0, t.size - 1)

    finite = np.vstack([p for p in (pos, ref) if np.all(np.isfinite(p))] or [np.zeros((1, 3))])
    lo, hi = finite.min(axis=0), finite.max(axis=0)
    centre, extent = 0.5 * (lo + hi), float(max(np.max(hi - lo), 1.0))
    rotors = np.asarray(vehicle.rotor_positions, dtype=float)
    arm = float(np.max(np.linalg.norm(rotors, axis=1)))
    if scale is None:
        scale = max(1.0, VEHICLE_SCREEN_SHARE * extent / arm)
    rotors_drawn = scale * rotors
    disc = 0.45 * scale * arm * _rotor_circle()
    axis_len = 1.3 * scale * arm

    fig = plt.figure(figsize=figsize)
    ax = fig.add_subplot(projection="3d")
    half = 0.5 * extent + 1.5 * scale * arm
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1))  # equal scales: the attitude is seen undistorted
    ax.set_xlabel("x (m)"), ax.set_ylabel("y (m)"), ax.set_zlabel("z (m)")
    ax.set_title(title or f"{vehicle.name}", fontsize=10)
    ax.plot(*ref.T, color="tab:blue", lw=0.8, alpha=0.6, label="reference")
    trail, = ax.plot([], [], [], color="black", lw=1.2, label="flown")
    arms = [ax.plot([], [], [], color="0.3", lw=2.0)[0] for _ in range(len(rotors))]
    discs = [ax.plot([], [], [], color="tab:orange" if s > 0 else "tab:purple", lw=1.2)[0]
             for s in vehicle.rotor_spins]
    body_axes = [ax.plot([], [], [], color=c, lw=2.0)[0] for c in _AXIS_COLORS]
    stamp = ax.text2D(0.02, 0.95, "", transform=ax.transAxes, fontsize=10, family="monospace")
    size = f"vehicle drawn {scale:.3g}x its size; " if scale > 1.0 else ""
    fig.text(0.01, 0.01, size + "body axes x red, y green, z blue; rotors CCW orange, CW purple", fontsize=7)
    ax.legend(loc="upper right", fontsize=7)
    slow = "" if timing.slowdown == 1.0 else f"  ({timing.slowdown:.2g}x slower)"

    def draw(k):
        i = rows[k]
        p = pos[i]
        q = quat[i]
        R = quat_to_rot(q / np.linalg.norm(q)) if np.all(np.isfinite(q)) else np.eye(3)
        trail.set_data_3d(pos[:i + 1, 0], pos[:i + 1, 1], pos[:i + 1, 2])
        for line, r in zip(arms, rotors_drawn):
            end = p + R @ r
            line.set_data_3d([p[0], end[0]], [p[1], end[1]], [p[2], end[2]])
        for line, r in zip(discs, rotors_drawn):
            ring = p + (R @ (r + disc).T).T
            line.set_data_3d(ring[:, 0], ring[:, 1], ring[:, 2])
        for line, e in zip(body_axes, R.T):
            end = p + axis_len * e
            line.set_data_3d([p[0], end[0]], [p[1], end[1]], [p[2], end[2]])
        stamp.set_text(f"t = {timing.frame_times[k]:6.2f} s{slow}")
        return [trail, stamp, *arms, *discs, *body_axes]

    return FlightScene(fig, timing, float(scale), draw)


def animation_format(preferred=None):
    """``"mp4"`` when ``ffmpeg`` is on PATH (or ``preferred`` says so), else ``"gif"``."""
    if preferred is not None:
        if preferred not in ("gif", "mp4"):
            raise ValueError(f"animation format: expected 'gif' or 'mp4', got {preferred!r}")
        if preferred == "mp4" and shutil.which("ffmpeg") is None:
            raise ValueError("animation format 'mp4' needs ffmpeg on PATH")
        return preferred
    return "mp4" if shutil.which("ffmpeg") else "gif"


def save_animation(anim, path, dpi=80):
    """Write ``anim`` to ``path``: ``.gif`` through pillow, ``.mp4`` through ffmpeg. Returns the path."""
    import matplotlib.pyplot as plt
    from matplotlib.animation import FFMpegWriter, PillowWriter

    path = Path(path)
    fps = 1e3 / anim.timing.interval_ms
    suffix = path.suffix.lower()
    if suffix == ".gif":
        writer = PillowWriter(fps=fps)
    elif suffix == ".mp4":
        animation_format("mp4")
        writer = FFMpegWriter(fps=fps, codec="h264", extra_args=["-pix_fmt", "yuv420p"])
    else:
        raise ValueError(f"{path}: an animation is written as .gif or .mp4")
    anim.save(str(path), writer=writer, dpi=dpi)
    plt.close(anim.scene.fig)
    return path


def write_flight_animation(log, vehicle, path_stem, title=None, fmt=None, dpi=80):
    """Animate a flight and write it as ``path_stem`` + ``.mp4`` (ffmpeg) or ``.gif``.

    Returns
    -------
    (Path, AnimationTiming)
    """
    anim = flight_animation(log, vehicle, title=title)
    path = Path(f"{path_stem}.{animation_format(fmt)}")
    return save_animation(anim, path, dpi=dpi), anim.timing
