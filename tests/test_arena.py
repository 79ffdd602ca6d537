"""quadmpc arena: the matrix, resume, arena.json, the bisection, bad input.

Flights are short hovers of pid-ff (hundredths of a second each once compiled)."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from quadmpc.arena import EXPERIMENTS, Cell, bisect_threshold, plan_matrix, run_arena
from quadmpc.arena.cells import cell_world, skip_reason
from quadmpc.arena.run import QUICK, _Runner
from quadmpc.cli import main
from quadmpc.interfaces import CHANNELS
from quadmpc.vehicle import PAPER, get_vehicle


def _strict(text):
    def no(c):
        raise ValueError(f"not strict JSON: {c}")
    return json.loads(text, parse_constant=no)


def test_quick_matrix_is_every_experiment_level_by_trajectory_by_vehicle_without_the_no_effect_cells():
    plan = plan_matrix(quick=True, controllers=["pid-ff"])
    vs, ts = QUICK["vehicles"], QUICK["trajectories"]
    expected = {(e.name, float(I), t, v) for e in EXPERIMENTS.values() for I in e.quick for t in ts for v in vs}
    flown = {(c.experiment, float(c.intensity), c.trajectory, c.vehicle) for c in plan.cells}
    skipped = {(s["cell"]["experiment"], s["cell"]["intensity"], s["cell"]["trajectory"], s["cell"]["vehicle"])
               for s in plan.skipped}
    assert flown | skipped == expected and not flown & skipped
    assert len({c.id for c in plan.cells}) == len(plan.cells)
    # exactly the aerodynamic experiments on the vehicle without aerodynamic coefficients are skipped
    assert skipped == {k for k in expected if EXPERIMENTS[k[0]].needs_aero and not get_vehicle(k[3]).has_aero}
    assert all(s["reason"].startswith("no effect") for s in plan.skipped)
    assert plan.search["kinds"] == tuple(e for e in EXPERIMENTS if EXPERIMENTS[e].search_max is not None)


def test_full_matrix_has_the_four_paper_trajectories_random_paths_hover_and_three_vehicles():
    plan = plan_matrix(quick=False, controllers=["pid-ff"], experiments=["mass"])
    assert {c.trajectory for c in plan.cells} == {"aggressive", "lemniscate", "acrobatic", "aggressive-disturbed",
                                                  "random", "hover"}
    assert {c.vehicle for c in plan.cells} == {"paper", "crazyflie", "hummingbird"}
    assert len(plan.cells) == 6 * 3 * len(EXPERIMENTS["mass"].levels)
    rp = plan_matrix(controllers=["pid-ff"], world="rotorpy")
    assert {c.vehicle for c in rp.cells} == {"crazyflie", "hummingbird"}
    assert {c.experiment for c in rp.cells} == {"nominal", "wind", "mass"}


def test_each_experiment_sets_its_intensity_in_the_world():
    nominal = get_vehicle("crazyflie")
    true, ctrl, *_ = cell_world(Cell("mass", 0.3, "hover", "crazyflie"), nominal)
    assert true.mass == pytest.approx(1.3 * nominal.mass, rel=1e-15) and ctrl == nominal
    true, *_ = cell_world(Cell("thrust-coefficient", 0.25, "hover", "crazyflie"), nominal)
    assert true.k_f == pytest.approx(0.75 * nominal.k_f, rel=1e-15)
    _, _, _, dist, _, _ = cell_world(Cell("force", 0.2, "hover", "crazyflie"), nominal)
    assert np.allclose(dist.force(0.5), 0.0) and np.allclose(dist.force(2.0), [0.2 * nominal.mass * 9.81, 0, 0])
    _, _, _, dist, _, _ = cell_world(Cell("torque", 0.1, "hover", "crazyflie"), nominal)
    assert np.allclose(dist.torque(2.0), [0.1 * nominal.mass * 9.81 * nominal.arm, 0, 0])
    *_, faults, _ = cell_world(Cell("delay", 0.03, "hover", "crazyflie"), nominal)
    assert sorted(faults) == sorted(f"{c}:delayed=0.03@0" for c in CHANNELS)
    *_, faults, _ = cell_world(Cell("rotor-loss", 0.25, "hover", "crazyflie"), nominal)
    assert faults == ("motor1:weak=0.75@1",)
    assert skip_reason(Cell("wind", 4.0, "hover", "paper")).startswith("no effect")
    assert skip_reason(Cell("wind", 4.0, "hover", "crazyflie")) is None


def test_the_paper_trajectories_that_start_off_their_reference_get_the_campaign_tube():
    from quadmpc.arena.cells import PAPER_ENVELOPE, cell_envelope
    for tr in ("aggressive", "aggressive-disturbed", "acrobatic"):
        assert cell_envelope(Cell("nominal", 0, tr, "paper"), 2.0) == PAPER_ENVELOPE
    for tr in ("lemniscate", "hover", "random"):
        assert cell_envelope(Cell("nominal", 0, tr, "paper"), 2.0) == 2.0


@pytest.mark.parametrize("x_star", [0.0137, 0.37, 0.9])
def test_bisection_brackets_a_known_threshold_within_range_over_two_to_the_steps(x_star):
    steps = 7
    r = bisect_threshold(lambda x: 1.0 if x <= x_star else 0.5, 0.0, 1.0, steps)
    assert r["lo"] <= x_star < r["hi"]
    assert r["hi"] - r["lo"] == pytest.approx(1.0 / 2 ** steps, rel=1e-12)
    assert len(r["evaluations"]) == steps + 2


def test_bisection_of_a_falling_rate_finds_where_it_crosses_the_level():
    # rate(x) = 1 - x crosses 0.9 at x = 0.1
    r = bisect_threshold(lambda x: 1.0 - x, 0.0, 1.0, 10)
    assert r["lo"] <= 0.1 <= r["hi"] and r["hi"] - r["lo"] <= 2 ** -10
    assert bisect_threshold(lambda x: 1.0, 0.0, 1.0, 5)["above"] == 1.0
    assert bisect_threshold(lambda x: 0.0, 0.0, 1.0, 5)["below"] == 0.0


def test_bisection_on_real_hovers_cannot_place_the_thrust_threshold_beyond_what_the_rotors_can_lift(tmp_path):
    # Above I* = 1 - m g / (4 k_f w_max^2) the rotors cannot hold the weight. A 3 s hover in a
    # 0.3 m tube that succeeds therefore has a deficit a with a t^2 / 2 <= 0.3 m: (1 - I)/(1 - I*) >= 1 - 0.6/(9 g).
    v = PAPER
    i_star = 1.0 - v.mass * 9.81 / (4.0 * v.k_f * v.omega_max ** 2)
    bound = i_star + (0.6 / (9.0 * 9.81)) * (1.0 - i_star)
    with _Runner(tmp_path, inprocess=True, envelope=0.3) as runner:
        def rate(x):
            rs = runner.rows(Cell("thrust-coefficient", float(x), "hover", "paper", t_final=3.0), ("robust",), 1)
            return sum(r["success"] for r in rs) / len(rs)
        r = bisect_threshold(rate, 0.0, 0.95, 6)
    assert r["threshold"] is not None
    assert r["lo"] <= bound
    assert r["hi"] - r["lo"] <= 0.95 / 2 ** 6 + 1e-12
    seen = dict((x, s) for x, s in r["evaluations"])
    assert seen[r["lo"]] >= 0.9 and seen[r["hi"]] < 0.9


TINY = dict(controllers=["pid-ff"], experiments=["nominal", "mass"], vehicles=["paper"], trajectories=["hover"],
            trials=2, quick=True, search=False)


def test_arena_json_is_strict_json_with_the_stated_fields_and_resuming_flies_nothing(tmp_path):
    first = run_arena(tmp_path, inprocess=True, figures=False, **TINY)
    assert first["flights_flown"] == 2 * 2 and first["flights_already_stored"] == 0
    data = _strict((tmp_path / "arena.json").read_text())
    for key in ("controllers", "trials", "cells", "skipped", "failure_intensity", "delay_margin_s", "steady_part",
                "experiments", "envelope_m", "success_level", "flights_flown"):
        assert key in data
    cell = data["cells"][0]
    assert {"id", "experiment", "intensity", "trajectory", "vehicle", "steady_window_s"} <= set(cell)
    s = cell["controllers"]["pid-ff"]
    assert {"trials", "ok", "success_rate", "rms_steady_m", "plan_ms", "step_ms", "solver_failures"} <= set(s)
    assert s["trials"] == 2 and set(s["rms_steady_m"]) == {"p50", "p99"}
    assert s["null_reasons"]["plan_ms"]        # pid-ff has no MPC: no plan times, and the reason
    again = run_arena(tmp_path, inprocess=True, figures=False, **TINY)
    assert again["flights_flown"] == 0 and again["flights_already_stored"] == 4
    assert again["cells"] == first["cells"]
    more = run_arena(tmp_path, inprocess=True, figures=False, **{**TINY, "trials": 3})
    assert more["flights_flown"] == 2          # only the new seed of each cell


def test_arena_through_the_campaign_engine_resumes(tmp_path):
    opts = dict(TINY, experiments=["nominal"], trials=1)
    first = run_arena(tmp_path, workers=1, figures=False, **opts)
    assert first["flights_flown"] == 1
    assert run_arena(tmp_path, workers=1, figures=False, **opts)["flights_flown"] == 0
    assert (tmp_path / "arena.md").read_text().count("quadmpc-paper-hover-nominal-0") >= 1


@pytest.mark.parametrize("argv, word", [
    (["--controllers", "nonsense"], "nonsense"),
    (["--experiments", "hail"], "hail"),
    (["--vehicles", "blimp"], "blimp"),
    (["--trajectories", "zigzag"], "zigzag"),
    (["--world", "mars"], "mars"),
    (["--trials", "0"], "--trials"),
])
def test_bad_names_exit_2_with_one_line(tmp_path, capsys, argv, word):
    assert main(["arena", "--out", str(tmp_path / "a"), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and word in err and "Traceback" not in err


def test_an_out_that_is_a_file_exits_2_with_one_line_and_is_left_alone(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("keep")
    assert main(["arena", "--out", str(f), "--controllers", "pid-ff"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--out" in err
    assert f.read_text() == "keep"
