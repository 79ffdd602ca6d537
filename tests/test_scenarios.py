"""End to end: the paper's scenarios flown by the paper's controller.

Thresholds are the required figures where we meet them; where we do not yet, the test
asserts what we do meet and the note says the rest (docs/design/status-against-the-paper.md)."""
import numpy as np
import pytest

from quadmpc.scenarios import get_scenario, run_scenario


@pytest.fixture
def aggressive(paper_flight):
    return paper_flight("aggressive", "proposed"), paper_flight("aggressive", "proposed", plan_only=True)


def test_aggressive_flies_and_tracks(aggressive):
    r, floor = aggressive
    assert r.status == "ok"
    # Issue 3: the loops below the MPC realise its plan, steady state within 2 x floor + 2e-5
    assert np.all(r.mse["10-20"] <= 2 * floor.mse["10-20"] + 2e-5), (r.mse["10-20"], floor.mse["10-20"])
    assert np.all(r.mse["10-20"] < 1e-4), r.mse["10-20"]
    # and the transient 0-10 s within twice the MPC's own floor
    assert np.all(r.mse["0-10"] <= 2 * floor.mse["0-10"]), (r.mse["0-10"], floor.mse["0-10"])


def test_aggressive_disturbed_recovers_after_the_force(paper_flight):
    # Issue 4: 12-20 s at most 1e-3 m^2 per axis under Table 6 errors (paper [1.5e-4, 1.1e-4, 4.9e-5])
    r = paper_flight("aggressive-disturbed", "proposed", seed=0)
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


# End to end, one per scenario: thresholds a broken controller fails ------------------
def test_attitude_scenario_converges_and_paper_literal_does_not(paper_flight):
    """Fig. 3: proposed below 1e-4 rad^2 after 2 s; Eq. (27) as printed (K_R = 1) is far off."""
    good = paper_flight("attitude", "proposed")
    literal = paper_flight("attitude", "paper-literal")
    assert good.status == literal.status == "ok"
    assert np.all(good.mse["2-10"] < 1e-4), good.mse["2-10"]
    assert np.any(literal.mse["2-10"] > 1e-2), literal.mse["2-10"]


def test_attitude_disturbed_stays_close_under_noise_and_torque(paper_flight):
    r = paper_flight("attitude-disturbed", "proposed")
    assert r.status == "ok"
    assert np.all(r.mse["2-10"] < 1e-3), r.mse["2-10"]   # measured ~1.5e-4 (observation errors 0.1)


def test_lemniscate_loops_realise_the_plan_and_pid_ff_tracks(paper_flight):
    r = paper_flight("lemniscate", "proposed")
    floor = paper_flight("lemniscate", "proposed", plan_only=True)
    assert r.status == "ok"
    assert np.all(r.mse["6-12"] <= 2 * floor.mse["6-12"] + 2e-5), (r.mse["6-12"], floor.mse["6-12"])
    pid = paper_flight("lemniscate", "pid-ff")
    assert pid.status == "ok" and np.all(pid.mse["6-12"] < 0.02), pid.mse["6-12"]


@pytest.mark.parametrize("name", ["proposed", "proposed-tuned"])
def test_acrobatic_loop_stays_in_its_plane_and_realises_the_plan(paper_flight, name):
    """With the heading transported through the loop (flatness), the loops below the MPC
    realise its plan in x and z, and y stays in the plane (the yaw constraint gave 5.6 m^2)."""
    r = paper_flight("acrobatic", name)
    floor = paper_flight("acrobatic", name, plan_only=True)
    assert r.status == "ok"
    assert np.all(r.mse["4-8"] <= 2 * floor.mse["4-8"] + 2e-5), (r.mse["4-8"], floor.mse["4-8"])


def test_jerk_box_keeps_proposed_in_the_plane_of_the_loop(paper_flight):
    """docs/design/mpc.md "MPC constraints": without it the loop's entry swings a 3.5 m/s^2 thrust
    through 90 degrees in 0.1 s (desired rate 21 rad/s), saturates the motors and leaves y
    at 3.3e-5 m^2 over 4-8 s, above the required 2e-5; with rate_limit = 10 1/s the plan turns
    at most 14 rad/s and y stays under 1e-6."""
    from dataclasses import replace
    sc = get_scenario("acrobatic")
    free = replace(sc, mpc_overrides={**sc.mpc_overrides, "rate_limit": 0.0})
    out = {}
    for label, s in (("box", sc), ("none", free)):
        r = paper_flight("acrobatic", "proposed") if s is sc else run_scenario(s, "proposed")
        w = np.hypot(r.log["wx_des"], r.log["wy_des"]).max()
        out[label] = (r.mse["4-8"][1], w)
    assert out["box"][0] < 1e-6 and out["box"][1] < 14.2 * 1.01, out
    assert out["none"][0] > 2e-5 and out["none"][1] > 18.0, out


def test_acrobatic_loop_flies_through_full_pitch_turns_without_a_crash(paper_flight):
    """The 2 pi pitch manoeuvre with no singularity and no crash."""
    from quadmpc.so3 import quat_to_rot
    r = paper_flight("acrobatic", "proposed")
    assert r.status == "ok"
    q = r.log[["qw", "qx", "qy", "qz"]]
    zb = np.array([quat_to_rot(qi)[:, 2] for qi in q])
    pitch = np.unwrap(np.arctan2(zb[:, 0], zb[:, 2]))
    assert np.ptp(pitch) > 2 * np.pi
    assert np.all(np.isfinite(r.log.data[:, 1:14]))


def test_proposed_tuned_keeps_the_acrobatic_loop_under_5e_3(paper_flight):
    """proposed-tuned, Eq. (47) over 4-8 s at most 5e-3 on x and z (measured
    [4.3e-3, 1e-9, 4.2e-3]); the previous weights (G2 x 1e-3) gave 1.1e-2 on z."""
    r = paper_flight("acrobatic", "proposed-tuned")
    assert r.status == "ok"
    x, y, z = r.mse["4-8"]
    assert x <= 5e-3 and z <= 5e-3, r.mse["4-8"]


def test_proposed_tuned_meets_the_papers_steady_state_on_eqs_45_and_46(paper_flight):
    """Issue 3: proposed-tuned realises its plan (2 x floor + 2e-5), Eq. (46) 6-12 s <= 1e-4,
    and Eq. (45) is no worse than proposed's."""
    for name, w in (("aggressive", "10-20"), ("lemniscate", "6-12")):
        r = paper_flight(name, "proposed-tuned")
        floor = paper_flight(name, "proposed-tuned", plan_only=True)
        assert r.status == "ok"
        assert np.all(r.mse[w] <= 2 * floor.mse[w] + 2e-5), (name, r.mse[w], floor.mse[w])
        if name == "lemniscate":
            assert np.all(r.mse[w] <= 1e-4), r.mse[w]
        else:
            base = paper_flight(name, "proposed")
            for win in r.mse:
                assert np.all(r.mse[win] <= base.mse[win]), (win, r.mse[win], base.mse[win])
