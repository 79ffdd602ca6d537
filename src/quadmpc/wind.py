"""Wind at the vehicle: a constant vector, a discrete 1-cosine gust, Dryden turbulence.

A wind is a callable ``t -> (3,)``, world frame (z up), m/s, with :meth:`Wind.many` for an
array of times; :func:`quadmpc.simulate` and :class:`~quadmpc.plant.Plant` take one as
``wind=``. It acts on the vehicle only through the aerodynamic terms of the plant (the air-
relative velocity ``v - wind``, docs/design/aerodynamics-and-wind.md "Aerodynamics and wind"), so not at all on a
vehicle without aerodynamic coefficients (the paper's). Winds add: ``ConstantWind(...) +
DiscreteGust(...)``.

Dryden turbulence follows MIL-F-8785C's low-altitude model (Sec. 3.7.2.3; the formulas are in
docs/design/aerodynamics-and-wind.md "Aerodynamics and wind"): the length scales and intensities from the altitude and the wind speed at
20 ft, the forming filters' spectra at the airspeed ``V`` with which the frozen turbulence
field passes the vehicle, each filter discretised exactly (zero-order-hold noise, Van Loan)
and driven by a seeded numpy generator.
"""
from __future__ import annotations

import functools
import math

import numpy as np
from numba import njit
from scipy.linalg import expm, solve_continuous_lyapunov

from ._nbvec import NB

__all__ = ["Wind", "ConstantWind", "DiscreteGust", "DrydenWind", "dryden_scales", "dryden_psd",
           "dryden_correlation", "FT", "KNOT", "wind_from_spec", "WIND_KINDS"]

FT = 0.3048
"""Metres per foot (MIL-F-8785C writes its scales in feet)."""
KNOT = 1852.0 / 3600.0
"""Metres per second per knot."""


class Wind:
    """A wind field along the flight: ``wind(t)`` (3,) and ``wind.many(ts)`` (``ts.shape + (3,)``),
    world frame, m/s."""

    def many(self, ts):  # pragma: no cover - every wind defines it
        raise NotImplementedError

    def __call__(self, t):
        return self.many(np.array([float(t)]))[0]

    def __add__(self, other):
        if not isinstance(other, Wind):
            return NotImplemented
        return _SumWind(self, other)


class _SumWind(Wind):
    def __init__(self, a, b):
        self.parts = (a, b)

    def many(self, ts):
        return self.parts[0].many(ts) + self.parts[1].many(ts)

    def __repr__(self):
        return f"{self.parts[0]!r} + {self.parts[1]!r}"


def _vec3(value, what):
    v = np.asarray(value, dtype=float).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{what}: expected 3 finite numbers (m/s, world frame), got {value!r}")
    return v


class ConstantWind(Wind):
    """A steady wind ``velocity_W`` (3,), m/s, world frame."""

    def __init__(self, velocity_W):
        self.velocity_W = _vec3(velocity_W, "ConstantWind")

    def many(self, ts):
        ts = np.asarray(ts, dtype=float)
        return np.broadcast_to(self.velocity_W, ts.shape + (3,)).copy()

    def __repr__(self):
        return f"ConstantWind({self.velocity_W.tolist()})"


class DiscreteGust(Wind):
    """A discrete 1-cosine gust: ``amplitude / 2 (1 - cos(2 pi (t - start) / length))`` along
    ``direction`` for ``start <= t <= start + length``, 0 otherwise (MIL-F-8785C Sec. 3.7.4's
    1-cosine shape, rising over ``length / 2`` to ``amplitude`` and falling back).

    Parameters
    ----------
    amplitude : float, m/s (peak, at ``start + length / 2``)
    direction : (3,) world frame, any length > 0 (normalised)
    start, length : float, s
    """

    def __init__(self, amplitude, direction, start, length):
        d = _vec3(direction, "DiscreteGust direction")
        n = float(np.linalg.norm(d))
        if n == 0.0:
            raise ValueError("DiscreteGust direction: must not be zero")
        for name, val in (("amplitude", amplitude), ("start", start), ("length", length)):
            if not math.isfinite(float(val)):
                raise ValueError(f"DiscreteGust {name}: must be finite, got {val!r}")
        if not float(length) > 0.0:
            raise ValueError(f"DiscreteGust length: must be positive (s), got {length!r}")
        self.amplitude, self.direction = float(amplitude), d / n
        self.start, self.length = float(start), float(length)

    def many(self, ts):
        ts = np.asarray(ts, dtype=float)
        s = (ts - self.start) / self.length
        on = (s >= 0.0) & (s <= 1.0)
        mag = np.where(on, 0.5 * self.amplitude * (1.0 - np.cos(2.0 * np.pi * np.clip(s, 0.0, 1.0))), 0.0)
        return mag[..., None] * self.direction

    def __repr__(self):
        return (f"DiscreteGust(amplitude={self.amplitude:g}, direction={self.direction.tolist()}, "
                f"start={self.start:g}, length={self.length:g})")


# --- Dryden (MIL-F-8785C, low altitude) ---------------------------------------------------

def dryden_scales(altitude, w20):
    """MIL-F-8785C's low-altitude length scales and intensities (Sec. 3.7.2.3).

    Parameters
    ----------
    altitude : float, m, 10 ft <= h <= 1000 ft (3.048 to 304.8 m)
    w20 : float, m/s, the wind speed at 20 ft (light 15 kt, moderate 30 kt, severe 45 kt)

    Returns
    -------
    (L_u, L_v, L_w), (sigma_u, sigma_v, sigma_w) : m and m/s
        ``L_w = h``, ``L_u = L_v = h / (0.177 + 0.000823 h)^1.2``; ``sigma_w = 0.1 W20``,
        ``sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4``, with h in feet.
    """
    h = float(altitude) / FT
    if not 10.0 <= h <= 1000.0:
        raise ValueError(f"Dryden altitude: MIL-F-8785C's low-altitude model holds for 10 to 1000 ft "
                         f"(3.048 to 304.8 m), got {altitude!r} m")
    if not (math.isfinite(float(w20)) and float(w20) >= 0.0):
        raise ValueError(f"Dryden w20: the wind speed at 20 ft must be >= 0 m/s, got {w20!r}")
    c = 0.177 + 0.000823 * h
    L_uv = h / c ** 1.2 * FT
    s_w = 0.1 * float(w20)
    s_uv = s_w / c ** 0.4
    return (L_uv, L_uv, h * FT), (s_uv, s_uv, s_w)


def dryden_psd(omega, L, sigma, V, axis):
    """MIL-F-8785C's Dryden spectrum at the temporal frequency ``omega`` (rad/s), one-sided
    (its integral over omega >= 0 is sigma^2), for the airspeed ``V`` (m/s):
    ``u``: ``sigma^2 (2 L / (pi V)) / (1 + (L omega / V)^2)``; ``v``, ``w``:
    ``sigma^2 (L / (pi V)) (1 + 3 (L omega / V)^2) / (1 + (L omega / V)^2)^2``."""
    x = np.asarray(omega, dtype=float) * L / V
    if axis == "u":
        return sigma ** 2 * (2.0 * L / (math.pi * V)) / (1.0 + x * x)
    return sigma ** 2 * (L / (math.pi * V)) * (1.0 + 3.0 * x * x) / (1.0 + x * x) ** 2


def dryden_correlation(xi, L, axis):
    """The Dryden correlation function at the separation ``xi`` (m): ``u``: ``exp(-xi / L)``;
    ``v``, ``w``: ``exp(-xi / L) (1 - xi / (2 L))``."""
    x = np.abs(np.asarray(xi, dtype=float)) / L
    return np.exp(-x) if axis == "u" else np.exp(-x) * (1.0 - 0.5 * x)


@functools.lru_cache(maxsize=64)
def _forming_filter_discrete(L, sigma, V, axis, dt):
    """(Ad, Lq, C, P) of :func:`_forming_filter` discretised by :func:`_discretise`, kept for the
    flights that ask for the same turbulence (a campaign's): scipy's expm is most of a DrydenWind's
    construction."""
    A, B, C, P = _forming_filter(L, sigma, V, axis)
    Ad, Lq = _discretise(A, B, dt)
    return Ad, Lq, C, P       # shared between winds: read, never written


def _forming_filter(L, sigma, V, axis):
    """(A, B, C) of a state-space forming filter whose output, driven by unit white noise, has
    the Dryden spectrum: ``u`` first order ``1 / (1 + T s)``, ``v``, ``w`` second order
    ``(1 + sqrt(3) T s) / (1 + T s)^2``, T = L / V, C scaled so the output's variance is sigma^2."""
    T = L / V
    if axis == "u":
        A, B, C = np.array([[-1.0 / T]]), np.array([[1.0]]), np.array([[1.0 / T]])
    else:
        A = np.array([[0.0, 1.0], [-1.0 / T ** 2, -2.0 / T]])
        B = np.array([[0.0], [1.0]])
        C = np.array([[1.0 / T ** 2, math.sqrt(3.0) / T]])
    P = solve_continuous_lyapunov(A, -B @ B.T)
    C = C * (sigma / math.sqrt(float((C @ P @ C.T)[0, 0])))
    return A, B, C, P


def _discretise(A, B, dt):
    """Exact discretisation of dx = A x dt + B dW: (Ad, cholesky of the step's noise covariance)
    by Van Loan's method."""
    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n], M[:n, n:], M[n:, n:] = -A, B @ B.T, A.T
    F = expm(M * dt)
    Ad = F[n:, n:].T
    Qd = Ad @ F[:n, n:]
    Qd = 0.5 * (Qd + Qd.T)
    return Ad, np.linalg.cholesky(Qd)


@njit(**NB)
def _filter_nb(Ad, Lq, C, x, noise, out):
    """x_{k+1} = Ad x_k + Lq n_k, out_k = C x_k, for k over ``noise`` (m, n); ``x`` (n,) carried."""
    n = x.shape[0]
    tmp = np.empty(n)
    for k in range(noise.shape[0]):
        y = 0.0
        for i in range(n):
            y += C[0, i] * x[i]
        out[k] = y
        for i in range(n):
            acc = 0.0
            for j in range(n):
                acc += Ad[i, j] * x[j] + Lq[i, j] * noise[k, j]
            tmp[i] = acc
        for i in range(n):
            x[i] = tmp[i]


class DrydenWind(Wind):
    """Dryden turbulence (MIL-F-8785C, low altitude) over a mean wind.

    Parameters
    ----------
    mean_W : (3,) m/s, world frame
        The mean wind; the turbulence's longitudinal axis ``u`` is its horizontal direction
        (world x when it has none), ``v`` the horizontal axis to its left, ``w`` up.
    altitude : float, m (10-1000 ft)
    w20 : float, m/s
        Wind speed at 20 ft, which sets the intensities (default 15 kt, MIL-F-8785C's "light").
    airspeed : float, m/s, optional
        The speed V at which the frozen turbulence field passes the vehicle (Taylor's
        hypothesis; MIL-F-8785C's spectra in time are the spatial ones at V): for a vehicle
        hovering in the mean wind, the mean wind's speed (the default); for one flying, its
        speed through the air.
    seed : int
        Seeds the numpy generator that drives the filters: the same seed, the same wind.
    dt : float, s
        The realisation's sample step; the wind between samples is interpolated linearly.
    """

    CHUNK = 4096
    """Samples generated at a time; the realisation is the same whatever times are asked first."""

    def __init__(self, mean_W=(0.0, 0.0, 0.0), altitude=10.0, w20=15.0 * KNOT, airspeed=None, seed=0, dt=0.005):
        self.mean_W = _vec3(mean_W, "DrydenWind mean_W")
        self.L, self.sigma = dryden_scales(altitude, w20)
        V = float(np.linalg.norm(self.mean_W)) if airspeed is None else float(airspeed)
        if not (math.isfinite(V) and V > 0.0):
            raise ValueError(f"DrydenWind airspeed: needs a positive speed (m/s) at which the turbulence passes "
                             f"the vehicle; got {V!r} (with no mean wind, pass airspeed=)")
        if not (math.isfinite(float(dt)) and float(dt) > 0.0):
            raise ValueError(f"DrydenWind dt: must be a positive step (s), got {dt!r}")
        self.airspeed, self.dt, self.seed = V, float(dt), int(seed)
        h = self.mean_W[:2]
        u = np.array([h[0], h[1], 0.0]) / np.linalg.norm(h) if np.linalg.norm(h) > 0.0 else np.array([1.0, 0, 0])
        self.axes_W = np.stack([u, np.cross([0.0, 0.0, 1.0], u), np.array([0.0, 0.0, 1.0])])  # rows: u, v, w
        self._filters = []
        rng = np.random.default_rng(self.seed)
        for L, s, ax in zip(self.L, self.sigma, "uvw"):
            Ad, Lq, C, P = _forming_filter_discrete(float(L), float(s), V, ax, self.dt)
            x0 = np.linalg.cholesky(P) @ rng.standard_normal(len(P))   # a stationary start
            self._filters.append((Ad, Lq, C, x0))
        self._rng = rng
        self._uvw = np.zeros((0, 3))

    def _extend(self, n):
        """Generate samples until there are at least ``n``."""
        while len(self._uvw) < n:
            block = np.empty((self.CHUNK, 3))
            noise = self._rng.standard_normal((self.CHUNK, 5))
            cols = ((0, 1), (1, 3), (3, 5))
            for i, (Ad, Lq, C, x) in enumerate(self._filters):
                _filter_nb(Ad, Lq, C, x, np.ascontiguousarray(noise[:, cols[i][0]:cols[i][1]]), block[:, i])
            self._uvw = np.concatenate([self._uvw, block])

    def turbulence(self, n):
        """The first ``n`` samples (n, 3) of the turbulence along (u, v, w), m/s, at t = k dt."""
        self._extend(n)
        return self._uvw[:n].copy()

    def many(self, ts):
        ts = np.asarray(ts, dtype=float)
        if ts.size and (not np.all(np.isfinite(ts)) or ts.min() < 0.0):
            raise ValueError("DrydenWind: times must be finite and >= 0 s")
        k = ts / self.dt
        top = int(math.floor(float(k.max()))) + 2 if ts.size else 1
        self._extend(top)
        i = np.floor(k).astype(np.int64)
        f = (k - i)[..., None]
        uvw = self._uvw[i] * (1.0 - f) + self._uvw[i + 1] * f
        # one (n, 3) @ (3, 3) product: numpy's matmul over a stack of rows is a loop of tiny products
        return self.mean_W + (uvw.reshape(-1, 3) @ self.axes_W).reshape(uvw.shape)

    def __repr__(self):
        return (f"DrydenWind(mean_W={self.mean_W.tolist()}, L={[round(x, 3) for x in self.L]} m, "
                f"sigma={[round(x, 4) for x in self.sigma]} m/s, airspeed={self.airspeed:g} m/s, seed={self.seed})")


WIND_KINDS = ("constant", "gust", "dryden")


def wind_from_spec(spec, seed=0):
    """A wind from a one-line text, what ``quadmpc run --wind`` accepts (m/s, s, m):

    * ``constant:WX,WY,WZ``, or just ``WX,WY,WZ``
    * ``gust:AMPLITUDE,DX,DY,DZ,START,LENGTH``, or ``gust=AMPLITUDE@START-END`` (along +x)
    * ``dryden:WX,WY,WZ[,ALTITUDE[,W20]]`` (mean wind, altitude 10 m, W20 15 kt by default;
      seeded by ``seed``), or ``dryden=SPEED``: a mean wind of SPEED along +x at 20 ft
      (6.096 m, MIL-F-8785C's reference height) with W20 = SPEED

    Several, joined by ``+``, add. Raises ValueError with one line naming what is wrong.
    """
    total = None
    for part in str(spec).split("+"):
        w = _wind_part(part.strip(), seed)
        total = w if total is None else total + w
    return total


_SPEC_HELP = ("expected WX,WY,WZ, constant:WX,WY,WZ, gust:A,DX,DY,DZ,START,LENGTH, gust=A@START-END, "
              "dryden:WX,WY,WZ[,ALTITUDE[,W20]] or dryden=SPEED")


def _numbers(part, text, what):
    try:
        return [float(a) for a in text.split(",")] if text.strip() else []
    except ValueError:
        raise ValueError(f"--wind {part!r}: expected numbers {what}") from None


def _wind_part(part, seed):
    """One ``+``-separated term of :func:`wind_from_spec`."""
    if "=" in part and ":" not in part:
        kind, _, arg = part.partition("=")
        if kind == "dryden":
            (speed,) = _numbers(part, arg, "after 'dryden='") or [float("nan")]
            if not (math.isfinite(speed) and speed > 0.0):
                raise ValueError(f"--wind {part!r}: dryden=SPEED needs a positive mean wind speed in m/s")
            return DrydenWind((speed, 0.0, 0.0), 20.0 * FT, speed, seed=seed)
        if kind == "gust":
            amp, at, span = arg.partition("@")
            start, dash, end = span.partition("-")
            vals = _numbers(part, ",".join((amp, start, end)), "in gust=A@START-END")
            if not at or not dash or len(vals) != 3:
                raise ValueError(f"--wind {part!r}: expected gust=AMPLITUDE@START-END (m/s, s)")
            if not vals[2] > vals[1]:
                raise ValueError(f"--wind {part!r}: the gust must end after it starts (START-END in s)")
            return DiscreteGust(vals[0], (1.0, 0.0, 0.0), vals[1], vals[2] - vals[1])
        raise ValueError(f"--wind {part!r}: {_SPEC_HELP}")
    kind, colon, args = part.partition(":")
    if not colon:                                 # three bare numbers: a constant wind
        vals = _numbers(part, part, "WX,WY,WZ") if "," in part else []
        if len(vals) == 3:
            return ConstantWind(vals)
        raise ValueError(f"--wind {part!r}: {_SPEC_HELP}")
    vals = _numbers(part, args, f"after '{kind}:'")
    if kind == "constant" and len(vals) == 3:
        return ConstantWind(vals)
    if kind == "gust" and len(vals) == 6:
        return DiscreteGust(vals[0], vals[1:4], vals[4], vals[5])
    if kind == "dryden" and 3 <= len(vals) <= 5:
        return DrydenWind(vals[:3], *vals[3:], seed=seed)
    raise ValueError(f"--wind {part!r}: {_SPEC_HELP}")
