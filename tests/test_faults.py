"""Fault injection: the specification, what each fault does to the measurement or the plant
(in both loops alike), and what every registered controller does about each kind of fault.

The responses are the controllers' own declarations (``controller.fault_responses``,
:class:`quadmpc.interfaces.FaultResponse`); the parametrised tests fly each declaration and
fail if the controller does something else. A controller added to the registry that
declares nothing fails :func:`test_every_controller_declares_a_response_to_every_fault`.
"""
import math

import numpy as np
import pytest
from test_loop import _assert_same_log, _both

from quadmpc.cli import main
from quadmpc.control.registry import CONTROLLER_NAMES, make_controller
from quadmpc.faults import (DEFAULT_DELAY, DEFAULT_WEAK, GARBAGE_SCALE, Fault, FaultError, fault_steps, parse_fault,
                            parse_faults)
from quadmpc.interfaces import CHANNELS, FAULT_KINDS, Command, Controller, FaultResponse, status_kind
from quadmpc.plant import Disturbance, Plant, make_state, state_derivative
from quadmpc.references import AggressiveReference, LemniscateReference
from quadmpc.scenarios import SCENARIOS, run_scenario
from quadmpc.sensors import NO_NOISE, TABLE6
from quadmpc.sim import SimConfig, simulate, start_state
from quadmpc.vehicle import PAPER

DT = 5e-3


# ---------------------------------------------------------------------------
# The specification
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("spec, fault, canonical", [
    ("position:stuck@8-8.5", Fault("position", "stuck", 8.0, 8.5), "position:stuck@8-8.5"),
    ("rate:delayed@10", Fault("rate", "delayed", 10.0, math.inf, DEFAULT_DELAY), "rate:delayed=0.02@10"),
    ("rate:delayed=0.03@1.5-2", Fault("rate", "delayed", 1.5, 2.0, 0.03), "rate:delayed=0.03@1.5-2"),
    ("motor2:weak@5", Fault("motor2", "weak", 5.0, math.inf, DEFAULT_WEAK), "motor2:weak=0.8@5"),
    ("Motor4:OFF@0", Fault("motor4", "off", 0.0), "motor4:off@0"),
    ("attitude:garbage@.5-1e1", Fault("attitude", "garbage", 0.5, 10.0), "attitude:garbage@0.5-10"),
    ("velocity:off@1", Fault("velocity", "off", 1.0), "velocity:off@1"),
])
def test_fault_specs_parse_to_their_canonical_form(spec, fault, canonical):
    f = parse_fault(spec)
    assert f == fault and str(f) == canonical and parse_fault(str(f)) == f
    assert parse_fault(f) is f


@pytest.mark.parametrize("spec, words", [
    ("posit:stuck@8", "unknown unit 'posit'"),
    ("motor5:off@8", "unknown unit 'motor5'"),
    ("position:weak@8", "unknown type 'weak' for position"),
    ("motor1:stuck@8", "unknown type 'stuck' for motor1"),
    ("position:stuck@-1", "negative start"),
    ("position:stuck@x", "bad start time 'x'"),
    ("position:stuck@8-8", "end: must be a time after the start"),
    ("position:stuck@8-7", "end: must be a time after the start"),
    ("position:stuck@8-", "missing or negative end"),
    ("position:stuck", "expected UNIT:TYPE"),
    ("rate:delayed=0@1", "delay must be in (0, 1]"),
    ("rate:delayed=abc@1", "bad value 'abc'"),
    ("motor1:weak=1.2@1", "share of thrust kept must be in [0, 1)"),
    ("position:off=3@1", "off takes no value"),
])
def test_bad_fault_specs_are_named_errors(spec, words):
    with pytest.raises(FaultError) as e:
        parse_fault(spec)
    assert words in str(e.value) and "\n" not in str(e.value)


def test_faults_of_one_unit_may_not_overlap_and_must_start_in_the_flight():
    assert len(parse_faults(["position:stuck@1-2", "position:off@2-3", "velocity:off@1.5"])) == 3
    with pytest.raises(FaultError, match="act on position at the same time"):
        parse_faults(["position:stuck@1-2", "position:off@1.5"])
    with pytest.raises(FaultError, match="starts at 30 s, not before the flight's end"):
        parse_faults(["rate:off@30"], t_final=20.0)


def test_a_fault_acts_from_the_first_step_at_its_start_to_the_last_before_its_end():
    assert fault_steps(parse_fault("rate:off@8-8.5"), DT) == (1600, 1700)
    assert fault_steps(parse_fault("rate:off@8.0025-8.5001"), DT) == (1601, 1701)
    k0, k1 = fault_steps(parse_fault("rate:off@8"), DT)
    assert k0 == 1600 and k1 > 10 ** 15


@pytest.mark.parametrize("command", ["run", "campaign"])
@pytest.mark.parametrize("argv, words", [
    (["--fault", "posit:stuck@8"], "unknown unit 'posit'"),
    (["--fault", "position:stk@8"], "unknown type 'stk'"),
    (["--fault", "position:stuck@8-7"], "end: must be a time after the start"),
    (["--fault", "position:stuck@99"], "not before the flight's end"),
    (["--envelope", "-3"], "positive distance"),
    (["--envelope", "wide"], "expected a distance in metres"),
])
def test_bad_faults_on_the_command_line_are_one_line_exit_2(command, argv, words, capsys, tmp_path):
    base = (["run", "aggressive"] if command == "run" else
            ["campaign", "aggressive", "--runs", "2", "--out", str(tmp_path / "c")])
    assert main(base + argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("quadmpc: error: ") and words in err[0], err
    assert not (tmp_path / "c").exists()   # refused before anything was started


# ---------------------------------------------------------------------------
# What a fault does: the measurement (seen by a controller that only records it)
# ---------------------------------------------------------------------------
class Recorder(Controller):
    """Holds hover speeds open loop (so the flight does not depend on what it sees) and
    records every measurement."""

    name = "recorder"
    plan_period = None

    def reset(self):
        self.meas = []

    def update(self, t, meas, reference):
        self.meas.append(meas)
        return Command(rpm=np.full(4, PAPER.hover_rpm), thrust=0.0, torque_B=np.zeros(3), R_WB_des=np.eye(3),
                       w_B_des=np.zeros(3), dw_B_des=np.zeros(3))


def _recorded(faults, noise=TABLE6, t_final=0.6, x0=None):
    """(recorder, log) of a spinning, drifting open-loop flight with ``faults``."""
    rec = Recorder()
    x0 = make_state(v=(1.0, -0.5, 0.2), w=(0.3, -0.2, 0.5), vehicle=PAPER) if x0 is None else x0
    res = simulate(PAPER, rec, AggressiveReference(), x0, SimConfig(t_final=t_final, envelope=None), noise=noise,
                   seed=3, faults=faults)
    assert res.status == "ok"
    return rec, res.log


def _channel(m, c):
    return (m.p_W, m.v_W, m.a_W, m.R_WB.ravel(), m.w_B)[c]


@pytest.mark.parametrize("c", range(len(CHANNELS)))
def test_stuck_holds_the_last_value_given_before_it(c):
    rec, _ = _recorded([f"{CHANNELS[c]}:stuck@0.2-0.4"])
    free, _ = _recorded([])
    vals = np.array([_channel(m, c) for m in rec.meas])
    ref = np.array([_channel(m, c) for m in free.meas])
    k0, k1 = 40, 80
    assert np.array_equal(vals[:k0], ref[:k0]) and np.array_equal(vals[k1:], ref[k1:])  # the noise stream is kept
    assert np.all(vals[k0:k1] == ref[k0 - 1])                                           # held bit for bit
    assert not np.allclose(ref[k0:k1], ref[k0 - 1])                                     # while the truth moved
    assert all(m.valid.all() for m in rec.meas)


@pytest.mark.parametrize("c, spec, d", [(0, "delayed@0.2-0.4", 4), (3, "delayed=0.03@0.2", 6), (4, "delayed@0.2", 4)])
def test_delayed_gives_the_value_measured_that_long_before(c, spec, d):
    rec, _ = _recorded([f"{CHANNELS[c]}:{spec}"])
    free, _ = _recorded([])
    vals = np.array([_channel(m, c) for m in rec.meas])
    ref = np.array([_channel(m, c) for m in free.meas])
    k0 = 40
    k1 = 80 if "-0.4" in spec else len(vals)
    assert np.array_equal(vals[:k0], ref[:k0]) and np.array_equal(vals[k1:], ref[k1:])
    assert np.array_equal(vals[k0:k1], ref[k0 - d:k1 - d])


@pytest.mark.parametrize("c", range(len(CHANNELS)))
def test_off_gives_no_value_and_says_so(c):
    rec, log = _recorded([f"{CHANNELS[c]}:off@0.2-0.4"])
    for k, m in enumerate(rec.meas):
        off = 40 <= k < 80
        assert m.valid[c] == (not off) and np.all(np.isnan(_channel(m, c)) == off)
        assert np.all(np.delete(m.valid, c))
        for other in set(range(5)) - {c}:
            assert np.all(np.isfinite(_channel(m, other)))
    col = ("x_meas", "vx_meas", "ax_meas", "roll_meas", "wx_meas")[c]
    assert np.all(np.isnan(log[col][40:80])) and np.all(np.isfinite(log[col][:40]))


@pytest.mark.parametrize("c", range(len(CHANNELS)))
def test_garbage_is_nan_or_wild_and_arrives_as_valid(c):
    rec, _ = _recorded([f"{CHANNELS[c]}:garbage@0.1"], t_final=1.1)
    free, _ = _recorded([], t_final=1.1)
    vals = np.array([_channel(m, c) for m in rec.meas])[20:]
    ref = np.array([_channel(m, c) for m in free.meas])[20:]
    assert all(m.valid.all() for m in rec.meas)
    nan = np.all(np.isnan(vals), axis=1)
    assert np.all(nan | np.all(np.isfinite(vals), axis=1))     # a whole channel is NaN, or none of it
    assert 60 <= nan.sum() <= 141                                # half of 201 steps, +-5 sigma (sigma 7.1)
    wild = vals[~nan]
    if c == 3:   # a random rotation: orthonormal, far from the truth
        R = wild.reshape(-1, 3, 3)
        np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
        angle = np.arccos(np.clip((np.einsum("kij,kij->k", R, ref[~nan].reshape(-1, 3, 3)) - 1) / 2, -1, 1))
        assert np.median(angle) > 1.0
    else:
        assert np.all(np.abs(wild) <= GARBAGE_SCALE[c])
        assert np.median(np.linalg.norm(wild - ref[~nan], axis=1)) > 0.3 * GARBAGE_SCALE[c]


def test_garbage_comes_from_the_flights_own_stream():
    a, _ = _recorded(["rate:garbage@0.1"])
    b, _ = _recorded(["rate:garbage@0.1"])
    assert np.array_equal(np.array([m.w_B for m in a.meas]), np.array([m.w_B for m in b.meas]), equal_nan=True)
    free, _ = _recorded([])
    # the observation errors' stream is not shifted by the garbage draws
    np.testing.assert_array_equal([m.p_W for m in a.meas], [m.p_W for m in free.meas])


# ---------------------------------------------------------------------------
# What a fault does: the plant
# ---------------------------------------------------------------------------
def test_a_motor_fault_scales_that_motors_thrust_and_drag_in_both_backends():
    rng = np.random.default_rng(1)
    x = make_state(v=(1, 2, 3), w=(0.5, -1.0, 2.0), rpm=rng.uniform(5e3, 3e4, 4), vehicle=PAPER)
    x[6:10] = rng.normal(size=4)
    x[6:10] /= np.linalg.norm(x[6:10])
    rpm_cmd = rng.uniform(5e3, 3e4, 4)
    scale = np.array([1.0, 0.8, 1.0, 0.0])
    # independent: the vehicle's own mixer with its columns scaled by hand
    D = PAPER.mixer.copy()
    D[:, 1] *= 0.8
    D[:, 3] = 0.0
    want = state_derivative(0.0, x, rpm_cmd, PAPER, mixer=D)
    u = x[13:17] ** 2
    tau = D[:3] @ u
    np.testing.assert_allclose(want[10:13], PAPER.inertia_inv @ (tau - np.cross(x[10:13], PAPER.inertia @ x[10:13])),
                               rtol=1e-12)
    for backend in ("numpy", "numba"):
        plant = Plant(PAPER, 1e-3, backend=backend)
        plant.set_motor_scale(scale)
        np.testing.assert_allclose(plant.derivative(0.0, x, rpm_cmd), want, rtol=1e-12)
        a = plant.acceleration(0.0, x)
        np.testing.assert_allclose(a, want[3:6], rtol=1e-12, atol=1e-12)
    step = [Plant(PAPER, 1e-3, backend=b) for b in ("numpy", "numba")]
    for p in step:
        p.set_motor_scale(scale)
    np.testing.assert_allclose(step[0].advance(0.0, x, rpm_cmd, 5), step[1].advance(0.0, x, rpm_cmd, 5), rtol=1e-11)


def test_a_motor_fault_acts_on_the_flight_from_its_step_on():
    """Open loop at hover, motor 1 (on +x) at 0.8 from 0.2 s: the pitch acceleration the log's
    rates show is the missing 20 % of motor 1's pitch torque over J_yy, from that step on."""
    x0 = make_state(p=AggressiveReference().positions([0.0])[0], vehicle=PAPER)
    rec, log = _recorded(["motor1:weak@0.2"], noise=NO_NOISE, x0=x0, t_final=0.4)
    w = log[["wx", "wy", "wz"]]
    dw = np.diff(w, axis=0) / DT
    u1 = PAPER.hover_rpm ** 2
    expect = -0.2 * PAPER.mixer[1, 0] * u1 / PAPER.inertia[1, 1]       # rad/s^2 about y
    assert np.all(np.abs(dw[:40]) < 1e-9)                             # hover: nothing before 0.2 s
    np.testing.assert_allclose(dw[40:45, 1], expect, rtol=2e-2)      # speeds held: the first steps
    assert abs(expect) > 40


# ---------------------------------------------------------------------------
# Both loops alike, whatever the fault
# ---------------------------------------------------------------------------
LOOP_FAULTS = ([f"{c}:{k}@0.6-0.9" for c in CHANNELS for k in ("stuck", "garbage", "delayed", "off")]
               + ["motor1:weak@0.6", "motor3:off@0.6"])


@pytest.mark.parametrize("spec", LOOP_FAULTS)
def test_faults_act_the_same_in_both_loops(spec):
    """``proposed`` (and ``proposed-dob`` for the acceleration, which only it uses) with Table 6's
    errors: the same log within the loops' round-off and the same status."""
    name = "proposed-dob" if spec.startswith("acceleration") else "proposed"
    ref = LemniscateReference()

    def run(fast):
        ctrl = make_controller(name, PAPER, compiled=fast)
        return simulate(PAPER, ctrl, ref, start_state(PAPER, ref), SimConfig(t_final=1.2, fast_loop=fast),
                        noise=TABLE6, seed=5, faults=[spec])

    fast, slow = _both(run)
    assert fast.status == slow.status
    _assert_same_log(fast, slow)


def test_a_fault_stop_is_the_same_string_in_both_loops_and_from_pid_ff():
    ref = LemniscateReference()
    for name, spec in (("proposed", "position:off@0.3"), ("pid-ff", "velocity:stuck@0.3"),
                       ("proposed", "motor2:off@0.3")):
        def run(fast):
            ctrl = make_controller(name, PAPER, compiled=fast)
            return simulate(PAPER, ctrl, ref, start_state(PAPER, ref), SimConfig(t_final=2.6, fast_loop=fast),
                            noise=TABLE6, seed=5, faults=[spec])
        fast, slow = _both(run)
        assert fast.status == slow.status and fast.status.startswith(("sensor fault: ", "motor fault: ")), fast.status
        _assert_same_log(fast, slow)


# ---------------------------------------------------------------------------
# What each controller does about each kind of fault
# ---------------------------------------------------------------------------
T_FAULT = 1.5
"""s: when the faults of the response tests start (past the lemniscate's first transient)."""
T_BRIEF = 0.4
"""s: a brief fault, shorter than any prediction limit."""


def _response_flight(name, faults, t_final):
    sc = SCENARIOS["lemniscate"]
    from dataclasses import replace
    sc = replace(sc, noise=TABLE6, t_final=t_final)
    return run_scenario(sc, name, seed=1, faults=faults)


_BASE = {}


def _base_flight(name, t_final):
    """The fault-free flight (kept: every case of a controller compares with it)."""
    key = (name, t_final)
    if key not in _BASE:
        _BASE[key] = _response_flight(name, [], t_final)
    return _BASE[key]


def _error_after(r, t0, t1=math.inf):
    """The largest position error of ``r`` over [t0, t1], m."""
    e = np.linalg.norm(r.log.position() - r.log.reference_position(), axis=1)
    return float(np.max(e[(r.log.t >= t0) & (r.log.t <= t1)]))


def test_every_controller_declares_a_response_to_every_fault():
    for name in CONTROLLER_NAMES:
        table = make_controller(name, PAPER).fault_responses
        assert set(table) == set(FAULT_KINDS), name
        for kind, resp in table.items():
            assert isinstance(resp, FaultResponse) and resp.action in ("predict", "degrade", "stop"), (name, kind)
            assert resp.note and resp.stop_after > 0


RESPONSE_CASES = [(n, u, k) for n in CONTROLLER_NAMES for u, k in FAULT_KINDS]


@pytest.mark.parametrize("name, unit, kind", RESPONSE_CASES)
def test_each_controller_does_what_it_declares(name, unit, kind):
    """Lemniscate (Eq. 46) with Table 6's errors; the fault from 1.5 s:

    * ``predict``: a brief fault (0.4 s) leaves the flight ok and the tracking error within
      0.1 m of the fault-free flight's; the fault lasting to the end stops the flight with
      ``sensor fault: UNIT TYPE since 1.5 s`` after ``stop_after`` s of prediction (or, never
      stopping, leaves it ok and within the same 0.1 m);
    * ``degrade``: the brief fault leaves the flight ok; the lasting one never stops it;
    * ``stop``: the lasting fault stops it with ``motor fault: ...`` within ``stop_after`` s.
    """
    resp = make_controller(name, PAPER).fault_responses[(unit, kind)]
    target = "motor1" if unit == "motor" else unit
    t_final = T_FAULT + (min(resp.stop_after, 2.0) + 0.5)
    base = _base_flight(name, t_final)
    assert base.status == "ok", base.status
    lasting = _response_flight(name, [f"{target}:{kind}@{T_FAULT:g}"], t_final)
    if resp.action in ("predict", "degrade"):
        brief = _response_flight(name, [f"{target}:{kind}@{T_FAULT:g}-{T_FAULT + T_BRIEF:g}"],
                                 T_FAULT + T_BRIEF + 0.5)
        assert brief.status == "ok", brief.status
    if resp.action == "predict":
        assert _error_after(brief, T_FAULT) <= _error_after(base, T_FAULT, brief.log.t[-1]) + 0.1
        if math.isfinite(resp.stop_after):
            assert lasting.status == f"sensor fault: {unit} {kind} since {T_FAULT:.1f} s", lasting.status
            assert lasting.log.t[-1] == pytest.approx(T_FAULT + resp.stop_after - DT, abs=1e-9)
        else:
            assert lasting.status == "ok", lasting.status
            assert _error_after(lasting, T_FAULT) <= _error_after(base, T_FAULT) + 0.1   # the same window
    elif resp.action == "degrade":
        assert status_kind(lasting.status) not in ("controller stopped",) and not lasting.status.startswith(
            ("sensor fault", "motor fault")), lasting.status
    else:
        m = lasting.status.startswith(f"motor fault: {target} {kind} since ")
        assert m, lasting.status
        since = float(lasting.status.rsplit("since ", 1)[1].split(" s")[0])
        assert T_FAULT <= since and lasting.log.t[-1] <= T_FAULT + resp.stop_after


# ---------------------------------------------------------------------------
# Flying through faults: the 12-20 s MSE of Eq. (45)
# ---------------------------------------------------------------------------
THROUGH_FAULTS = ("motor1:weak@8", "rate:delayed@8", "position:stuck@14-14.5", "attitude:garbage@14-14.5",
                  "velocity:off@14-14.5")
"""A weak motor and a 20 ms rate delay from 8 s (so 12-20 s is their steady state), and 0.5 s
of a stuck position, garbage attitude and no velocity inside the 12-20 s window."""
FAULT_TOLERANT = ("proposed-dob", "robust")
"""Controllers required to keep Eq. (45)'s 12-20 s MSE <= 1e-2 m^2 per axis through each of
THROUGH_FAULTS (docs/design/guard-and-faults.md "Flying through faults: Eq. (45)'s 12-20 s MSE": measured for every registered controller)."""


@pytest.mark.parametrize("name, spec", [(n, f) for n in FAULT_TOLERANT for f in THROUGH_FAULTS])
def test_fault_tolerant_controllers_keep_the_late_mse_through_each_fault(name, spec):
    r = run_scenario("aggressive", name, faults=[spec], windows=((12.0, 20.0),))
    assert r.status == "ok", r.status
    assert np.all(r.mse["12-20"] <= 1e-2), r.mse["12-20"]
