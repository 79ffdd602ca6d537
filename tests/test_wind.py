"""Winds: closed forms of the constant wind and the gust; Dryden turbulence against
MIL-F-8785C's spectra, intensities and correlation lengths within the estimates' statistical
bounds; wind acts only through the aerodynamic terms."""
import math

import numpy as np
import pytest
from scipy import signal, stats
from scipy.optimize import brentq

from quadmpc.plant import aero_force_W, state_derivative
from quadmpc.vehicle import PAPER, get_vehicle
from quadmpc.wind import (FT, KNOT, ConstantWind, DiscreteGust, DrydenWind, dryden_correlation, dryden_psd,
                          dryden_scales, wind_from_spec)

# One long realisation: hovering at 10 m in a 5 m/s mean wind, light turbulence (W20 15 kt).
# Its longest correlation time is L_u / V = 13.5 s; 32768 s are 2400 of them.
DT, N = 0.05, 655360                 # s, samples
V, ALT = 5.0, 10.0                   # m/s, m
NPERSEG = 8192                       # Welch segments of 410 s (30 correlation times), Hann, no overlap
F_MAX = 1.0                          # Hz: bins up to fs / 20, where aliasing adds < 1 % (1/f^2 tails)
ALPHA = 1e-3                         # the probability that a correct realisation fails a bound
N_SIGMA = 5.0                        # for the Gaussian approximations (RMS, correlation length)


@pytest.fixture(scope="module")
def turbulence():
    w = DrydenWind((V, 0.0, 0.0), altitude=ALT, seed=2026, dt=DT)
    return w, w.turbulence(N)


def _rho_model(L, axis, lags_s):
    return dryden_correlation(V * lags_s, L, axis)


def test_length_scales_and_intensities_are_mil_f_8785c():
    """At h = 10 m = 32.8 ft, W20 = 15 kt: L_w = h, L_u = L_v = h / (0.177 + 0.000823 h)^1.2,
    sigma_w = 0.1 W20, sigma_u = sigma_w / (0.177 + 0.000823 h)^0.4 (h in ft)."""
    (Lu, Lv, Lw), (su, sv, sw) = dryden_scales(10.0, 15 * KNOT)
    h = 10.0 / FT
    assert Lw == pytest.approx(10.0, rel=1e-12)
    assert Lu == Lv == pytest.approx(h / (0.177 + 0.000823 * h) ** 1.2 * FT, rel=1e-12)
    assert sw == pytest.approx(0.1 * 15 * KNOT, rel=1e-12)
    assert su == sv == pytest.approx(sw / (0.177 + 0.000823 * h) ** 0.4, rel=1e-12)
    with pytest.raises(ValueError, match="10 to 1000 ft"):
        dryden_scales(1.0, 5.0)


def test_dryden_spectra_match_mil_f_8785c_within_welch_chi_square_bounds(turbulence):
    """Each axis's Welch estimate, bin by bin, against MIL-F-8785C's spectrum: with K
    independent Hann segments a bin's estimate over the true value is chi^2_{2K} / 2K; every
    bin (DC and the first bin left out: the window's leakage there) must lie inside the
    two-sided ALPHA band, Bonferroni-corrected over all bins and axes."""
    w, uvw = turbulence
    fs = 1.0 / DT
    K = N // NPERSEG
    f, S = signal.welch(uvw, fs=fs, window="hann", nperseg=NPERSEG, noverlap=0, detrend=False, axis=0)
    sel = (f > 1.5 * fs / NPERSEG) & (f <= F_MAX)
    m = 3 * int(sel.sum())
    lo = stats.chi2.ppf(ALPHA / (2 * m), 2 * K) / (2 * K)
    hi = stats.chi2.ppf(1 - ALPHA / (2 * m), 2 * K) / (2 * K)
    for i, axis in enumerate("uvw"):
        model = 2 * np.pi * dryden_psd(2 * np.pi * f[sel], w.L[i], w.sigma[i], V, axis)   # per Hz
        ratio = S[sel, i] / model
        assert lo <= ratio.min() and ratio.max() <= hi, (axis, ratio.min(), ratio.max(), lo, hi)


def test_dryden_rms_is_the_mil_f_8785c_intensity(turbulence):
    """The RMS of each axis equals sigma within N_SIGMA standard deviations of the estimate:
    for a zero-mean Gaussian process of length T, var(mean x^2) = (2 sigma^4 / T) int rho^2."""
    w, uvw = turbulence
    T = N * DT
    lags = np.arange(0, 40 * max(w.L) / V, DT / 4)
    for i, axis in enumerate("uvw"):
        int_rho2 = 2 * np.trapezoid(_rho_model(w.L[i], axis, lags) ** 2, lags)
        sd_rel_rms = 0.5 * math.sqrt(2 * int_rho2 / T)
        rms = math.sqrt(np.mean(uvw[:, i] ** 2))
        assert abs(rms / w.sigma[i] - 1) <= N_SIGMA * sd_rel_rms, (axis, rms, w.sigma[i], sd_rel_rms)


def test_dryden_correlation_lengths_are_mil_f_8785c(turbulence):
    """The separation at which each axis's sample autocorrelation falls to 1/e equals the
    model's (u: L_u; v, w: the root of exp(-x)(1 - x/2) = 1/e times L), within N_SIGMA
    standard deviations: Bartlett's variance of the sample autocorrelation, divided by the
    slope of the correlation there."""
    w, uvw = turbulence
    x = uvw - 0.0
    F = np.fft.rfft(x, n=2 * N, axis=0)
    acov = np.fft.irfft(F * np.conj(F), axis=0)[:N] / N
    rho = acov / acov[0]
    x_v = brentq(lambda s: math.exp(-s) * (1 - 0.5 * s) - math.exp(-1), 0.1, 1.0)
    for i, axis in enumerate("uvw"):
        L = w.L[i]
        xi_model = L * (1.0 if axis == "u" else x_v)
        k = int(np.argmax(rho[:, i] < math.exp(-1)))
        frac = (rho[k - 1, i] - math.exp(-1)) / (rho[k - 1, i] - rho[k, i])
        xi_est = V * DT * (k - 1 + frac)
        # Bartlett: var rho_hat(k) = (1/N) sum_j [rho_j^2 + rho_{j+k} rho_{j-k} - 4 rho_k rho_j rho_{j-k}
        #                                        + 2 rho_j^2 rho_k^2]
        kk = xi_model / (V * DT)
        j = np.arange(-int(40 * L / (V * DT)), int(40 * L / (V * DT)) + 1)
        r = lambda s: dryden_correlation(V * DT * s, L, axis)  # noqa: E731
        rk = float(r(kk))
        var = np.sum(r(j) ** 2 + r(j + kk) * r(j - kk) - 4 * rk * r(j) * r(j - kk) + 2 * r(j) ** 2 * rk ** 2) / N
        slope = abs(float(r(kk + 0.5) - r(kk - 0.5))) / (V * DT)    # per m
        tol = N_SIGMA * math.sqrt(var) / slope
        assert abs(xi_est - xi_model) <= tol, (axis, xi_est, xi_model, tol)


def test_dryden_is_seeded_and_the_same_whatever_is_asked_first():
    a = DrydenWind((3.0, 4.0, 0.0), seed=5)
    b = DrydenWind((3.0, 4.0, 0.0), seed=5)
    ts = np.linspace(0.0, 50.0, 777)
    late_first = b.many(ts[::-1])[::-1]
    np.testing.assert_array_equal(a.many(ts), late_first)
    assert not np.array_equal(a.many(ts), DrydenWind((3.0, 4.0, 0.0), seed=6).many(ts))
    # the longitudinal axis is the mean wind's direction: its mean over a long run is the mean wind
    np.testing.assert_allclose(a.axes_W[0], [0.6, 0.8, 0.0], rtol=1e-15)


def test_gust_is_one_minus_cosine_and_constant_is_constant():
    g = DiscreteGust(4.0, (0.0, 2.0, 0.0), start=1.0, length=2.0)
    ts = np.array([0.0, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5])
    np.testing.assert_allclose(g.many(ts)[:, 1], [0, 0, 2, 4, 2, 0, 0], atol=1e-15)
    assert np.all(g.many(ts)[:, [0, 2]] == 0)
    both = ConstantWind((1.0, 0.0, -0.5)) + g
    np.testing.assert_allclose(both(2.0), [1.0, 4.0, -0.5], atol=1e-15)
    with pytest.raises(ValueError, match="length"):
        DiscreteGust(1.0, (1, 0, 0), 0.0, 0.0)


def test_wind_specs_parse_and_refuse_with_one_line():
    w = wind_from_spec("constant:1,2,3+gust:2,1,0,0,1,2")
    np.testing.assert_allclose(w(2.0), [3.0, 2.0, 3.0])
    assert isinstance(wind_from_spec("dryden:5,0,0,20"), DrydenWind)
    for bad in ("breeze:1", "constant:1,2", "constant:a,b,c", "dryden:0,0,0", "1,2", "breeze=3", "dryden=0",
                "dryden=-2", "dryden=x", "gust=5", "gust=5@8", "gust=5@9-8", "gust=a@1-2"):
        with pytest.raises(ValueError) as e:
            wind_from_spec(bad)
        assert "\n" not in str(e.value)


def test_short_wind_specs_mean_what_their_long_forms_say():
    """``WX,WY,WZ`` is a constant wind; ``gust=A@T0-T1`` the 1-cosine gust along +x from T0 to
    T1; ``dryden=V`` Dryden turbulence over a mean wind V along +x at 20 ft with W20 = V."""
    ts = np.linspace(0.0, 12.0, 241)
    np.testing.assert_array_equal(wind_from_spec("2,1,0").many(ts), ConstantWind((2.0, 1.0, 0.0)).many(ts))
    np.testing.assert_array_equal(wind_from_spec("gust=5@8-9").many(ts),
                                  DiscreteGust(5.0, (1.0, 0.0, 0.0), 8.0, 1.0).many(ts))
    short, long_ = wind_from_spec("dryden=6", seed=3), wind_from_spec("dryden:6,0,0,6.096,6", seed=3)
    np.testing.assert_array_equal(short.many(ts), long_.many(ts))
    assert short.L == long_.L and short.sigma == long_.sigma


def test_a_vehicle_moving_with_the_air_feels_no_aerodynamic_force():
    """Wind enters only as v - wind: a vehicle drifting with a steady wind (no rotation) feels
    no aerodynamic force, and one at rest in it the force of flying at -wind in still air."""
    veh = get_vehicle("hummingbird")
    wind = np.array([3.0, -2.0, 0.5])
    x = np.zeros(17)
    x[6], x[13:17] = 1.0, veh.hover_rpm
    x[3:6] = wind
    assert np.all(aero_force_W(x, veh, wind) == 0.0)
    still = x.copy()
    still[3:6] = -wind
    x[3:6] = 0.0
    np.testing.assert_allclose(aero_force_W(x, veh, wind), aero_force_W(still, veh), rtol=1e-15)
    d0 = state_derivative(0.0, x, x[13:17], PAPER)
    np.testing.assert_array_equal(d0, state_derivative(0.0, x, x[13:17], PAPER, wind=wind))
