"""The reproduce report's number formatting."""
import numpy as np

from quadmpc.report import ROUNDOFF_MSE, _fmt
from quadmpc.scenarios import run_scenario


def test_round_off_mses_print_the_same_on_every_machine():
    """A plan-only flight of Eq. (46) keeps z = 1 m exactly in exact arithmetic: its z MSE is
    round-off (1e-31 to 1e-25 m^2 depending on the BLAS kernel), below ROUNDOFF_MSE, and the
    report prints it as such; the x, y floors (1e-3 m^2 and more) print as numbers."""
    r = run_scenario("lemniscate", "proposed", plan_only=True)
    z = [r.mse[w][2] for w in r.mse]
    assert all(0.0 <= v < ROUNDOFF_MSE for v in z), z
    assert all(r.mse[w][0] > 1e-6 for w in r.mse)
    assert _fmt(r.mse["6-12"]).endswith(", <1e-20]")
    assert _fmt(np.array([1.234e-5, 0.0, 2e-20])) == "[1.23e-05, <1e-20, 2e-20]"


def _fake_reproduce(tmp_path, monkeypatch, casadi):
    """reproduce with every flight replaced by a fixed result (the rows' layout, not the flights),
    and CasADi present or not."""
    import importlib.util

    import quadmpc.report as report
    from quadmpc.scenarios import RunResult
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: (real(name, *a) if casadi or name != "casadi" else None))
    flown = []

    def fake(sc, ctrl, seed=0, plan_only=False):
        flown.append(ctrl)
        mse = {f"{a:g}-{b:g}": np.full(3, 1e-4) for a, b in sc.windows}
        return RunResult(sc.name, ctrl, "ok", mse, np.zeros(3), np.zeros(3), None, None)
    monkeypatch.setattr(report, "run_scenario", fake)
    import matplotlib.pyplot as plt

    import quadmpc.plots as plots
    for fig in ("attitude_figure", "trajectory_figure"):
        monkeypatch.setattr(plots, fig, lambda sc, flown: plt.figure(figsize=(1, 1)))
    return report.reproduce(tmp_path).read_text(), flown


def test_the_report_has_nmpc_rows_with_casadi_and_says_why_not_without(tmp_path, monkeypatch):
    import importlib.util
    text, flown = _fake_reproduce(tmp_path, monkeypatch, casadi=False)
    assert "nmpc" not in flown and "nmpc-offset" not in flown
    line = [s for s in text.splitlines() if "nmpc" in s]
    assert len(line) == 1 and "pip install 'quadmpc[nmpc]'" in line[0], line
    if importlib.util.find_spec("casadi") is not None:
        text, flown = _fake_reproduce(tmp_path, monkeypatch, casadi=True)
        rows = [s for s in text.splitlines() if s.startswith(("| nmpc |", "| nmpc-offset |"))]
        assert len(rows) == 2 * 4 and all("peer, not in the paper" in r for r in rows), rows  # 4 position scenarios
        assert "quadmpc[nmpc]" not in text
