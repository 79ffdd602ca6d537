"""Campaigns around another nominal vehicle (``--vehicle``): the draw perturbs it, the
controller keeps it, the store records it."""
import importlib.util
import subprocess
import sys

import pytest

from quadmpc import campaign
from quadmpc.campaign import CampaignStore, campaign_config, draw_flight, run_campaign
from quadmpc.vehicle import HUMMINGBIRD, PAPER

SC = "aggressive-disturbed"


def test_fly_perturbs_the_given_nominal_vehicle(monkeypatch):
    import quadmpc.scenarios as scenarios
    seen = {}

    def fake_run(sc, controller, seed, vehicle, controller_vehicle, config, faults=()):
        seen.update(vehicle=vehicle, controller_vehicle=controller_vehicle)
        raise RuntimeError("stop here")
    monkeypatch.setattr(scenarios, "run_scenario", fake_run)
    campaign.fly(SC, "proposed", 3, vehicle=HUMMINGBIRD)
    d = draw_flight(SC, 3)
    assert seen["controller_vehicle"] is HUMMINGBIRD
    assert seen["vehicle"].mass == pytest.approx(HUMMINGBIRD.mass * (1 + d.mass_error), rel=1e-12)
    assert seen["vehicle"].k_f == pytest.approx(HUMMINGBIRD.k_f * (1 + d.k_f_error), rel=1e-12)
    assert seen["vehicle"].rotor_positions == HUMMINGBIRD.rotor_positions


def test_store_records_the_nominal_vehicle_and_refuses_another(tmp_path):
    assert campaign_config(SC)["nominal_vehicle"] == "paper"            # as stores written before
    assert campaign_config(SC, vehicle=PAPER)["nominal_vehicle"] == "paper"
    rec = campaign_config(SC, vehicle=HUMMINGBIRD)["nominal_vehicle"]
    assert rec["name"] == "hummingbird" and rec["mass"] == 0.5 and rec["k_m"] == 200.0
    CampaignStore(tmp_path, campaign_config(SC)).close()
    with pytest.raises(ValueError, match="nominal_vehicle"):
        CampaignStore(tmp_path, campaign_config(SC, vehicle=HUMMINGBIRD))


@pytest.mark.skipif(importlib.util.find_spec("distributed") is None,
                    reason="Dask is the campaign extra: pip install 'quadmpc[campaign]'")
def test_campaign_flies_the_given_vehicle(tmp_path):
    """The vehicle reaches the worker processes: the same seeds give other errors than with
    the paper's vehicle (a vehicle dropped on the way would give the same rows). The
    Hummingbird with its aerodynamics: its rotor drag is not a weak motor to the guard of
    ``proposed`` (docs/design/air.md), so both flights succeed."""
    kw = dict(workers=1, t_final=2.0, plots=False, quiet=True)
    res = run_campaign("lemniscate", 2, out=tmp_path / "hb", vehicle=HUMMINGBIRD, **kw)
    ref = run_campaign("lemniscate", 2, out=tmp_path / "paper", **kw)
    s, p = res.summary["proposed"], ref.summary["proposed"]
    assert s["flights"] == 2 and s["success_rate"] == 1.0
    assert s["mse"]["0-6"]["p50"] != p["mse"]["0-6"]["p50"]


def test_without_dask_a_campaign_names_the_extra_to_install(tmp_path):
    """Dask is the campaign extra: without it ``quadmpc campaign`` ends with one line naming it."""
    code = ("import sys\n"
            "sys.modules['dask'] = sys.modules['distributed'] = None  # as if not installed\n"
            "from quadmpc.cli import main\n"
            f"sys.exit(main(['campaign', 'lemniscate', '--runs', '1', '--out', {str(tmp_path)!r}]))\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 2, done.stderr
    last = done.stderr.strip().splitlines()[-1]
    assert last == ("quadmpc: error: campaigns need dask[distributed], an optional dependency: "
                    "pip install 'quadmpc[campaign]'")
    assert "Traceback" not in done.stderr
