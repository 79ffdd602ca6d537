"""Every loop ends a flight for the same reason: the Python loop, the compiled loop and the
gymnasium environment give the same status for the same state, in the documented order
(non-finite, lost, position, speed, rate; quadmpc.sim.check), also for states that break
several limits at once.

The order is checked against a reference written here from the documentation, not from the
code: a list of predicates tried in turn.
"""
import importlib.util

import numpy as np
import pytest

from quadmpc.control.registry import make_controller
from quadmpc.plant import P, V, W, make_state
from quadmpc.scenarios import SCENARIOS
from quadmpc.sim import SimConfig, check_state, simulate
from quadmpc.vehicle import PAPER

HAVE_GYM = importlib.util.find_spec("gymnasium") is not None   # any other import problem is a failure

CFG = SimConfig(t_final=0.05)
REFERENCE = SCENARIOS["aggressive"].make_reference()
P0 = np.asarray(REFERENCE.positions([0.0]), dtype=float)[0]


def _state(dp=(0.0, 0.0, 0.0), v=(0.0, 0.0, 0.0), w=(0.0, 0.0, 0.0)):
    x = make_state(p=P0 + np.asarray(dp, dtype=float), vehicle=PAPER)
    x[V], x[W] = v, w
    return x


# (name, state): each breaks the limits its name lists (SimConfig's: envelope 10 m, position
# 1000 m per axis, speed 100 m/s, rate 200 rad/s)
STATES = [
    ("far-fast-spinning", _state(dp=(2000.0, 0.0, 0.0), v=(150.0, 0.0, 0.0), w=(300.0, 0.0, 0.0))),
    ("far", _state(dp=(0.0, -1500.0, 0.0))),
    ("off-fast", _state(dp=(8.0, 8.0, 0.0), v=(0.0, 0.0, -150.0))),
    ("off-spinning", _state(dp=(0.0, 0.0, 12.0), w=(0.0, 250.0, 0.0))),
    ("fast-spinning", _state(dp=(3.0, 0.0, 0.0), v=(90.0, 90.0, 0.0), w=(0.0, 0.0, 300.0))),
    ("spinning", _state(w=(150.0, 150.0, 0.0))),
]


def _documented_reason(x, p_ref, cfg):
    """The first documented limit ``x`` breaks (a prefix of its status), or None."""
    rules = [
        (lambda: not np.isfinite(x).all(), "non-finite state"),
        (lambda: cfg.envelope is not None and np.linalg.norm(x[P] - p_ref) > cfg.envelope, "lost at"),
        (lambda: np.abs(x[P]).max() > cfg.max_position, "diverged at t=0.000 s: position beyond"),
        (lambda: np.linalg.norm(x[V]) > cfg.max_speed, "diverged at t=0.000 s: speed"),
        (lambda: np.linalg.norm(x[W]) > cfg.max_rate, "diverged at t=0.000 s: body rate"),
    ]
    return next((prefix for broken, prefix in rules if broken()), None)


def test_the_states_break_several_limits_so_the_order_decides():
    broken = {name: sum([np.linalg.norm(x[P] - P0) > CFG.envelope, np.abs(x[P]).max() > CFG.max_position,
                         np.linalg.norm(x[V]) > CFG.max_speed, np.linalg.norm(x[W]) > CFG.max_rate])
              for name, x in STATES}
    assert broken == {"far-fast-spinning": 4, "far": 2, "off-fast": 2, "off-spinning": 2, "fast-spinning": 2,
                      "spinning": 1}


@pytest.mark.parametrize("name, x", STATES, ids=[s[0] for s in STATES])
def test_the_state_check_follows_the_documented_order(name, x):
    reason = check_state(0.0, x, CFG, P0)
    assert reason is not None and reason.startswith(_documented_reason(x, P0, CFG))
    assert check_state(0.0, x, CFG, None) == check_state(0.0, x, CFG, np.full(3, np.nan))   # no reference: no envelope
    assert (check_state(0.0, x, CFG, None) or "").startswith(_documented_reason(x, P0, SimConfig(envelope=None))
                                                              or "")


@pytest.mark.parametrize("name, x", STATES, ids=[s[0] for s in STATES])
def test_both_flight_loops_stop_with_the_state_checks_status(name, x):
    expected = check_state(0.0, x, CFG, P0)
    for fast in (True, False):
        cfg = SimConfig(t_final=CFG.t_final, fast_loop=fast)
        r = simulate(PAPER, make_controller("pid-ff", PAPER), REFERENCE, x0=x, config=cfg)
        assert (fast, r.status, len(r.log)) == (fast, expected, 0)


@pytest.mark.skipif(not HAVE_GYM, reason="gymnasium is not installed: pip install 'quadmpc[gym]'")
@pytest.mark.parametrize("name, x", STATES, ids=[s[0] for s in STATES])
def test_the_environment_refuses_the_state_with_the_loops_status(name, x):
    import gymnasium

    import quadmpc.gym as qg
    env = gymnasium.make(qg.ENV_IDS[0], options={"scenario": "aggressive"}).unwrapped
    assert np.allclose(env.reference.positions([0.0])[0], P0)
    with pytest.raises(ValueError) as e:
        env.reset(options={"x0": x})
    assert f"initial state cannot be flown ({check_state(0.0, x, CFG, P0)})" in str(e.value)


@pytest.mark.skipif(not HAVE_GYM, reason="gymnasium is not installed: pip install 'quadmpc[gym]'")
def test_an_episode_that_breaks_several_limits_ends_as_a_flight_would():
    import gymnasium

    import quadmpc.gym as qg
    env = gymnasium.make(qg.ENV_IDS[0], options={"scenario": "aggressive"}).unwrapped
    env.reset(seed=0)
    hover = env.normalize_action(np.full(4, PAPER.hover_rpm))
    env.set_state(_state(dp=(1500.0, 0.0, 0.0), v=(0.0, 120.0, 0.0)))     # lost, beyond 1000 m and too fast
    _, _, terminated, _, info = env.step(hover)
    reason = check_state(info["t"], info["state"], CFG, info["p_ref"])
    assert terminated and reason.startswith("lost at t=0.005 s") and info["termination_reason"] == reason
