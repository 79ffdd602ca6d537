"""``quadmpc bench``: how fast the controller and the closed loop are, against a reference.

Everything runs in one process, on the paper's vehicle and the ``aggressive`` scenario
(Eq. 45), after a warm-up flight (numba compilation is timed separately):

1. the MPC step (three axes, vectors built, plan made): median and p99 over the 400
   steps of the 20 s flight. The flight is deterministic, so it is flown ``REPEATS`` times
   and each step's time is its fastest repeat: a time slice the OS gives another process
   (2 cores, shared) lands on a random step and would otherwise set the p99;
2. one attitude-rate step of the controller (plan evaluation, flatness, attitude law,
   allocation, motor-lag handling), median: ours is the compiled step as the compiled loop
   calls it (through its function pointer, in a compiled loop of calls);
   ``controller_update_us`` is the Python-facing ``update`` (reference sampling and the
   ``Command`` included), timed call by call; the MPC step's unconstrained-gain floor (the
   precomputed gain U* = K_ref Gamma + K_x x + K_u u(k-1) for the three axes, no QP, no
   checks), so the MPC's distance from its floor is a ratio measured in one run;
3. the closed loop's real-time factor (simulated s per wall-clock s) at the 1 ms step;
4. the same for the reference implementation, the paper's setup: OSQP at its default
   settings on the QP of Eq. (21), built afresh and solved cold at every step
   (``solver="osqp-fresh"``, no shortcut), with the plant and the controller in plain
   numpy; ratios reference / ours;
5. MPC step time against the horizon N (plan-only runs) and wall time against flight length;
6. every registered controller (:data:`~quadmpc.control.registry.CONTROLLER_NAMES`) on the
   same flight in the compiled loop: real-time factor and compiled step time;
7. the compute per plan of ``robust`` and of the NMPC peers (Python loop, when CasADi is
   installed) on the same flight, and each peer's ratio to ``robust``'s (:func:`_planners`);
   then RotorPy's ``SE3Control`` in its own simulator at 1 ms, when RotorPy is installed;
8. the campaign engine's efficiency: the time of one campaign flight (:func:`~quadmpc.campaign.fly`,
   warmed up, on one worker of a local cluster of ``CAMPAIGN_WORKERS`` workers) and a short
   campaign of the same flights on that cluster, in the same run: throughput / (workers /
   single-flight time); and the machine's own scaling: the same flights on every worker at once,
   without the engine (how much slower a flight is when all the cores fly), with the engine's
   efficiency against that;
   also the engine's own rate with flights that fly nothing (:func:`~quadmpc.campaign.flight.null_flight`);
9. the cost of the air: the compiled loop on the Hummingbird (RotorPy's coefficients) with its
   aerodynamics on against the same vehicle's rigid body (``--aero off``), per controller of
   :data:`AERO_CONTROLLERS`, in still air and in Dryden turbulence (the filter's work included),
   flights interleaved, each side its fastest of ``REPEATS``: the ratio on / off
   (``quadmpc bench --aero`` runs only this part).

Speed claims live here, never in unit tests.
"""
from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from numba import njit, types, typeof

from ._nbvec import NB
from .control.controllers import MPCController
from .control.mpc import LinearMPC, MPCSettings, simulate_plan_only
from .control.registry import CONTROLLER_NAMES, controller_spec, make_controller
from .interfaces import ReferenceRow, command_buffers, measurement_buffers
from .scenarios import SCENARIOS, _initial_state
from .sim import SimConfig, simulate
from .sim.log import LOG_COLUMNS
from .vehicle import PAPER

__all__ = ["run_bench", "format_bench", "run_campaign_bench", "campaign_efficiency", "engine_rate", "aero_cost",
           "run_aero_bench", "AERO_CONTROLLERS"]

REFERENCE_MPC = MPCSettings(solver="osqp-fresh", shortcut=False)
"""The paper's setup: OSQP defaults, the QP built and solved cold at every step."""


class _TimedController:
    """Delegates to a controller and times each ``update`` call."""

    def __init__(self, inner):
        self.inner, self.name, self.update_times = inner, inner.name, []
        self.dt, self.plan_period = inner.dt, inner.plan_period   # the loop reads the rates

    def reset(self):
        self.inner.reset()
        self.update_times = []

    def plan(self, t, meas, reference):
        self.inner.plan(t, meas, reference)

    def update(self, t, meas, reference):
        t0 = time.perf_counter()
        cmd = self.inner.update(t, meas, reference)
        self.update_times.append(time.perf_counter() - t0)
        return cmd


def _flight(settings, compiled, plant_backend, t_final, fast_loop=True, timed=False, compiled_plan=True):
    """One ``aggressive`` flight; returns (wall s, MPC solve times s, update times s). A compiled
    plan's solve times are the log's (``solve_ms`` at each plan's step); the Python plan's are
    recorded around ``LinearMPC.solve``."""
    sc = SCENARIOS["aggressive"]
    ref = sc.make_reference()
    ctrl = MPCController(PAPER, settings, compiled=compiled, compiled_plan=compiled_plan)
    solves = []
    solve = ctrl.mpc.solve

    def recording(*args, **kwargs):
        plan = solve(*args, **kwargs)
        solves.append(plan.solve_time)
        return plan

    ctrl.mpc.solve = recording
    runner = _TimedController(ctrl) if timed else ctrl
    cfg = _config(t_final, plant_backend, fast_loop)
    t0 = time.perf_counter()
    res = simulate(PAPER, runner, ref, _initial_state(sc, PAPER, ref), cfg)
    wall = time.perf_counter() - t0
    if not res.ok:
        raise RuntimeError(f"benchmark flight failed: {res.status}")
    if not solves:    # the plans were compiled: their times are in the log, one per plan
        every = int(round(ctrl.plan_period / cfg.dt_attitude))
        solves = list(1e-3 * res.log.data[::every, LOG_COLUMNS.index("solve_ms")])
    return wall, np.array(solves), np.array(getattr(runner, "update_times", []))


def _config(t_final, plant_backend, fast_loop):
    return SimConfig(t_final=t_final, plant_backend=plant_backend, fast_loop=fast_loop)


@njit(**NB)
def _repeat_kernel(kernel, n, t0, dt, mb, ref, consts, state, out):
    """Calls ``kernel`` n times (every 10th call back at t0) through its function pointer, as
    the compiled loop does."""
    for i in range(n):
        kernel(t0 + dt * (i % 10), mb, ref, consts, state, out)


def _copy_state(state):
    """A deep copy of a (nested) named tuple of arrays."""
    if isinstance(state, tuple) and hasattr(state, "_fields"):
        return type(state)(*(_copy_state(v) for v in state))
    return np.array(state, copy=True) if isinstance(state, np.ndarray) else state


def _kernel_step_times(name="proposed", n_calls=2000, blocks=20):
    """The controller's compiled attitude-rate step as the compiled loop calls it (through
    its function pointer), s per call, on a real mid-flight state of Eq. (45)."""
    from .sim.compiled import _KernelPointer
    sc = SCENARIOS["aggressive"]
    ref = sc.make_reference()
    ctrl = make_controller(name, PAPER)
    simulate(PAPER, ctrl, ref, _initial_state(sc, PAPER, ref), _config(1.3, "numba", True))
    step = ctrl.compiled_step()
    state = _copy_state(step.state)
    mb, out = measurement_buffers(), command_buffers()
    mb.R_WB[:, :] = np.eye(3)
    s = ref.sample(1.3)
    row = ReferenceRow(np.stack([s.p, s.v, s.a, s.j, s.s]), np.array([s.yaw, s.yaw_rate, s.yaw_acc]),
                       np.array([s.yaw, s.yaw_rate, s.yaw_acc]))
    args = (mb, row, step.consts, state, out)
    ksig = types.int64(types.float64, typeof(mb), typeof(row), typeof(step.consts), typeof(state), typeof(out))
    pointer = _KernelPointer(step.kernel, ksig)
    sig = types.void(types.FunctionType(ksig), types.int64, types.float64, types.float64,
                     *(typeof(a) for a in args))
    _repeat_kernel.compile(sig)
    run = _repeat_kernel.overloads[sig.args].entry_point
    run(pointer, 100, 1.3, ctrl.dt, *args)   # warm-up
    per_call = []
    for _ in range(blocks):
        t0 = time.perf_counter()
        run(pointer, n_calls, 1.3, ctrl.dt, *args)
        per_call.append((time.perf_counter() - t0) / n_calls)
    return np.array(per_call)


def _gain_floor_times(n=2000):
    """The MPC step's unconstrained-gain floor: U* = K_ref Gamma + K_x x + K_u u(k-1) for the
    three axes (the precomputed gains of the shortcut), no QP, no bound checks; s per step."""
    mpc = LinearMPC(PAPER, MPCSettings())
    rng = np.random.default_rng(0)
    gamma = rng.normal(size=(MPCSettings().N, 3))
    x = rng.normal(size=(3, 4))
    u_prev = rng.normal(size=3)
    K_ref, K_x, K_u = mpc._K_ref, mpc._K_x, mpc._K_u
    out = []
    for _ in range(n + 50):
        t0 = time.perf_counter()
        U = K_ref @ gamma + K_x @ x.T + np.outer(K_u, u_prev)
        out.append(time.perf_counter() - t0)
    assert U.shape == (MPCSettings().N, 3)
    return np.array(out[50:])


def _controllers(t_final):
    """Every registered controller on the benchmark flight, in the compiled loop."""
    sc = SCENARIOS["aggressive"]
    ref = sc.make_reference()
    out = {}
    for name in CONTROLLER_NAMES:
        if not controller_spec(name).compiled:   # Python controllers: _planners
            continue
        ctrl = make_controller(name, PAPER)
        simulate(PAPER, ctrl, ref, _initial_state(sc, PAPER, ref), _config(0.5, "numba", True))  # warm-up
        walls, status = [], "ok"
        for _ in range(REPEATS):
            res = simulate(PAPER, ctrl, ref, _initial_state(sc, PAPER, ref), _config(t_final, "numba", True))
            walls.append(res.wall_time)
            status = res.status
        step = _kernel_step_times(name, n_calls=1000, blocks=10)
        out[name] = {"realtime_factor": t_final / min(walls), "update_us": {"median": 1e6 * float(np.median(step))},
                     "status": status}
    return out


def _planners(t_final, names=("robust", "nmpc", "nmpc-offset")):
    """Compute per plan (wall time of ``plan``: the log's ``solve_ms``, one sample per plan) of
    ``names`` on the benchmark flight, in one process, and each against the first's: the
    compute-per-plan ratio of the peers to ``robust`` (NMPC peers skipped without CasADi)."""
    import importlib.util
    sc = SCENARIOS["aggressive"]
    ref = sc.make_reference()
    out = {}
    for name in names:
        if name.startswith("nmpc") and importlib.util.find_spec("casadi") is None:
            continue
        ctrl = make_controller(name, PAPER)
        simulate(PAPER, ctrl, ref, _initial_state(sc, PAPER, ref), _config(0.5, "numba", True))  # warm-up
        res = simulate(PAPER, ctrl, ref, _initial_state(sc, PAPER, ref), _config(t_final, "numba", True))
        n_plan = int(round(ctrl.plan_period / ctrl.dt))
        ms = res.log["solve_ms"][::n_plan]
        ms = ms[np.isfinite(ms)]
        out[name] = {"plan_ms": {"median": float(np.median(ms)), "p99": float(np.percentile(ms, 99))},
                     "plan_period_ms": 1e3 * ctrl.plan_period, "failures": int(res.log["mpc_failures"][-1]),
                     "status": res.status}
    if out:
        base = out[names[0]]["plan_ms"]["median"]
        for v in out.values():
            v["over_first"] = v["plan_ms"]["median"] / base
    return out


REPEATS = 3
"""Repeats of the benchmark flight; each MPC step's time is its fastest repeat."""

CAMPAIGN_WORKERS = 2
CAMPAIGNS = (("proposed", "aggressive"), ("proposed-dob", "aggressive-disturbed"))
"""(controller, scenario) of the efficiency measurement: the paper's flight and the disturbed one."""


def _load():
    try:
        import os
        return os.getloadavg()[0]
    except (AttributeError, OSError):  # pragma: no cover
        return None


def _time_flights(scenario, controller, seeds):
    """Mean wall time (s) and CPU time (s) of :func:`~quadmpc.campaign.fly` over ``seeds``,
    after one warm-up flight; run on a campaign worker (its environment: one BLAS thread)."""
    from .campaign import fly
    fly(scenario, controller, 10 ** 6)             # warm-up: imports, compiled code
    w0, c0 = time.perf_counter(), time.process_time()
    for seed in seeds:
        fly(scenario, controller, seed)
    n = max(len(seeds), 1)
    return (time.perf_counter() - w0) / n, (time.process_time() - c0) / n


def _flight_seconds(store_path):
    """The sum of the stored flights' own wall times (s, ``wall_s``: inside :func:`fly`)."""
    import sqlite3
    db = sqlite3.connect(store_path)
    try:
        return float(db.execute("SELECT COALESCE(SUM(wall_s), 0) FROM flights").fetchone()[0])
    finally:
        db.close()


def campaign_efficiency(controller="proposed", scenario="aggressive", workers=CAMPAIGN_WORKERS, flights=600,
                        single=20):
    """The campaign engine against the flights it runs, measured in one run on one cluster.

    A local cluster of ``workers`` processes is started; ``single`` flights of
    :func:`~quadmpc.campaign.fly` on one of its workers, alone (after one warm-up), give the
    single-flight time t1 (mean wall time, s); then a campaign of ``flights`` flights of the same
    kind on the same cluster (after its warm-up) gives the throughput (flights/min). The ideal is
    workers * 60 / t1 and the efficiency their ratio. ``busy_share`` is the share of the workers'
    time spent inside the flights (the rows' ``wall_s`` summed over workers x compute time): the
    engine's efficiency whatever the flights' speed, which on a loaded machine differs between
    one worker alone and two busy ones. The single flights run in a worker, not in
    this process, so that both figures have the workers' environment (Dask starts its workers
    with one BLAS thread; this process may have more, which changes a flight's time). The
    flights are 20 s ones as the campaign flies them (``scenario``'s duration).
    """
    import logging
    import tempfile

    import dask
    from dask.distributed import Client, LocalCluster

    from .campaign import run_campaign
    load0 = _load()
    with dask.config.set({"distributed.scheduler.worker-saturation": 1.0}):
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                               silence_logs=logging.ERROR)
    try:
        with Client(cluster, set_as_default=False) as client:
            everyone = sorted(client.scheduler_info()["workers"])
            t1, cpu1 = client.submit(_time_flights, scenario, controller, list(range(single)), workers=everyone[:1],
                                     pure=False).result()
            together = [client.submit(_time_flights, scenario, controller, list(range(single)), workers=[w],
                                      pure=False) for w in everyone]
            t_all = float(np.mean([f.result()[0] for f in together]))
            with tempfile.TemporaryDirectory() as out:
                res = run_campaign(scenario, flights, (controller,), scheduler=cluster.scheduler_address, out=out,
                                   plots=False, quiet=True)
                in_flights = _flight_seconds(res.store)
    finally:
        cluster.close()
    ideal = workers * 60.0 / t1
    tp = res.throughput_flights_per_min
    machine = len(everyone) * 60.0 / t_all
    return {"controller": controller, "scenario": scenario, "workers": res.workers, "flights": res.computed,
            "single_flight_s": t1, "single_flight_cpu_s": cpu1, "ideal_flights_per_min": ideal,
            "throughput_flights_per_min": tp, "efficiency": tp / ideal if tp else None,
            "parallel_flight_s": t_all, "machine_scaling": t1 / t_all,
            "efficiency_vs_machine": tp / machine if tp else None,
            "busy_share": in_flights / (res.workers * res.compute_s) if res.compute_s > 0 and res.workers else None,
            "warmup_s": res.warmup_s,
            "success_rate": res.summary[controller]["success_rate"], "load_average": [load0, _load()]}


def engine_rate(workers=CAMPAIGN_WORKERS, flights=20000):
    """The engine's own rate (flights/min) with flights that fly nothing
    (:func:`~quadmpc.campaign.flight.null_flight`): its ceiling, whatever the flights cost."""
    import tempfile

    from .campaign import run_campaign
    from .campaign.flight import null_flight
    with tempfile.TemporaryDirectory() as out:
        res = run_campaign("aggressive", flights, ("proposed",), workers=workers, out=out, plots=False, quiet=True,
                           flight=null_flight)
    return {"workers": res.workers, "flights": res.computed,
            "throughput_flights_per_min": res.throughput_flights_per_min}


def _side(settings, compiled, plant_backend, t_final):
    runs, py = [], []
    for _ in range(REPEATS):   # compiled: the same flight with the plan called back in Python, interleaved
        runs.append(_flight(settings, compiled, plant_backend, t_final))
        if compiled:
            py.append(_flight(settings, compiled, plant_backend, t_final, compiled_plan=False)[0])
    wall = min(r[0] for r in runs)
    solves = np.min(np.stack([r[1] for r in runs]), axis=0)
    _, _, updates = _flight(settings, compiled, plant_backend, min(t_final, 5.0), fast_loop=False, timed=True)
    step = _kernel_step_times() if compiled else updates
    floor = _gain_floor_times() if compiled else None
    extra = {} if floor is None else {
        "mpc_gain_floor_us": {"median": 1e6 * float(np.median(floor))},
        "mpc_step_over_gain_floor": float(np.median(solves) / np.median(floor))}
    if compiled:   # the compiled plan's gain, best against best
        extra["realtime_factor_python_plan"] = t_final / min(py)
        extra["compiled_plan_speedup"] = min(py) / wall
    return {**extra,
            "mpc_step_ms": {"median": 1e3 * float(np.median(solves)), "p99": 1e3 * float(np.percentile(solves, 99))},
            "attitude_step_us": {"median": 1e6 * float(np.median(step))},
            "controller_update_us": {"median": 1e6 * float(np.median(updates))},
            "realtime_factor": t_final / wall}


def _horizon_scaling(Ns, t_final):
    ref = SCENARIOS["aggressive"].make_reference()
    out = {}
    for N in Ns:
        mpc = LinearMPC(PAPER, replace(MPCSettings(), N=N))
        times = []
        solve = mpc.solve

        def recording(*args, _solve=solve, _times=times, **kwargs):
            plan = _solve(*args, **kwargs)
            _times.append(plan.solve_time)
            return plan

        mpc.solve = recording
        simulate_plan_only(mpc, ref, t_final, p0=np.zeros(3))
        out[str(N)] = 1e3 * float(np.median(times))
    return out


def _rotorpy_realtime_factor(t_final):
    try:
        from rotorpy.controllers.quadrotor_control import SE3Control
        from rotorpy.environments import Environment
        from rotorpy.trajectories.circular_traj import ThreeDCircularTraj
        from rotorpy.vehicles.crazyflie_params import quad_params
        from rotorpy.vehicles.multirotor import Multirotor
    except ImportError:
        return None
    traj = ThreeDCircularTraj(center=np.zeros(3), radius=np.array([1.0, 1.0, 0.0]), freq=np.array([0.2, 0.2, 0.0]))
    x0 = {"x": traj.update(0.0)["x"], "v": np.zeros(3), "q": np.array([0.0, 0.0, 0.0, 1.0]), "w": np.zeros(3),
          "wind": np.zeros(3), "rotor_speeds": np.full(4, 1788.53)}
    env = Environment(vehicle=Multirotor(quad_params, initial_state=x0), controller=SE3Control(quad_params),
                      trajectory=traj, sim_rate=1000)
    t0 = time.perf_counter()
    env.run(t_final=t_final, terminate=False, plot=False, animate_bool=False, verbose=False)
    return t_final / (time.perf_counter() - t0)


AERO_CONTROLLERS = ("robust", "proposed", "proposed-dob", "pid-ff")
"""The controllers of the air's cost (item 9)."""
AERO_WIND = "dryden:3,0,0,6.096,3"
"""Dryden turbulence of the air's cost: 3 m/s mean wind at 20 ft (MIL-F-8785C low altitude)."""


def aero_cost(t_final=20.0, controllers=AERO_CONTROLLERS, repeats=2 * REPEATS, scenario="aggressive"):
    """Item 9: per controller, the wall time (s) of a ``t_final`` s compiled flight of the
    Hummingbird on ``scenario`` with its aerodynamics off, on in still air and on in Dryden
    turbulence (:data:`AERO_WIND`), each the fastest of ``repeats`` interleaved flights, and the
    ratios on / off."""
    from .vehicle import AERO_FIELDS, HUMMINGBIRD
    from .wind import wind_from_spec
    sc = SCENARIOS[scenario]
    ref = sc.make_reference()
    rigid = HUMMINGBIRD.with_(**{f: 0.0 for f in AERO_FIELDS})
    out = {}
    for name in controllers:
        sides = {"off": (rigid, None), "on": (HUMMINGBIRD, None), "dryden": (HUMMINGBIRD, AERO_WIND)}
        walls = {k: [] for k in sides}
        status = {}
        for k, (v, w) in sides.items():   # warm-up: compiles each side's kernels
            simulate(v, make_controller(name, HUMMINGBIRD), ref, _initial_state(sc, v, ref), _config(0.5, "numba", True),
                     wind=None if w is None else wind_from_spec(w))
        ctrls = {k: make_controller(name, HUMMINGBIRD) for k in sides}
        for _ in range(repeats):
            for k, (v, w) in sides.items():
                res = simulate(v, ctrls[k], ref, _initial_state(sc, v, ref), _config(t_final, "numba", True),
                               wind=None if w is None else wind_from_spec(w))
                walls[k].append(res.wall_time)
                status[k] = res.status
        best = {k: min(x) for k, x in walls.items()}
        out[name] = {"wall_s": best, "status": status, "ratio_on": best["on"] / best["off"],
                     "ratio_dryden": best["dryden"] / best["off"]}
    return {"scenario": scenario, "vehicle": "hummingbird", "t_final": t_final, "wind": AERO_WIND,
            "controllers": out}


def _aero_lines(a):
    if not a:
        return []
    return [f"the air's cost (compiled loop, {a['vehicle']} on {a['scenario']}, {a['t_final']:g} s; on / off): "
            + "; ".join(f"{n} {c['ratio_on']:.2f}x still, {c['ratio_dryden']:.2f}x Dryden "
                        f"({1e3 * c['wall_s']['off']:.0f} ms off)" for n, c in a["controllers"].items())]


def run_aero_bench(quick=False, progress=None):
    """Only item 9 of the benchmark (``quadmpc bench --aero``)."""
    say = progress or (lambda s: None)
    say("the air's cost: aerodynamics on and off, every controller of the pair ...")
    return {"aero": aero_cost(5.0 if quick else 20.0), "quick": bool(quick)}


def run_campaign_bench(quick=False, progress=None):
    """Only item 8 of the benchmark (``quadmpc bench --campaign``): the same keys."""
    say = progress or (lambda s: None)
    engine = []
    for c, sc in CAMPAIGNS:
        say(f"campaign engine: {c} on {sc}, one flight in this process and a {CAMPAIGN_WORKERS}-worker campaign ...")
        engine.append(campaign_efficiency(c, sc, flights=100 if quick else 600, single=5 if quick else 20))
    say("campaign engine with flights that fly nothing ...")
    return {"campaigns": engine, "campaign_engine_null": engine_rate(flights=2000 if quick else 20000),
            "quick": bool(quick)}


def run_gym_bench(quick=False, progress=None):
    """Only the gymnasium part of the benchmark (``quadmpc bench --gym``): the single environment's
    breakdown and the vector environment's (:func:`quadmpc.gym.bench.vector_steps_per_second`)."""
    say = progress or (lambda s: None)
    say("gymnasium environment (if installed) ...")
    gym_env = _gym_env_bench(quick)
    vector = None
    if gym_env is not None:
        say("vector environment at 1, 64 and 1024 envs, the batched expert, crazyflow (if installed) ...")
        from .gym.bench import vector_steps_per_second
        vector = vector_steps_per_second(quick)
    return {"gym_env": gym_env, "gym_vector": vector, "quick": bool(quick)}


def run_bench(quick=False, progress=None, campaigns=True):
    """Run the benchmark; returns the JSON-ready dict of ``quadmpc bench --json``."""
    say = progress or (lambda s: None)
    t_final = 5.0 if quick else 20.0
    say("warm-up (compiles the kernels) ...")
    t0 = time.perf_counter()
    _flight(MPCSettings(), True, "numba", 0.5)
    compile_s = time.perf_counter() - t0
    say("proposed: MPC, attitude step, closed loop ...")
    ours = _side(MPCSettings(), True, "numba", t_final)
    say("reference (OSQP defaults built afresh, plain numpy) ...")
    ref = _side(REFERENCE_MPC, False, "numpy", t_final)
    speedup = {"mpc_step_ms": {k: ref["mpc_step_ms"][k] / ours["mpc_step_ms"][k] for k in ("median", "p99")},
               "attitude_step_us": {"median": ref["attitude_step_us"]["median"] / ours["attitude_step_us"]["median"]},
               "realtime_factor": ours["realtime_factor"] / ref["realtime_factor"]}
    say("horizon scaling ...")
    scaling = _horizon_scaling((25, 50, 100, 200), 5.0 if quick else 20.0)
    say("flight length ...")
    lengths = {}
    for T in ((5.0, 10.0) if quick else (10.0, 20.0, 40.0)):
        wall, _, _ = _flight(MPCSettings(), True, "numba", T)
        lengths[f"{T:g}"] = wall
    say("every registered controller ...")
    controllers = _controllers(t_final)
    say("planners: compute per plan of robust and the NMPC peers ...")
    planners = _planners(1.0 if quick else 5.0)
    say("RotorPy SE3Control (if installed) ...")
    rotorpy = _rotorpy_realtime_factor(1.0 if quick else 5.0)
    say("gymnasium environment (if installed) ...")
    gym_env = _gym_env_bench(quick)
    say("the air's cost: aerodynamics on and off ...")
    aero = aero_cost(5.0 if quick else 20.0)
    engine = []
    if campaigns:
        for c, sc in CAMPAIGNS:
            say(f"campaign engine: {c} on {sc}, one flight in this process and a {CAMPAIGN_WORKERS}-worker campaign ...")
            engine.append(campaign_efficiency(c, sc, flights=100 if quick else 600, single=5 if quick else 20))
        say("campaign engine with flights that fly nothing ...")
        engine_null = engine_rate(flights=2000 if quick else 20000)
    return {**ours, "reference": ref, "speedup": speedup, "horizon_scaling": scaling, "controllers": controllers,
            "planners": planners, "wall_time_s_by_flight_length": lengths, "compile_s": compile_s,
            "rotorpy_realtime_factor": rotorpy, "campaigns": engine,
            "campaign_engine_null": engine_null if campaigns else None, "quick": bool(quick), "gym_env": gym_env,
            "aero": aero}


def format_bench(b):
    """The benchmark as a short table."""
    if "gym_vector" in b:         # the gymnasium part only
        from .gym.bench import format_vector_bench
        return "\n".join(_gym_env_lines(b.get("gym_env")) + format_vector_bench(b["gym_vector"]))
    if "reference" not in b:      # the campaign part or the air's cost only
        return "\n".join(_campaign_lines(b) + _aero_lines(b.get("aero")))
    r, s = b["reference"], b["speedup"]
    lines = [f"{'':28} {'quadmpc':>12} {'reference':>12} {'ratio':>8}",
             f"{'MPC step median (ms)':28} {b['mpc_step_ms']['median']:12.4f} {r['mpc_step_ms']['median']:12.4f} "
             f"{s['mpc_step_ms']['median']:8.1f}",
             f"{'MPC step p99 (ms)':28} {b['mpc_step_ms']['p99']:12.4f} {r['mpc_step_ms']['p99']:12.4f} "
             f"{s['mpc_step_ms']['p99']:8.1f}",
             f"{'attitude step median (us)':28} {b['attitude_step_us']['median']:12.1f} "
             f"{r['attitude_step_us']['median']:12.1f} {s['attitude_step_us']['median']:8.1f}",
             f"{'real-time factor':28} {b['realtime_factor']:12.1f} {r['realtime_factor']:12.2f} "
             f"{s['realtime_factor']:8.1f}",
             "MPC step median (ms) by horizon N: " + ", ".join(f"N={k}: {v:.3f}" for k, v in b["horizon_scaling"].items()),
             "wall time (s) by flight length: " + ", ".join(f"{k} s: {v:.3f}"
                                                           for k, v in b["wall_time_s_by_flight_length"].items()),
             f"real-time factor with the plan in compiled code {b['realtime_factor']:.0f}, called back in Python "
             f"{b.get('realtime_factor_python_plan', float('nan')):.0f}: {b.get('compiled_plan_speedup', float('nan')):.2f}"
             " x faster",
             f"MPC step's unconstrained-gain floor (us): {b['mpc_gain_floor_us']['median']:.2f}; the MPC step is "
             f"{b['mpc_step_over_gain_floor']:.1f} x its floor",
             "controllers (compiled loop): " + "; ".join(
                 f"{n} {c['realtime_factor']:.0f}x real time, step {c['update_us']['median']:.1f} us"
                 for n, c in b["controllers"].items()),
             "compute per plan (ms, median / p99; x the first's median): " + "; ".join(
                 f"{n} {c['plan_ms']['median']:.3g} / {c['plan_ms']['p99']:.3g} ({c['over_first']:.3g}x), "
                 f"{c['failures']} failed" for n, c in b.get("planners", {}).items()),
             f"compilation (first flight): {b['compile_s']:.1f} s",
             "RotorPy SE3Control real-time factor at 1 ms: " +
             ("not installed" if b["rotorpy_realtime_factor"] is None else f"{b['rotorpy_realtime_factor']:.2f}")]
    lines += _gym_env_lines(b.get("gym_env"))
    lines += _aero_lines(b.get("aero"))
    return "\n".join(lines + _campaign_lines(b))


def _campaign_lines(b):
    lines = []
    for e in b.get("campaigns") or ():
        eff = "-" if e["efficiency"] is None else f"{100 * e['efficiency']:.0f} %"
        busy = "-" if e.get("busy_share") is None else f"{100 * e['busy_share']:.0f} %"
        lines.append(f"campaign {e['controller']} on {e['scenario']}: one flight {1e3 * e['single_flight_s']:.1f} ms "
                     f"({1e3 * e['single_flight_cpu_s']:.1f} ms of CPU), "
                     f"{e['flights']} flights on {e['workers']} workers at {e['throughput_flights_per_min']:.0f} "
                     f"flights/min, ideal {e['ideal_flights_per_min']:.0f}: efficiency {eff}, workers busy in flights "
                     f"{busy}; a flight with every worker flying {1e3 * e['parallel_flight_s']:.1f} ms (the machine "
                     f"scales {100 * e['machine_scaling']:.0f} %), efficiency against that "
                     f"{100 * (e['efficiency_vs_machine'] or 0):.0f} % (warm-up "
                     f"{e['warmup_s']:.1f} s, load average {e['load_average'][0]:.2f})")
    if b.get("campaign_engine_null"):
        n = b["campaign_engine_null"]
        lines.append(f"campaign engine alone (flights that fly nothing): {n['throughput_flights_per_min']:.0f} "
                     f"flights/min on {n['workers']} workers")
    return lines


def _gym_env_bench(quick):
    """The gymnasium environment's steps per second and their breakdown
    (:func:`quadmpc.gym.bench.env_steps_per_second`), or None without gymnasium."""
    import importlib.util
    if importlib.util.find_spec("gymnasium") is None:
        return None
    from .gym.bench import env_steps_per_second
    return env_steps_per_second(quick=quick)


def _gym_env_lines(g):
    if g is None:
        return ["gymnasium environment: gymnasium not installed (pip install 'quadmpc[gym]')"]
    from .gym.bench import format_env_bench
    return format_env_bench(g)
