"""The compiled closed loop (quadmpc.sim.compiled) against the Python loop of quadmpc.sim.simulate.

Both fly the same controller on the same flight; the logs must agree column by column
to LOOP_RTOL of the column's scale (``solve_ms`` is wall-clock time and is left out)
and the statuses must be the same string, on: the Table 6 noise with the 9-11 s force,
inverted flight, the motor lead, a divergence, a non-finite plant state and a controller
that raises FloatingPointError mid-interval. The controller's state after the flight
(motor lead, y_prev, plan) must agree too.

The remaining differences are round-off: numpy's ``@`` and ``dot`` (its BLAS, of whatever
kernel it meets) in the Python chain against the compiled chain's scalar sums (tests/
roundoff.py): per attitude step at most about 1e-14 relative (the chain's bound away from
its singular branches, test_fast_kernels.py), carried on by a stable closed loop.
"""
import numpy as np
import pytest

import quadmpc.sim.compiled as loop
from roundoff import allocation_tie
from quadmpc.control.registry import make_controller
from quadmpc.plant import Disturbance, make_state
from quadmpc.references import AggressiveReference
from quadmpc.scenarios import SCENARIOS, _disturbance, _initial_state, run_scenario
from quadmpc.sensors import TABLE6, Sensor, rng_streams
from quadmpc.sim import LOG_COLUMNS, SimConfig, simulate, start_state
from quadmpc.vehicle import PAPER

LOOP_RTOL = 1e-8
"""Agreement of a log column, relative to the column's largest magnitude. Per step the loops
differ by at most about 1e-14 relative; the closed loop is stable and every stage is a
Lipschitz function of its inputs (the QPs and the allocation are strictly convex, so a tie
in an active set or a saturated flag moves nothing), so the difference stays within the
per-step bound times the loop's gain from a disturbance of one step to the state: about
1e3 for the loops flown here (settling in about 1 s at 200 Hz, once through saturated
transients). 1e-14 x 1e3 = 1e-11 leaves three orders to 1e-8; measured worst on every
OpenBLAS kernel and numba target tried: 4e-12 (docs/design/simulation-loops.md "Portable tests")."""

SENSITIVITY_FACTOR = 10.0
"""Where a closed loop amplifies round-off more than the 1e3 above (proposed-tuned's and
mpc-pid's saturated transients with observation errors: a perturbation of 4 ulp of the start
grows to 1e-8 and 1e-7 of a column's scale in 3 s), the tolerance is this factor times the
loop's own measured amplification: the largest difference between the compiled flight and
the same flight started 4 ulp away (:func:`perturbed_flights`). Measured, the two loops'
difference is at most 1.8 times that amplification for every registered controller."""

_COMPARED = [i for i, c in enumerate(LOG_COLUMNS) if c not in ("solve_ms", "saturated")]

U = 2.0 ** -53


def perturbed_start(x0, seed):
    """``x0`` with every entry moved by 4 ulp, in random directions."""
    rng = np.random.default_rng(seed)
    return x0 + 4 * U * np.abs(x0) * rng.choice([-1.0, 1.0], x0.size)


def _saturation_ties(log, vehicle, reachable):
    """The steps at which the demand of the log (tau_*_cmd, thrust_cmd) is within round-off of
    a motor limit, where the saturated flag may go either way (roundoff.allocation_tie). With
    ``reachable`` the limits are the speeds the motors can reach by the next step, from the
    motor lead's prediction, which the logged commands determine (MotorLead.command)."""
    D_inv = np.linalg.inv(vehicle.mixer)
    b = log[["tau_x_cmd", "tau_y_cmd", "tau_z_cmd", "thrust_cmd"]]
    cmds = log[["motor1_cmd_rpm", "motor2_cmd_rpm", "motor3_cmd_rpm", "motor4_cmd_rpm"]]
    decay = np.exp(-vehicle.k_m * 5e-3)
    w_lo, w_hi = vehicle.omega_min, vehicle.omega_max
    pred = np.full(4, vehicle.hover_rpm)
    ties = np.zeros(len(b), dtype=bool)
    for k in range(len(b)):
        if reachable:
            lo = np.clip(pred * decay + w_lo * (1 - decay), w_lo, w_hi) ** 2
            hi = np.clip(pred * decay + w_hi * (1 - decay), w_lo, w_hi) ** 2
        else:
            lo, hi = w_lo ** 2, w_hi ** 2
        ties[k] = allocation_tie(D_inv, b[k], lo, hi)
        pred = cmds[k] + (pred - cmds[k]) * decay
    return ties


def _assert_same_log(fast, slow, vehicle=PAPER, reachable=False, perturbed=()):
    """The two loops' logs agree column by column to LOOP_RTOL of the column's scale, or to
    SENSITIVITY_FACTOR times the difference between ``fast`` and the ``perturbed`` flights
    (the same compiled flight from a start 4 ulp away), whichever is larger."""
    assert fast.log.columns == slow.log.columns
    assert fast.log.data.shape == slow.log.data.shape
    differ = fast.log["saturated"] != slow.log["saturated"]
    if differ.any():
        assert np.all(_saturation_ties(slow.log, vehicle, reachable)[differ]), "saturated differs off a tie"
    for i in _COMPARED:
        a, b = fast.log.data[:, i], slow.log.data[:, i]
        amplified = max((float(np.nanmax(np.abs(a - p.log.data[:len(a), i]))) for p in perturbed if
                         len(p.log) == len(a)), default=0.0)
        assert np.array_equal(np.isnan(a), np.isnan(b)), LOG_COLUMNS[i]
        ok = ~np.isnan(b)
        if not ok.any():
            continue
        scale = np.max(np.abs(b[ok]))
        err = np.max(np.abs(a[ok] - b[ok]))
        tol = max(LOOP_RTOL * scale, SENSITIVITY_FACTOR * amplified)
        assert err <= tol, f"{LOG_COLUMNS[i]}: {err:.3g} above {tol:.3g} (scale {scale:.3g}, amplified {amplified:.3g})"


def _both(run):
    """``run(fast_loop)`` for the compiled and the Python loop; checks the compiled one
    is really taken. Returns (compiled, python) results."""
    calls = []
    real = loop.simulate_compiled

    def counting(*args):
        calls.append(1)
        return real(*args)

    loop.simulate_compiled = counting
    try:
        fast = run(True)
        assert calls, "simulate did not take the compiled loop"
        slow = run(False)
        assert len(calls) == 1, "SimConfig(fast_loop=False) still took the compiled loop"
    finally:
        loop.simulate_compiled = real
    return fast, slow


def _fly(reference, t_final, disturbance, x0=None, noise=None, envelope=10.0, faults=(), name="proposed",
         seed=4, **controller_kw):
    """A flight (``proposed`` by default) with the controllers kept, for both loops."""
    ctrls = []

    def run(fast):
        ctrl = make_controller(name, PAPER, **controller_kw)
        ctrls.append(ctrl)
        kw = {} if noise is None else {"noise": noise, "seed": seed}
        return simulate(PAPER, ctrl, reference, make_state(vehicle=PAPER) if x0 is None else x0,
                        SimConfig(t_final=t_final, fast_loop=fast, envelope=envelope), disturbance=disturbance,
                        faults=faults, **kw)

    fast, slow = _both(run)
    return fast, slow, ctrls


def _assert_same_controller_state(a, b):
    np.testing.assert_allclose(a.motors.rpm, b.motors.rpm, rtol=LOOP_RTOL)
    np.testing.assert_allclose(a.motors.rate, b.motors.rate, rtol=LOOP_RTOL, atol=LOOP_RTOL * 1e4)
    np.testing.assert_allclose(a.state.y_prev, b.state.y_prev, rtol=0, atol=LOOP_RTOL)
    assert a.state.flags[0] == b.state.flags[0]
    assert a.plan_.t0 == b.plan_.t0 and a.mpc.n_solves == b.mpc.n_solves


def test_block_of_uniforms_is_the_per_step_stream():
    block = rng_streams(5, 1)[0].uniform(-1.0, 1.0, size=(300, 15))
    g = rng_streams(5, 1)[0]
    assert np.array_equal(block, np.array([g.uniform(-1.0, 1.0, size=15) for _ in range(300)]))
    # and the Sensor draws exactly these, 15 per measured step
    s = Sensor(TABLE6, rng_streams(5, 1)[0])
    x = make_state(vehicle=PAPER)
    m = [s.measure(0.0, x, np.zeros(3)) for _ in range(3)]
    np.testing.assert_array_equal([mi.p_W for mi in m], x[:3] + TABLE6.position * block[:3, 0:3])


@pytest.mark.parametrize("name, t_final", [("aggressive-disturbed", 12.0), ("acrobatic", 2.0)])
def test_scenarios_agree(name, t_final):
    fast, slow = _both(lambda f: run_scenario(name, config=SimConfig(t_final=t_final, fast_loop=f)))
    assert fast.status == slow.status == "ok"
    _assert_same_log(fast, slow)
    assert len(fast.log) == round(t_final / 5e-3) + 1
    if name == "aggressive-disturbed":  # the force really is in the log, and the noise
        assert np.max(fast.log["f_ext_x"]) == 2.5
        assert 0.02 < np.max(np.abs(fast.log["x_meas"] - fast.log["x"])) <= 0.05


def test_inverted_flight_and_controller_state_agree():
    sc = SCENARIOS["acrobatic"]
    ref = sc.make_reference()
    fast, slow, (cf, cs) = _fly(ref, 1.5, _disturbance(sc, PAPER, ref, 0), x0=_initial_state(sc, PAPER, ref),
                                mpc_overrides=sc.mpc_overrides)
    assert fast.status == slow.status == "ok"
    _assert_same_log(fast, slow)
    _assert_same_controller_state(cf, cs)


def test_motor_lead_and_noise_agree():
    fast, slow, (cf, cs) = _fly(AggressiveReference(), 1.0, Disturbance(), noise=TABLE6, lead=True)
    assert fast.status == slow.status == "ok"
    _assert_same_log(fast, slow)
    _assert_same_controller_state(cf, cs)


def test_reachable_allocation_agrees_with_the_python_chain():
    """proposed-tuned's allocation within the reachable speeds, saturating in the transient:
    the compiled step in the compiled loop against the Python modules (Allocator.solve with
    per-motor bounds, MotorLead.reachable) in the Python loop."""
    def run(fast):
        ctrl = make_controller("proposed", PAPER, reachable_allocation=True, compiled=fast)
        return simulate(PAPER, ctrl, AggressiveReference(), make_state(vehicle=PAPER),
                        SimConfig(t_final=1.0, fast_loop=fast), disturbance=Disturbance())

    fast, slow = _both(run)
    assert fast.status == slow.status == "ok"
    assert fast.log["saturated"].sum() > 10
    _assert_same_log(fast, slow, reachable=True)


def test_saturation_ties_are_the_demands_on_a_motor_limit():
    """The flag comparison's escape is narrow: in a saturating flight almost no step is a tie
    (the demands lie inside the box or well outside it), a demand placed on a motor limit is
    one, and the same demand 1e-9 of the range inside is not."""
    res = simulate(PAPER, make_controller("proposed", PAPER), AggressiveReference(), make_state(vehicle=PAPER),
                   SimConfig(t_final=1.0), disturbance=Disturbance())
    log = res.log
    assert log["saturated"].sum() > 10
    assert _saturation_ties(log, PAPER, False).mean() < 0.01
    from quadmpc.sim import FlightLog
    lo, hi = PAPER.omega_min ** 2, PAPER.omega_max ** 2
    row = log.data[:1].copy()
    cols = {c: i for i, c in enumerate(LOG_COLUMNS)}
    for u1, tie in ((hi, True), (hi - 1e-9 * (hi - lo), False)):
        b = PAPER.mixer @ np.array([u1, 0.5 * (lo + hi), 0.5 * (lo + hi), 0.5 * (lo + hi)])
        for name, val in zip(("tau_x_cmd", "tau_y_cmd", "tau_z_cmd", "thrust_cmd"), b):
            row[0, cols[name]] = val
        assert _saturation_ties(FlightLog(row), PAPER, False)[0] == tie


def test_divergence_agrees():
    push = np.array([0.0, 400.0, 0.0])  # N: 400 m/s^2 sideways, far beyond the thrust
    fast, slow, _ = _fly(AggressiveReference(), 2.0, Disturbance(force_W=lambda t: push), envelope=None)
    assert fast.status.startswith("diverged at t=") and "speed" in fast.status
    assert fast.status == slow.status
    _assert_same_log(fast, slow)


def test_leaving_the_envelope_is_lost_in_both_loops():
    """A flight whose true position leaves the tube around the reference ends with 'lost at t=...
    s: position error ... m' at the first attitude step outside it, the same in both loops; the
    error it names is the log's, just above the tube's radius."""
    push = np.array([0.0, 40.0, 0.0])  # N: about 41 m/s^2 sideways, beyond what the MPC's box allows
    for envelope in (10.0, 3.0):
        ref = AggressiveReference()
        fast, slow, _ = _fly(ref, 3.0, Disturbance(force_W=lambda t: push), x0=start_state(PAPER, ref),
                             envelope=envelope)
        assert fast.status == slow.status and fast.status.startswith("lost at t="), fast.status
        _assert_same_log(fast, slow)
        log = fast.log
        err = np.linalg.norm(log.position() - log.reference_position(), axis=1)
        assert np.all(err <= envelope)          # every logged step was inside
        t_lost = float(fast.status.split("t=")[1].split(" s")[0])
        assert t_lost == pytest.approx(log.t[-1] + 5e-3, abs=1e-9)
        named = float(fast.status.rsplit("error ", 1)[1].split(" m")[0])
        assert envelope < named < envelope + 0.5   # the step after the last logged one: 41 m/s^2 x 5 ms x ~1.5 s
    with pytest.raises(ValueError, match="envelope"):
        SimConfig(envelope=0.0)


def test_non_finite_state_agrees():
    def force(t):  # NaN from t = 1.0125 s: inside the RK4 stages of the step at 1.010 s
        return np.full(3, np.nan) if t >= 1.0125 else np.zeros(3)

    fast, slow, _ = _fly(AggressiveReference(), 2.0, Disturbance(force_W=force))
    assert fast.status == slow.status == "non-finite state at t=1.015 s"
    assert len(fast.log) == len(slow.log) == 203
    _assert_same_log(fast, slow)


class _YawGoesNaN(AggressiveReference):
    """Eq. (45) whose yaw is NaN from 1.0125 s: the attitude law then raises
    FloatingPointError inside the compiled step, mid MPC interval (step 203)."""

    def sample_many(self, ts):
        D, Y = super().sample_many(ts)
        Y[:, np.asarray(ts) >= 1.0125] = np.nan
        return D, Y


def test_controller_error_mid_interval_agrees():
    fast, slow, (cf, cs) = _fly(_YawGoesNaN(), 2.0, Disturbance())
    assert fast.status == slow.status
    assert fast.status == ("controller stopped at t=1.015 s: attitude law produced a non-finite "
                           "torque or thrust")
    assert len(fast.log) == len(slow.log) == 203
    _assert_same_log(fast, slow)
    np.testing.assert_allclose(cf.motors.rpm, cs.motors.rpm, rtol=LOOP_RTOL)
    assert cf.state.flags[0] and cs.state.flags[0]


@pytest.mark.parametrize("case", ["numpy plant", "sensor", "python controller"])
def test_hook_keeps_the_python_loop_where_it_must(case, monkeypatch):
    def refuse(*args):
        raise AssertionError("compiled loop taken")

    monkeypatch.setattr(loop, "simulate_compiled", refuse)
    ctrl = make_controller("proposed", PAPER, compiled=case != "python controller")
    kw = {"sensor": Sensor()} if case == "sensor" else {}
    cfg = SimConfig(t_final=0.1, plant_backend="numpy" if case == "numpy plant" else "numba")
    r = simulate(PAPER, ctrl, AggressiveReference(), make_state(vehicle=PAPER), cfg, **kw)
    assert r.status == "ok" and len(r.log) == 21


def test_a_controller_that_overrides_update_is_refused_loudly():
    from quadmpc.control.controllers import MPCController

    class Custom(MPCController):
        def update(self, t, meas, reference):
            return super().update(t, meas, reference)

    with pytest.raises(TypeError, match="overrides update"):
        simulate(PAPER, Custom(PAPER), AggressiveReference(), make_state(vehicle=PAPER), SimConfig(t_final=0.1))
    r = simulate(PAPER, Custom(PAPER), AggressiveReference(), make_state(vehicle=PAPER),
                 SimConfig(t_final=0.1, fast_loop=False))
    assert r.status == "ok"


@pytest.mark.parametrize("name", ["pid-ff", "proposed"])
def test_the_compiled_loop_integrates_the_disturbance_function_at_every_step(name):
    """The force and torque of the compiled loop are tabulated ahead (in chunks of steps); at
    every logged step they are the disturbance's functions of time, also for a controller
    without a plan, which flies the whole flight (here 2401 steps) in one compiled segment."""
    from quadmpc.plant import constant_force_window
    from quadmpc.sensors import SampledTorqueNoise
    force = constant_force_window((2.5, 2.0, 1.5), 9.0, 11.0)
    torque = SampledTorqueNoise(np.full(3, 1e-3), 0.2, 12.0, np.random.default_rng(0))
    ref = AggressiveReference()
    res = simulate(PAPER, make_controller(name, PAPER), ref, start_state(PAPER, ref), SimConfig(t_final=12.0),
                   disturbance=Disturbance(force_W=force, torque_B=torque))
    assert res.status == "ok" and len(res.log) == 2401
    t = res.log.t
    np.testing.assert_array_equal(res.log[["f_ext_x", "f_ext_y", "f_ext_z"]], [force(s) for s in t])
    np.testing.assert_array_equal(res.log[["tau_ext_x", "tau_ext_y", "tau_ext_z"]], [torque(s) for s in t])


_ALLOCATIONS = r"""
import gc, json, sys
from numba.core.runtime import rtsys
from quadmpc.control.registry import make_controller, CONTROLLER_NAMES, REGISTRY
from quadmpc.faults import parse_faults
from quadmpc.scenarios import SCENARIOS, _initial_state
from quadmpc.sim import SimConfig, simulate
from quadmpc.vehicle import PAPER
sc = SCENARIOS["aggressive"]; ref = sc.make_reference(); x0 = _initial_state(sc, PAPER, ref)
faults = parse_faults(["attitude:garbage@0.5-0.6", "position:stuck@0.7-0.8", "motor2:weak@0.9"])
out = {}
for name in (n for n in CONTROLLER_NAMES if REGISTRY[n].compiled):
    c = make_controller(name, PAPER)
    simulate(PAPER, c, ref, x0, SimConfig(t_final=1.0), faults=faults)
    counts = []
    for t_final in (1.0, 2.0):
        gc.collect(); a = rtsys.get_allocation_stats()
        r = simulate(PAPER, c, ref, x0, SimConfig(t_final=t_final), faults=faults)
        gc.collect(); b = rtsys.get_allocation_stats()
        counts.append([b.alloc - a.alloc, (b.alloc - b.free) - (a.alloc - a.free),
                       (b.mi_alloc - b.mi_free) - (a.mi_alloc - a.mi_free), r.status])
    out[name] = counts
json.dump(out, sys.stdout)
"""


def test_the_compiled_loop_leaks_nothing_and_allocates_nothing_per_step():
    """The compiled loop and everything it calls are built without numba's reference counts
    (docs/design/simulation-loops.md "One controller interface, one compiled path"): it must neither leak numba's memory (what the kernels allocate is
    freed) nor allocate per step. ``pid-ff`` has no plan hook, so its whole flight, faults
    included, is compiled code: it allocates nothing at all, for one second as for two. The MPC
    controllers allocate in their Python plan only, and free all of it."""
    import json
    import os
    import subprocess
    import sys
    env = dict(os.environ, NUMBA_NRT_STATS="1")
    run = subprocess.run([sys.executable, "-c", _ALLOCATIONS], capture_output=True, text=True, env=env,
                         timeout=1200)
    assert run.returncode == 0, run.stderr[-2000:]
    counts = json.loads(run.stdout)
    for name, ((n1, net1, mi1, _), (n2, net2, mi2, _)) in counts.items():
        assert (net1, mi1, net2, mi2) == (0, 0, 0, 0), (name, counts[name])
    assert counts["pid-ff"][0][0] == 0 and counts["pid-ff"][1][0] == 0, counts["pid-ff"]
