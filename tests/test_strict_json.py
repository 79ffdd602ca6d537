"""Windows without data and strict JSON: a window the flight flew fewer than two samples of
has no MSE ('-' with a footnote in tables, null with its reason in JSON, NULL in the store), and
every JSON document quadmpc writes parses with a strict parser (no NaN, no Infinity)."""
import json
import math
import sqlite3
from dataclasses import replace

import numpy as np
import pytest

from quadmpc.campaign import CampaignStore, campaign_config, fly
from quadmpc.cli import main
from quadmpc.metrics import EMPTY_WINDOW_NOTE, EMPTY_WINDOW_REASON, NO_SAMPLE_REASON
from quadmpc.scenarios import get_scenario, run_scenario
from quadmpc.sim import SimConfig


def strict(text):
    """JSON as strict parsers read it: NaN, Infinity and -Infinity are errors."""
    return json.loads(text, parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)))


def test_the_strict_parser_rejects_nan():
    with pytest.raises(ValueError):
        strict(json.dumps({"a": float("nan")}))


@pytest.fixture
def waypoints(tmp_path):
    """A 2 s path along x at 1 m/s; a start 0.5 m behind the first waypoint."""
    f = tmp_path / "wp.csv"
    f.write_text("t,x,y,z\n0,0,0,1\n1,1,0,1\n2,2,0,1\n")
    return str(f)


# --start 0.5 m behind the path: envelope 0.501 m loses the flight at t = 0.005 s (one sample,
# t = 0, in the log), 0.49 m at t = 0 (no sample)
LOST_AT_5MS = ["--start=-0.5,0,1", "--envelope", "0.501"]
LOST_AT_0 = ["--start=-0.5,0,1", "--envelope", "0.49"]


def test_run_json_of_a_flight_lost_at_5_ms_is_strict_with_null_windows(waypoints, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", "--waypoints", waypoints, *LOST_AT_5MS, "--json", "--quiet", "--out", str(out)]) == 0
    obj = strict(capsys.readouterr().out)
    c = obj["controllers"]["proposed"]
    assert c["status"].startswith("lost at t=0.005 s")
    assert c["mse"] == {"0-1": None, "1-2": None}
    assert c["null_reasons"] == {"mse": EMPTY_WINDOW_REASON}
    assert c["rmse"] == pytest.approx([0.5, 0.0, 0.0])          # the one sample: 0.5 m behind
    assert sorted(p.name for p in out.iterdir()) == ["wp.png", "wp_proposed.csv"]


def test_run_json_of_a_flight_without_samples_gives_the_reason_of_its_nulls(waypoints, capsys):
    assert main(["run", "--waypoints", waypoints, *LOST_AT_0, "--json", "--quiet"]) == 0
    c = strict(capsys.readouterr().out)["controllers"]["proposed"]
    assert c["status"].startswith("lost at t=0.000 s")
    assert c["rmse"] == [None] * 3 and c["max_error"] == [None] * 3
    assert c["null_reasons"] == {"mse": EMPTY_WINDOW_REASON, "rmse": NO_SAMPLE_REASON, "max_error": NO_SAMPLE_REASON}


def test_run_table_shows_a_dash_and_the_reason_once(waypoints, capsys):
    assert main(["run", "--waypoints", waypoints, *LOST_AT_5MS, "--quiet"]) == 0
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if line.startswith("proposed"))
    assert row.split()[1:3] == ["-", "-"]
    assert out.count(EMPTY_WINDOW_NOTE) == 1 and out.rstrip().endswith(EMPTY_WINDOW_NOTE)
    assert "nan" not in out.lower()


def test_bench_json_is_strict(monkeypatch, capsys):
    import quadmpc.bench
    monkeypatch.setattr(quadmpc.bench, "run_bench", lambda quick, progress: {
        "nan": float("nan"), "inf": np.float64(np.inf), "arr": np.array([1.5, -np.inf]), "n": np.int64(3),
        "flag": np.bool_(True), "nested": {"x": [np.float32(np.nan)]}})
    assert main(["bench", "--json", "--quick"]) == 0
    assert strict(capsys.readouterr().out) == {"nan": None, "inf": None, "arr": [1.5, None], "n": 3, "flag": True,
                                               "nested": {"x": [None]}}


def test_reproduce_report_shows_windows_without_samples_as_dashes(tmp_path, monkeypatch):
    """reproduce's report.md with every flight lost at 0.005 s: its cells are '-', each table
    has the footnote once, no 'nan' anywhere."""
    import matplotlib
    matplotlib.use("Agg")
    import quadmpc.report as report
    sc = get_scenario("lemniscate")
    lost = run_scenario(sc, "proposed", config=SimConfig(t_final=1.0, envelope=1e-3))
    assert lost.status.startswith("lost at t=0.005 s") and len(lost.log) == 1
    monkeypatch.setattr(report, "SCENARIOS", {sc.name: sc})
    monkeypatch.setattr(report, "run_scenario", lambda s, ctrl, seed=0, plan_only=False: replace(lost, controller=ctrl))
    text = report.reproduce(tmp_path).read_text()
    rows = [line for line in text.splitlines()
            if line.startswith("| ") and ("| quadmpc" in line or "| plan-only" in line)]
    peers = len(report.peer_controllers(sc))   # nmpc, nmpc-offset where CasADi is installed
    assert len(rows) == 7 + peers, rows  # proposed, pid-ff, mpc-pid, proposed-tuned, robust; 2 floors
    assert all(line.split(" | ")[-3:] == ["-", "-", "- |"] for line in rows), rows
    assert text.count(EMPTY_WINDOW_REASON) == 1
    assert "nan" not in text.lower()


def test_store_holds_null_for_a_window_with_one_sample(tmp_path):
    row = fly("lemniscate", "proposed", 0, envelope=1e-3)     # lost at 0.005 s: one sample
    assert row["status"].startswith("lost at t=0.005 s")
    cols = [k for k in row if k.startswith("mse_")]
    assert len(cols) == 9 and all(row[k] is None for k in cols)
    assert row["rmse_x"] == 0.0                              # the one sample is a number
    with CampaignStore(tmp_path, campaign_config("lemniscate")) as store:
        assert store.insert(row)
    db = sqlite3.connect(tmp_path / CampaignStore.FILENAME)
    try:
        assert db.execute(f"SELECT {', '.join(cols)} FROM flights").fetchone() == (None,) * 9
    finally:
        db.close()


def test_store_configuration_is_strict_json_and_reopens(tmp_path):
    config = campaign_config("lemniscate", envelope=math.inf)       # inf: no tube
    with CampaignStore(tmp_path, config):
        pass
    db = sqlite3.connect(tmp_path / CampaignStore.FILENAME)
    try:
        stored = dict(db.execute("SELECT key, value FROM campaign_config"))
        for value in stored.values():
            strict(value)
        assert strict(stored["envelope"]) is None
        # a store written before its configuration was strict JSON is still the same campaign
        db.execute("UPDATE campaign_config SET value = 'Infinity' WHERE key = 'envelope'")
        db.commit()
    finally:
        db.close()
    with CampaignStore(tmp_path, campaign_config("lemniscate", envelope=math.inf)):
        pass
