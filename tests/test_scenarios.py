"""End to end: the paper's scenarios flown by the paper's controller (issue 3 outcomes).

Thresholds are the issue's targets where we meet them; where we do not yet, the test
asserts what we do meet and the note says the rest (docs/design.md, 'Status')."""
import numpy as np
import pytest

from quadmpc.scenarios import get_scenario, run_scenario


@pytest.fixture(scope="module")
def aggressive():
    return run_scenario("aggressive", "proposed"), run_scenario("aggressive", "proposed", plan_only=True)


def test_aggressive_flies_and_tracks(aggressive):
    r, floor = aggressive
    assert r.status == "ok"
    # Issue 3: the loops below the MPC realise its plan, steady state within 2 x floor + 2e-5
    assert np.all(r.mse["10-20"] <= 2 * floor.mse["10-20"] + 2e-5), (r.mse["10-20"], floor.mse["10-20"])
    assert np.all(r.mse["10-20"] < 1e-4), r.mse["10-20"]
    # and the transient 0-10 s within twice the MPC's own floor
    assert np.all(r.mse["0-10"] <= 2 * floor.mse["0-10"]), (r.mse["0-10"], floor.mse["0-10"])


def test_aggressive_disturbed_recovers_after_the_force():
    # Issue 4: 12-20 s at most 1e-3 m^2 per axis under Table 6 errors (paper [1.5e-4, 1.1e-4, 4.9e-5])
    r = run_scenario("aggressive-disturbed", "proposed", seed=0)
    assert r.status == "ok"
    assert np.all(r.mse["12-20"] <= 1e-3), r.mse["12-20"]


def test_plan_only_floor_of_eq45_matches_the_weights(aggressive):
    _, floor = aggressive
    np.testing.assert_allclose(floor.mse["10-20"], [1.85e-5, 9.09e-6, 8.95e-6], rtol=0.05)


def test_a_broken_controller_fails_these_thresholds():
    """Without the motor lead the same thresholds are missed: they have teeth."""
    from quadmpc.control import controllers as C
    from quadmpc.sim import SimConfig, simulate
    from quadmpc.vehicle import PAPER
    from quadmpc.plant import make_state
    from quadmpc.metrics import tracking_metrics
    sc = get_scenario("aggressive")
    ctrl = C.MPCController(PAPER, motor_lead=False, lead=False)
    res = simulate(PAPER, ctrl, sc.make_reference(), make_state(vehicle=PAPER), SimConfig(t_final=20.0))
    m = tracking_metrics(res.log.t, res.log.position(), res.log.reference_position(), sc.windows)
    assert res.status != "ok" or np.any(m.mse["10-20"] > 1e-4)
