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
