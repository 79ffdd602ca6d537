"""Campaigns with wind: ``--wind`` (every flight), drawn mean winds (``--wind-speed``,
``--wind-direction``, ``--wind-turbulence``) and ``--aero``; the store records the wind."""
import importlib.util
import math

import numpy as np
import pytest

from quadmpc import campaign
from quadmpc.campaign import CampaignStore, campaign_config, draw_flight, run_campaign
from quadmpc.campaign.draws import WIND_COLUMNS, WindDraw, flight_wind, wind_row
from quadmpc.cli import main
from quadmpc.vehicle import AERO_FIELDS, HUMMINGBIRD, PAPER
from quadmpc.wind import ConstantWind, DrydenWind

SC = "lemniscate"
needs_dask = pytest.mark.skipif(importlib.util.find_spec("distributed") is None,
                                reason="Dask is the campaign extra: pip install 'quadmpc[campaign]'")


def test_a_drawn_wind_lies_in_its_ranges_and_is_the_same_for_the_same_seed():
    d = WindDraw(speed=(1.0, 6.0), direction=(30.0, 120.0))
    means = np.array([d.mean(s) for s in range(200)])
    speed = np.hypot(means[:, 0], means[:, 1])
    direction = np.degrees(np.arctan2(means[:, 1], means[:, 0]))
    assert np.all((speed >= 1.0) & (speed <= 6.0)) and np.all(means[:, 2] == 0.0)
    assert np.all((direction >= 30.0 - 1e-9) & (direction <= 120.0 + 1e-9))
    # uniform on its range: 200 draws put the mean speed within 4 standard errors of 3.5 m/s
    assert abs(speed.mean() - 3.5) < 4 * (5.0 / math.sqrt(12)) / math.sqrt(200)
    np.testing.assert_array_equal(d.mean(7), WindDraw(speed=(1.0, 6.0), direction=(30.0, 120.0)).mean(7))
    assert not np.array_equal(d.mean(7), d.mean(8))
    # a single speed and direction: that vector exactly (cos 90 deg is round-off, 1.2e-16 of 2)
    np.testing.assert_allclose(WindDraw(speed=(2.0, 2.0), direction=(90.0, 90.0)).mean(3), [0.0, 2.0, 0.0],
                               atol=1e-15)


def test_the_wind_draws_do_not_shift_the_other_draws():
    """A campaign with wind has the noise, force and vehicle draws of one without: the wind has a
    stream of its own (draw_flight takes no wind at all)."""
    before = draw_flight("aggressive-disturbed", 5)
    flight_wind(5, "constant:1,2,0", WindDraw(speed=(0.0, 6.0)))
    assert draw_flight("aggressive-disturbed", 5) == before


def test_a_flight_wind_is_the_spec_plus_the_drawn_mean():
    d = WindDraw(speed=(3.0, 3.0), direction=(0.0, 0.0))
    w = flight_wind(4, "constant:0,1,0", d)
    np.testing.assert_allclose(w(2.0), [3.0, 1.0, 0.0], rtol=0, atol=1e-15)
    turb = flight_wind(4, None, WindDraw(speed=(3.0, 3.0), direction=(0.0, 0.0), turbulence=True))
    assert isinstance(turb, DrydenWind) and turb.airspeed == 3.0
    # seeded by the flight: the same seed the same turbulence, another seed another
    again = flight_wind(4, None, WindDraw(speed=(3.0, 3.0), direction=(0.0, 0.0), turbulence=True))
    other = flight_wind(5, None, WindDraw(speed=(3.0, 3.0), direction=(0.0, 0.0), turbulence=True))
    ts = np.linspace(0.0, 5.0, 101)
    np.testing.assert_array_equal(turb.many(ts), again.many(ts))
    assert not np.array_equal(turb.many(ts), other.many(ts))
    assert flight_wind(4) is None


def test_the_wind_columns_are_the_flights_mean_wind_and_its_rms():
    row = wind_row(ConstantWind([1.0, -2.0, 0.5]), 3.0)
    assert row == {"wind_mean_x": 1.0, "wind_mean_y": -2.0, "wind_mean_z": 0.5, "wind_rms": 0.0}
    turb = DrydenWind([4.0, 0.0, 0.0], altitude=6.096, w20=4.0, seed=1)
    row = wind_row(turb, 20.0)
    ts = np.linspace(0.0, 20.0, 2001)
    w = turb.many(ts)
    np.testing.assert_allclose([row[c] for c in WIND_COLUMNS[:3]], w.mean(axis=0), rtol=1e-12)
    assert row["wind_rms"] == pytest.approx(np.sqrt(np.mean(np.sum((w - w.mean(0)) ** 2, 1))), rel=1e-12)
    assert row["wind_rms"] > 0.1


def test_fly_flies_the_wind_on_a_vehicle_with_aerodynamics(monkeypatch):
    """The flight gets the seed's wind (run_scenario sees it), and its row records it."""
    import quadmpc.scenarios as scenarios
    seen = {}

    def fake_run(sc, controller, seed, vehicle, controller_vehicle, config, faults=(), wind=None):
        seen["wind"] = wind
        raise RuntimeError("stop here")
    monkeypatch.setattr(scenarios, "run_scenario", fake_run)
    d = WindDraw(speed=(2.0, 5.0))
    row = campaign.fly(SC, "proposed", 3, vehicle=HUMMINGBIRD, wind="gust:2,0,0,1,0.5,0.4", wind_draw=d)
    ts = np.linspace(0.0, 1.0, 11)
    np.testing.assert_array_equal(seen["wind"].many(ts), flight_wind(3, "gust:2,0,0,1,0.5,0.4", d).many(ts))
    from quadmpc.scenarios import get_scenario
    want = wind_row(flight_wind(3, "gust:2,0,0,1,0.5,0.4", d), get_scenario(SC).t_final)
    assert {c: row[c] for c in WIND_COLUMNS} == want
    assert want["wind_mean_z"] > 0.0 and want["wind_rms"] > 0.0        # the gust (up) is in it
    seen.clear()
    row = campaign.fly(SC, "proposed", 3, vehicle=HUMMINGBIRD)     # no wind: the rows of before
    assert "wind" not in seen or seen["wind"] is None
    assert not set(WIND_COLUMNS) & set(row)


def test_store_records_the_wind_and_refuses_another():
    base = campaign_config(SC)
    assert "wind" not in base and "wind_draw" not in base       # as stores written before
    cfg = campaign_config(SC, wind="constant:1,0,0", wind_draw=WindDraw(speed=(0.0, 6.0), turbulence=True))
    assert cfg["wind"] == "constant:1,0,0"
    assert cfg["wind_draw"]["speed"] == [0.0, 6.0] and cfg["wind_draw"]["turbulence"] is True


def test_a_store_with_wind_refuses_another_wind(tmp_path):
    CampaignStore(tmp_path, campaign_config(SC, wind="constant:1,0,0")).close()
    with pytest.raises(ValueError, match="wind"):
        CampaignStore(tmp_path, campaign_config(SC, wind="constant:2,0,0"))
    with pytest.raises(ValueError, match="wind"):
        CampaignStore(tmp_path, campaign_config(SC))


@needs_dask
def test_campaign_with_wind_and_aero_stores_the_wind_of_each_flight(tmp_path):
    """Two Hummingbird flights of 1 s in a drawn wind of 3-6 m/s: each row holds its seed's mean
    wind; the same seeds with the aerodynamics off fly the rigid body (other errors, the store's
    nominal vehicle without coefficients)."""
    kw = dict(workers=1, t_final=1.0, plots=False, quiet=True, vehicle=HUMMINGBIRD)
    d = WindDraw(speed=(3.0, 6.0))
    res = run_campaign(SC, 2, ("pid-ff",), out=tmp_path / "air", wind_draw=d, **kw)
    assert res.summary["pid-ff"]["flights"] == 2 and res.wind_draw["speed"] == (3.0, 6.0)
    with CampaignStore(tmp_path / "air", campaign_config(replace_t(SC, 1.0), vehicle=HUMMINGBIRD,
                                                         wind_draw=d)) as st:
        rows = st.sample_rows(SC, ("pid-ff",), 2, 2)
    assert len(rows) == 2
    for r in rows:
        np.testing.assert_allclose([r["wind_mean_x"], r["wind_mean_y"], r["wind_mean_z"]], d.mean(r["seed"]),
                                   atol=1e-12)
        assert r["wind_rms"] == pytest.approx(0.0, abs=1e-12)
    still = run_campaign(SC, 2, ("pid-ff",), out=tmp_path / "still", **kw)
    off = run_campaign(SC, 2, ("pid-ff",), out=tmp_path / "off", aero=False, wind_draw=d, **kw)
    a, b, c = (next(iter(x.summary["pid-ff"]["mse"].values()))["p50"] for x in (res, still, off))
    assert a != b and b != c              # the wind acts; the rigid body is another plant
    rigid = HUMMINGBIRD.with_(**{f: 0.0 for f in AERO_FIELDS})
    assert any("no effect" in w for w in off.warnings)
    with pytest.raises(ValueError, match="nominal_vehicle"):     # the store holds the rigid body
        CampaignStore(tmp_path / "off", campaign_config(replace_t(SC, 1.0), vehicle=HUMMINGBIRD, wind_draw=d))
    CampaignStore(tmp_path / "off", campaign_config(replace_t(SC, 1.0), vehicle=rigid, wind_draw=d)).close()


def replace_t(name, t_final):
    from dataclasses import replace
    from quadmpc.scenarios import get_scenario
    return replace(get_scenario(name), t_final=t_final)


@pytest.mark.parametrize("argv, words", [
    (["--wind", "breeze:1"], "--wind 'breeze:1'"),
    (["--wind-speed", "fast"], "--wind-speed 'fast': expected LOW:HIGH"),
    (["--wind-speed", "5:2"], "wind speed: expected finite low <= high"),
    (["--wind-speed=-1:2"], "wind speed: expected finite low <= high"),
    (["--wind-turbulence"], "need --wind-speed"),
    (["--wind-speed", "0:3", "--wind-direction", "a:b"], "--wind-direction 'a:b'"),
    (["--aero", "maybe"], "invalid choice"),
])
def test_bad_wind_options_are_one_line_exit_2(capsys, tmp_path, argv, words):
    assert main(["campaign", SC, "--runs", "1", "--out", str(tmp_path / "c")] + argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("quadmpc: error: ") and words in err[-1], err
    assert not (tmp_path / "c").exists() or not any((tmp_path / "c").iterdir())
