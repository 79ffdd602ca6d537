"""Campaigns: seeded draws, the Dask engine, the SQLite store, resume and faults.

Every campaign here runs through a real dask.distributed cluster of processes: a shared
two-worker LocalCluster (reached by its address, as ``--scheduler`` does) or one that
:func:`run_campaign` starts itself (``workers=K``). Most flights are shortened to
``T_SHORT`` seconds (the draws scale with the flight's duration); the CLI flies the
paper's 20 s.
"""
import functools
import importlib.util
import io
import json
import os
import re
import signal
import socket
import sqlite3
import subprocess
import sys
import time
from dataclasses import replace

import numpy as np
import pytest

if importlib.util.find_spec("distributed") is None:  # any other import problem is a failure
    pytest.skip("Dask is the campaign extra: pip install 'quadmpc[campaign]'", allow_module_level=True)

import cloudpickle  # noqa: E402  (installed with dask)
import dask  # noqa: E402

from quadmpc import campaign  # noqa: E402
from quadmpc.campaign import (WALL_CLOCK_FIELDS, CampaignStore, ProgressBar, campaign_config,  # noqa: E402
                              draw_flight, row_columns, run_campaign)
from quadmpc.cli import main  # noqa: E402
from quadmpc.scenarios import get_scenario  # noqa: E402
from quadmpc.sensors import TABLE6  # noqa: E402
from quadmpc.vehicle import PAPER  # noqa: E402

# the fault-injecting flight functions below must reach the workers, which cannot import tests/
cloudpickle.register_pickle_by_value(sys.modules[__name__])

SC = "aggressive-disturbed"
T_SHORT = 3.0          # s, flight length of the engine tests
PAPER_FORCE = np.linalg.norm([2.5, 2.0, 1.5])  # N, Sec. 4.2.4


@pytest.fixture(scope="module")
def cluster():
    from dask.distributed import LocalCluster
    # Dask's developer logs (each comm's last messages, the scheduler's transitions) keep their
    # last low-level-log-length entries, 1000 by default, a compute-task message with its batch's
    # arguments among them: bounded, but at 8 kB a message they fill for the first 16 MB, which the
    # streaming test would count as the engine's. Ten entries keep them out of its measurement; the
    # setting holds while the cluster lives, since a worker that replaces a killed one opens new comms.
    with dask.config.set({"distributed.admin.low-level-log-length": 10}):
        with dask.config.set({"distributed.scheduler.allowed-failures": 3,
                              "distributed.scheduler.worker-saturation": 1.0}):
            c = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0")
        yield c
        c.close()


def _table(path, drop=WALL_CLOCK_FIELDS):
    """Every row of a store, without the wall-clock fields, ordered by key."""
    db = sqlite3.connect(path)
    try:
        cur = db.execute("SELECT * FROM flights ORDER BY scenario, controller, seed")
        names = [d[0] for d in cur.description]
        return [{k: v for k, v in zip(names, r) if k not in drop} for r in cur.fetchall()]
    finally:
        db.close()


def _count(path):
    try:
        db = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=1.0)
        try:
            return db.execute("SELECT COUNT(*) FROM flights").fetchone()[0]
        finally:
            db.close()
    except sqlite3.OperationalError:  # not created yet
        return 0


# ---------------------------------------------------------------------------
# The draw
# ---------------------------------------------------------------------------
def test_draw_is_the_same_in_any_order_and_any_process():
    forward = [draw_flight(SC, s) for s in range(8)]
    backward = [draw_flight(SC, s) for s in reversed(range(8))][::-1]
    assert forward == backward
    assert forward[3] != forward[4]
    code = ("import json; from quadmpc.campaign import draw_flight; "
            "print(json.dumps([draw_flight('aggressive-disturbed', s).as_row() for s in (5, 2)]))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert json.loads(out) == [forward[5].as_row(), forward[2].as_row()]  # bit for bit through JSON


def test_draw_distributions_are_the_documented_ones():
    sc = get_scenario(SC)
    draws = [draw_flight(sc, s) for s in range(400)]
    for d in draws:
        for k in ("position", "velocity", "acceleration", "attitude", "rate"):
            assert 0.5 * getattr(TABLE6, k) <= getattr(d.noise, k) <= 1.5 * getattr(TABLE6, k)
        assert 0.0 <= d.force_magnitude <= 2.0 * PAPER_FORCE + 1e-12
        assert 2.0 <= d.t_on <= 14.0 and 0.5 <= d.t_off - d.t_on <= 4.0
        assert abs(d.mass_error) <= 0.1 and abs(d.k_f_error) <= 0.05
        assert max(abs(e) for e in d.inertia_error) <= 0.1
    units = np.array([np.array(d.force_W) / d.force_magnitude for d in draws])
    assert np.all(np.abs(np.linalg.norm(units, axis=1) - 1.0) < 1e-12)
    # uniform on the sphere: mean ~ 0 (sd 1/sqrt(3 n) = 0.029), each axis component uniform in [-1, 1]
    assert np.all(np.abs(units.mean(axis=0)) < 0.12)
    assert np.all(np.abs(np.mean(units ** 2, axis=0) - 1.0 / 3.0) < 0.06)
    mags = np.array([d.force_magnitude for d in draws])
    assert abs(mags.mean() - PAPER_FORCE) < 0.15 * PAPER_FORCE
    # the true vehicle carries the errors; the controller's stays Table 1's
    d = draws[7]
    v = d.vehicle(PAPER)
    assert v.mass == pytest.approx(PAPER.mass * (1 + d.mass_error), rel=1e-12)
    assert v.k_f == pytest.approx(PAPER.k_f * (1 + d.k_f_error), rel=1e-12)
    np.testing.assert_allclose(np.diag(v.inertia), np.diag(PAPER.inertia) * (1 + np.array(d.inertia_error)),
                               rtol=1e-12)
    # a scenario without a force or noise keeps none; its vehicle draws are the same seed's
    calm = draw_flight("aggressive", 7)
    assert calm.force_W is None and calm.noise.is_zero and calm.mass_error == d.mass_error


def test_fly_gives_the_true_vehicle_to_the_plant_and_the_nominal_one_to_the_controller(monkeypatch):
    import quadmpc.scenarios as scenarios
    seen = {}

    def fake_run(sc, controller, seed, vehicle, controller_vehicle, config, faults):
        seen.update(sc=sc, seed=seed, vehicle=vehicle, controller_vehicle=controller_vehicle, config=config,
                    faults=faults)
        raise RuntimeError("stop here")
    monkeypatch.setattr(scenarios, "run_scenario", fake_run)
    row = campaign.fly(SC, "proposed", 4, faults=("rate:off@3",), envelope=4.0)
    d = draw_flight(SC, 4)
    assert seen["controller_vehicle"] is PAPER
    assert seen["vehicle"].mass == pytest.approx(PAPER.mass * (1 + d.mass_error))
    assert seen["sc"].force == (d.force_W, d.t_on, d.t_off) and seen["sc"].noise == d.noise
    assert seen["config"].t_final == 20.0 and seen["seed"] == 4
    assert seen["config"].envelope == 4.0 and seen["faults"] == ("rate:off@3",)
    # fly never raises; the row has every column and says what happened
    assert row["status"] == "error: RuntimeError: stop here" and row["success"] == 0
    assert set(row) == {c for c, _ in row_columns(("0-8", "8-12", "12-20"))}
    assert row["force_magnitude"] == d.force_magnitude
    json.dumps(row)


def test_store_config_names_the_reference_by_its_public_path():
    """A store records the scenario's reference as module.name; that name is the public one, so
    stores stay valid whatever file of quadmpc.references defines the class."""
    import quadmpc.references as references
    for name in ("aggressive", "lemniscate", "acrobatic", "attitude"):
        sc = get_scenario(name)
        path = campaign_config(sc)["reference"]
        assert path == f"quadmpc.references.{sc.make_reference.__name__}"
        assert getattr(references, path.rsplit(".", 1)[1]) is sc.make_reference


# ---------------------------------------------------------------------------
# The engine
# ---------------------------------------------------------------------------
def test_small_campaign_through_a_process_cluster(cluster, tmp_path):
    res = run_campaign(SC, 4, scheduler=cluster.scheduler_address, out=tmp_path, t_final=T_SHORT)
    rows = _table(tmp_path / "campaign.sqlite", drop=())
    assert [r["seed"] for r in rows] == [0, 1, 2, 3]
    assert all(r["status"] == "ok" and r["t_end"] == pytest.approx(T_SHORT) for r in rows)
    assert all(int(r["worker"].rsplit(":", 1)[1]) != os.getpid() for r in rows)  # flown by the workers
    short = replace(get_scenario(SC), t_final=T_SHORT)
    for r in rows:
        drawn = draw_flight(short, r["seed"]).as_row()
        assert {k: r[k] for k in drawn} == drawn
        assert r["solve_ms_p50"] > 0 and r["solve_ms_p99"] >= r["solve_ms_p50"]
        assert 0.0 <= r["saturation_s"] <= T_SHORT and r["mpc_failures"] == 0
        assert r["mse_0_8_x"] > 0 and r["mse_8_12_x"] is None  # 8-12 s lies beyond a 3 s flight
    assert res.workers == 2 and res.computed == 4 and res.throughput_flights_per_min > 0
    s = res.summary["proposed"]
    assert s["flights"] == 4 and s["success_rate"] == 1.0
    x = np.array([r["mse_0_8_x"] for r in rows])
    assert s["mse"]["0-8"]["p50"][0] == pytest.approx(np.percentile(x, 50))
    assert s["mse"]["0-8"]["p99"][0] == pytest.approx(np.percentile(x, 99))
    assert s["mse"]["8-12"]["p90"] is None
    for p in res.plots.values():
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    json.dumps(res.to_json())
    # the same campaign again: nothing to fly, the same table
    again = run_campaign(SC, 4, scheduler="tcp://127.0.0.1:1", out=tmp_path, t_final=T_SHORT, plots=False)
    assert again.computed == 0 and again.workers is None  # never connected: nothing was missing
    assert _table(tmp_path / "campaign.sqlite", drop=()) == rows
    # a different campaign into the same folder is refused
    with pytest.raises(ValueError, match="different campaign.*t_final"):
        run_campaign(SC, 4, out=tmp_path, t_final=T_SHORT + 1)


def test_killed_campaign_resumes_to_the_table_of_an_uninterrupted_one(tmp_path):
    runs = 10
    ref = run_campaign(SC, runs, workers=2, out=tmp_path / "ref", plots=False)  # its own 2-process cluster
    assert ref.computed == runs
    out = tmp_path / "killed"
    argv = [sys.executable, "-m", "quadmpc.cli", "campaign", SC, "--runs", str(runs), "--workers", "1",
            "--out", str(out), "--quiet"]
    p = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    deadline = time.monotonic() + 120
    while _count(out / "campaign.sqlite") < 1 and p.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    os.killpg(p.pid, signal.SIGKILL)  # the CLI and its worker process, at once
    p.wait()
    p.stderr.close()
    n_kept = _count(out / "campaign.sqlite")
    assert 1 <= n_kept < runs, "the kill must land midway"
    again = subprocess.run(argv[:-1] + ["--json"], capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    obj = json.loads(again.stdout)
    assert obj["computed"] == runs - n_kept  # only what was missing
    assert obj["controllers"]["proposed"]["flights"] == runs
    # the same rows as the uninterrupted run with two workers: resume and worker count change nothing
    assert _table(out / "campaign.sqlite") == _table(tmp_path / "ref" / "campaign.sqlite")


def _crash_once(scenario, controller, seed, *, marker, victim, **options):
    """A flight that kills its worker process the first time it flies ``victim``."""
    if seed == victim and not os.path.exists(marker):
        with open(marker, "w") as f:
            f.write(str(os.getpid()))
        os._exit(1)
    return campaign.fly(scenario, controller, seed, **options)


def _crash_always(scenario, controller, seed, *, victim, **options):
    if seed == victim:
        os._exit(1)
    return campaign.fly(scenario, controller, seed, **options)


def test_worker_killed_mid_flight_is_flown_again_once(cluster, tmp_path):
    marker = tmp_path / "crashed"
    flight = functools.partial(_crash_once, marker=str(marker), victim=1)
    res = run_campaign(SC, 4, scheduler=cluster.scheduler_address, out=tmp_path / "c", t_final=T_SHORT,
                       flight=flight, plots=False)
    assert marker.exists()  # a worker did die in flight 1
    rows = _table(tmp_path / "c" / "campaign.sqlite", drop=())
    assert [r["seed"] for r in rows] == [0, 1, 2, 3] and all(r["status"] == "ok" for r in rows)
    assert res.computed == 4 and res.lost == []
    assert rows[1]["worker"] != f"{socket.gethostname()}:{marker.read_text()}"  # flown by another process


def test_flight_that_always_kills_its_worker_is_not_stored_and_is_retried_next_time(tmp_path):
    # 5 flights on 1 worker: the scheduler queues them (more than 2 per thread), so the worker
    # holds only the flight it flies and its death charges that flight alone
    flight = functools.partial(_crash_always, victim=0)
    res = run_campaign(SC, 5, workers=1, out=tmp_path, t_final=T_SHORT, flight=flight, allowed_failures=0,
                       plots=False, quiet=True)
    assert [(c, s) for c, s, _ in res.lost] == [("proposed", 0)] and "KilledWorker" in res.lost[0][2]
    assert [r["seed"] for r in _table(tmp_path / "campaign.sqlite")] == [1, 2, 3, 4]
    assert res.summary["proposed"]["flights"] == 4
    res = run_campaign(SC, 5, workers=1, out=tmp_path, t_final=T_SHORT, plots=False, quiet=True)
    assert res.computed == 1 and [r["seed"] for r in _table(tmp_path / "campaign.sqlite")] == [0, 1, 2, 3, 4]


def _absurd_force_on_seed_1(scenario, controller, seed, **options):
    if seed == 1:
        scenario = replace(scenario, force=((1e5, 0.0, 0.0),) + tuple(scenario.force[1:]))
    return campaign.fly(scenario, controller, seed, **options)


def test_diverging_flight_is_reported_and_the_campaign_goes_on(cluster, tmp_path):
    res = run_campaign(SC, 3, scheduler=cluster.scheduler_address, out=tmp_path, t_final=T_SHORT,
                       flight=_absurd_force_on_seed_1, plots=False)
    rows = _table(tmp_path / "campaign.sqlite")
    assert [r["status"] == "ok" for r in rows] == [True, False, True]
    bad = rows[1]
    m = re.match(r"diverged at t=(\d+\.\d+) s: \w+", bad["status"])
    assert m, bad["status"]
    assert bad["force_t_on"] <= float(m.group(1)) < T_SHORT  # it left the envelope once pushed
    assert bad["force_magnitude"] > 1e3 and bad["success"] == 0 and bad["t_end"] < T_SHORT
    s = res.summary["proposed"]
    assert s["success_rate"] == pytest.approx(2 / 3) and s["failures"] == {"diverged": 1}


def test_qp_failures_use_the_fallback_and_are_counted_in_the_row(cluster, tmp_path):
    t_final = 2.0
    over = {"solver": "osqp", "shortcut": False, "max_iter": 1}
    res = run_campaign(SC, 2, scheduler=cluster.scheduler_address, out=tmp_path, t_final=t_final,
                       mpc_overrides=over, plots=False)
    rows = _table(tmp_path / "campaign.sqlite")
    n_solves = round(t_final / 0.05) + 1
    for r in rows:
        assert r["t_end"] == pytest.approx(t_final), r["status"]  # the flight went on to the end
        assert 0 < r["mpc_failures"] <= 3 * n_solves  # failed axis solves (three axes per solve)
    assert res.summary["proposed"]["mpc_failures_total"] == sum(r["mpc_failures"] for r in rows)
    with pytest.raises(ValueError, match="different campaign.*mpc_overrides"):
        run_campaign(SC, 2, out=tmp_path, t_final=t_final)  # the same folder without the overrides


def test_cli_json_is_one_object(cluster, tmp_path, capsys):
    cluster.wait_for_workers(2, timeout=120)   # the worker-loss tests above kill workers; the nanny restarts them
    assert main(["campaign", SC, "--runs", "2", "--scheduler", cluster.scheduler_address,
                 "--out", str(tmp_path), "--json", "--quiet"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert obj["scenario"] == SC and obj["runs"] == 2 and obj["workers"] == 2
    c = obj["controllers"]["proposed"]
    assert c["flights"] == 2 and c["success_rate"] == 1.0
    assert set(c["mse"]) == {"0-8", "8-12", "12-20"}
    assert all(len(c["mse"][w][p]) == 3 for w in c["mse"] for p in ("p50", "p90", "p99"))
    assert obj["throughput_flights_per_min"] > 0
    assert (tmp_path / "mse_distribution.png").exists() and (tmp_path / "success_vs_force.png").exists()


def _strict_json(text):
    """JSON as strict parsers read it: NaN, Infinity and -Infinity are errors."""
    return json.loads(text, parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)))


def test_cli_summary_of_flights_lost_at_5_ms_is_strict_json_with_the_reason_of_its_nulls(cluster, tmp_path, capsys):
    """Eq. (46) with a 1 mm envelope: every flight is lost at 0.005 s (one sample), no window
    has an MSE; --json gives null and the reason, the text summary '-' and the reason once."""
    from quadmpc.campaign.summary import NO_MSE_REASON, NOTHING_FLOWN
    cluster.wait_for_workers(2, timeout=120)
    argv = ["campaign", "lemniscate", "--runs", "2", "--scheduler", cluster.scheduler_address,
            "--out", str(tmp_path), "--envelope", "1e-3", "--quiet"]
    assert main(argv + ["--json"]) == 0
    obj = _strict_json(capsys.readouterr().out)
    c = obj["controllers"]["proposed"]
    assert c["flights"] == 2 and c["ok"] == 0 and c["failures"] == {"lost": 2}
    assert set(c["mse"]) == {"0-6", "6-12", "0-12"}
    assert all(c["mse"][w][p] is None for w in c["mse"] for p in ("p50", "p90", "p99"))
    assert c["null_reasons"] == {"mse": NO_MSE_REASON}
    rows = _table(tmp_path / "campaign.sqlite")
    assert all(r["status"].startswith("lost at t=0.005 s") for r in rows)
    assert all(r[k] is None for r in rows for k in r if k.startswith("mse_"))        # NULL in the store
    assert main(argv) == 0                       # again: every flight is in the store
    out = capsys.readouterr().out
    assert out.count(NO_MSE_REASON) == 1 and "nan" not in out.lower()
    assert main(argv + ["--json"]) == 0
    obj = _strict_json(capsys.readouterr().out)
    assert obj["throughput_flights_per_min"] is None
    assert obj["null_reasons"] == {"throughput_flights_per_min": NOTHING_FLOWN}


@pytest.mark.parametrize("argv, words", [
    (["campaign", "nope", "--runs", "2"], "unknown scenario 'nope'"),
    (["campaign", SC, "--runs", "2", "--controller", "proposed", "bogus"], "unknown controller 'bogus'"),
    (["campaign", SC, "--runs", "0"], "runs: must be an integer >= 1"),
    (["campaign", SC, "--runs", "2", "--workers", "0"], "workers: must be an integer >= 1"),
    (["campaign", SC, "--runs", "2", "--workers", "1", "--scheduler", "tcp://x:1"], "not allowed with"),
    (["campaign", SC], "--runs"),
    (["campaign", SC, "--runs", "2", "--out", "{tmp}/a-file/sub"], "cannot be written"),
    (["campaign", SC, "--runs", "2", "--out", "{tmp}/other"], "holds a different campaign"),
    (["campaign", SC, "--runs", "2", "--scheduler", "tcp://127.0.0.1:1"], "cannot reach the Dask scheduler"),
])
def test_bad_input_is_one_line_exit_2(capsys, tmp_path, argv, words):
    (tmp_path / "a-file").write_text("")
    CampaignStore(tmp_path / "other", campaign_config(replace(get_scenario(SC), t_final=1.0))).close()
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    if "--out" not in argv:
        argv += ["--out", str(tmp_path / "out")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("quadmpc: error: ") and words in err[0], err


def test_progress_bar_shows_counts_and_eta():
    buf = io.StringIO()
    bar = ProgressBar(stream=buf, min_interval=0.0)
    for done in range(4):
        bar(done, 3, failed=int(done == 3))
    lines = buf.getvalue().splitlines()
    assert lines[0].startswith("[") and "0/3 flights" in lines[0] and "ETA --" in lines[0]
    assert "3/3 flights 100%" in lines[-1] and "ETA 0m00s" in lines[-1] and "(1 not ok)" in lines[-1]


# ---------------------------------------------------------------------------
# Campaigns that stream
# ---------------------------------------------------------------------------
def _cheap_row(scenario, controller, seed, *, log_path, **options):
    """A row without a flight (a few microseconds), its values a function of the seed; every
    7th flight is lost, every 5th has no 8-12 s window. It notes the seed it was asked for."""
    from quadmpc.campaign.store import row_columns, window_labels
    with open(log_path, "a") as f:
        f.write(f"{seed}\n")
    row = dict.fromkeys(c for c, _ in row_columns(window_labels(scenario)))
    row.update(draw_flight(scenario, seed).as_row())
    lost = seed % 7 == 3
    row.update(scenario=scenario.name, controller=controller, seed=seed, success=int(not lost),
               status="lost at t=1.000 s: position error 10.5 m" if lost else "ok", t_end=1.0, saturation_s=0.0,
               mpc_failures=seed % 3, wall_s=1e-4, finished_at=0.0, worker="w")
    rng = np.random.default_rng(seed)
    for c in row:
        if c.startswith("mse_") and not (seed % 5 == 1 and "8_12" in c):
            row[c] = float(rng.lognormal(-4, 2))
    return row


def _traced(fn):
    """(result, peak and final growth of the Python heap during ``fn`` in bytes, live heap at
    the marks ``fn`` records). A mark is taken after a full garbage collection, so that it counts
    what is kept, not cyclic garbage the collector has not reached yet: after a test module that
    leaves a large long-lived heap (the gymnasium tests), full collections are rare, and such
    garbage alone added 4 MB between the marks."""
    import gc
    import tracemalloc

    def mark():
        gc.collect()
        marks.append(tracemalloc.get_traced_memory()[0] - base)

    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        marks = []
        out = fn(mark)
        now, peak = tracemalloc.get_traced_memory()
        return out, peak - base, now - base, marks
    finally:
        tracemalloc.stop()


@pytest.mark.long   # among the slowest (docs/design/test-suite.md "Measurements")
def test_a_campaign_much_larger_than_its_window_streams_and_stores_each_seed_once(cluster, tmp_path):
    """20000 flights (that fly nothing, :func:`null_flight`) through a window of 4 batches of 50:
    whenever a batch arrives the scheduler (in this process) knows at most the window's 4 tasks
    (an engine that submits everything up front has 400 there), the Python heap of the client and
    the scheduler at the end is within 5 MB of the heap at a quarter of the campaign (an engine
    that kept one future, key or row per flight would add at least 15000 x 0.37 kB = 5.6 MB, the
    3.7 GB per 10 million flights of an engine that submits everything up front; with Dask's
    developer logs kept short (the ``cluster`` fixture) the rest of Dask adds about 0.3 MB here),
    and every seed is stored exactly once."""
    from quadmpc.campaign.flight import null_flight
    n, batch, window = 20000, 50, 4
    tasks = []

    def run(mark):
        def progress(done, total, failed):
            tasks.append(len(cluster.scheduler.tasks))
            if done in (n // 4, n):
                mark()
        return run_campaign(SC, n, scheduler=cluster.scheduler_address, out=tmp_path / "c", t_final=T_SHORT,
                            flight=null_flight, plots=False, batch=batch, window=window, progress=progress)

    res, peak, final, marks = _traced(run)
    assert res.computed == n and res.n_lost == 0 and res.duplicates == 0
    assert len(tasks) == n // batch + 1 and max(tasks) <= window, max(tasks)
    assert len(marks) == 2 and marks[1] - marks[0] < 5e6, marks
    db = sqlite3.connect(tmp_path / "c" / "campaign.sqlite")
    try:
        assert db.execute("SELECT COUNT(*), COUNT(DISTINCT seed), MIN(seed), MAX(seed) FROM flights").fetchone() == (
            n, n, 0, n - 1)
    finally:
        db.close()
    assert res.summary["proposed"]["flights"] == n and res.summary["proposed"]["success_rate"] == 1.0


def test_every_seed_is_asked_for_once_and_the_summary_is_numpys(cluster, tmp_path):
    """600 cheap flights with failures and missing windows, batched: each seed asked for once;
    the summary computed in the store (counts by kind, MPC fallbacks, percentiles) is the one
    numpy gives on the stored rows."""
    n = 600
    seen = tmp_path / "seen.txt"
    res = run_campaign(SC, n, scheduler=cluster.scheduler_address, out=tmp_path / "c", t_final=T_SHORT,
                       flight=functools.partial(_cheap_row, log_path=str(seen)), plots=False, window=6)
    assert res.computed == n and res.duplicates == 0
    assert sorted(int(x) for x in seen.read_text().split()) == list(range(n))
    rows = _table(tmp_path / "c" / "campaign.sqlite")
    s = res.summary["proposed"]
    assert s["flights"] == n and s["failures"] == {"lost": sum(1 for r in rows if not r["success"])}
    assert s["mpc_failures_total"] == sum(r["mpc_failures"] for r in rows)
    for lab, col in (("0-8", "mse_0_8_y"), ("8-12", "mse_8_12_y")):
        vals = [r[col] for r in rows if r["success"] and r[col] is not None]
        for q in (50, 90, 99):
            assert s["mse"][lab][f"p{q}"][1] == pytest.approx(np.percentile(vals, q), rel=1e-12)


@pytest.mark.parametrize("n", [1, 2, 3, 10, 257])
def test_percentiles_from_the_store_are_numpys(tmp_path, n):
    """Exact selection in SQLite against numpy.percentile (linear), with NULLs, failures and ties."""
    from quadmpc.campaign.store import row_columns, window_labels
    sc = get_scenario(SC)
    store = CampaignStore(tmp_path, campaign_config(sc))
    rng = np.random.default_rng(n)
    rows = []
    for seed in range(n + 5):
        row = dict.fromkeys(c for c, _ in row_columns(window_labels(sc)))
        row.update(scenario=SC, controller="proposed", seed=seed, status="ok", success=1)
        row["mse_0_8_x"] = float(rng.choice([0.5, 1.0, rng.normal()])) if seed < n else None
        rows.append(row)
    rows.append({**rows[0], "seed": n + 5, "status": "lost at t=1.000 s: position error 11 m", "success": 0,
                 "mse_0_8_x": 1e9})
    store.insert_many(rows)
    vals = [r["mse_0_8_x"] for r in rows if r["success"] and r["mse_0_8_x"] is not None]
    qs = (0, 1, 25, 50, 90, 99, 100)
    got = store.quantiles(SC, "proposed", n + 10, "mse_0_8_x", qs)
    np.testing.assert_allclose(got, [np.percentile(vals, q) for q in qs], rtol=1e-14, atol=1e-300)
    assert store.quantiles(SC, "proposed", n + 10, "mse_8_12_x", qs) == [None] * len(qs)
    assert store.tally(SC, "proposed", n + 10)[:3] == (n + 6, n + 5, {"lost": 1})
    with pytest.raises(ValueError, match="no column"):
        store.quantiles(SC, "proposed", 3, "mse_0_8_x; DROP TABLE flights", (50,))
    store.close()


def _rss_mb(pid):
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


@pytest.mark.skipif(not os.path.exists("/proc/self/status"), reason="reads the client's memory from /proc")
def test_ten_million_flights_start_within_seconds_and_the_client_stays_small(tmp_path):
    """A user's largest campaign: ``--runs 10000000 --workers 1``. The first flights are stored
    within a minute of the command (cluster start and the worker's imports included; measured
    about 15 s on the loaded 2-core machine) and the client process stays far under 1 GB
    (measured about 0.2 GB); then it is killed."""
    out = tmp_path / "huge"
    argv = [sys.executable, "-m", "quadmpc.cli", "campaign", "aggressive", "--runs", "10000000", "--workers", "1",
            "--out", str(out), "--quiet"]
    t0 = time.monotonic()
    p = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        rss = []
        while _count(out / "campaign.sqlite") < 2 and p.poll() is None and time.monotonic() - t0 < 120:
            rss.append(_rss_mb(p.pid))
            time.sleep(0.2)
        first = time.monotonic() - t0
        assert p.poll() is None, "the campaign ended"
        for _ in range(15):         # a few more seconds of streaming
            rss.append(_rss_mb(p.pid))
            time.sleep(0.2)
        stored = _count(out / "campaign.sqlite")
    finally:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()
    assert stored >= 2 and first < 60, (stored, first)
    assert max(rss) < 1024, max(rss)
