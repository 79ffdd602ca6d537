"""How the suite spreads over the cores (pytest-xdist, ``-n auto --dist loadgroup`` in
pyproject.toml).

The tests that use a set-up their module shares (a fixture of module, class or package scope
defined in the module: a Dask cluster, a compiled C library, a flown campaign) stay together on
one worker, so the set-up is built once, as in a serial run; every other test goes to whichever
worker is free. A module can name its own group with
``pytestmark = pytest.mark.xdist_group("name")``.

Numba's on-disk cache needs no coordination between workers: numba writes each cache file to a
unique temporary file and moves it into place, and treats a missing file or index entry as a
miss (numba's documentation, "Notes on Caching", cache sharing); two workers that compile one
function at once both compile it, and either file is a valid cache.

Before the first test of a large run (:data:`WARM_MIN_MODULES` modules or more), each worker
flies :func:`warm_flights`, one very short flight per controller and scenario kind, so the
kernels the suite's flights share are compiled (or loaded from numba's cache) once per worker,
early: the workers take the flights in opposite orders and hold a file lock per flight, so on a
clean checkout each kernel is compiled by one worker while the other compiles another, and the
subprocesses the later tests start (CLI runs, examples, Dask workers) load them from the cache.
"""
from __future__ import annotations

import ast
import fcntl
import os
import pickle
from functools import lru_cache

import pytest

SHARED_SCOPES = ("module", "class", "package")
"""Fixture scopes whose set-up several tests of one module share."""


@lru_cache(maxsize=None)
def shared_setups(path):
    """The names of the fixtures of a :data:`SHARED_SCOPES` scope the test module at ``path``
    defines (read from its source: ``@pytest.fixture(scope="module")`` and the like, under the
    function's name or the decorator's ``name=``)."""
    tree = ast.parse(open(path, encoding="utf-8").read(), path)
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            for dec in node.decorator_list:
                if not isinstance(dec, ast.Call):
                    continue
                kw = {k.arg: k.value.value for k in dec.keywords if isinstance(k.value, ast.Constant)}
                if kw.get("scope") in SHARED_SCOPES:
                    names.add(kw.get("name", node.name))
    return frozenset(names)


def pytest_configure(config):
    config.addinivalue_line("markers", "long: a test that takes a large share of the suite's time (measured in "
                            "docs/design/test-suite.md); the suite starts it first")


def long_first(items):
    """``items`` with the tests marked ``long`` first, each part in its collection order (stable,
    so every worker collects the same order, as pytest-xdist requires): the workers start the
    longest tests at once, and the many short ones fill the cores at the end, instead of one long
    test collected late running alone while the other core idles."""
    return sorted(items, key=lambda item: item.get_closest_marker("long") is None)


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.get_closest_marker("xdist_group") is None and shared_setups(str(item.path)) & set(item.fixturenames):
            item.add_marker(pytest.mark.xdist_group(item.path.name))
    items[:] = long_first(items)


WARM_MIN_MODULES = 10
"""A session with tests from at least this many modules (the README's whole suite has 65) flies
:func:`warm_flights` first; a run of a few modules compiles only what its tests use."""

WARM_T_FINAL = 0.05
"""s: the warm-up flights' length. Compilation depends on the argument types only, not on the
flight's length; 10 control steps (5 ms) and one MPC plan (50 ms) run every kernel once."""


def warm_flights():
    """(scenario, controller, plan_only) of the warm-up: what ``quadmpc reproduce`` flies (every
    scenario with each compiled controller it flies there, and the plan-only floors), in
    controller order, so that a worker's share holds whole controller families."""
    from quadmpc.control.registry import REGISTRY
    from quadmpc.report import report_controllers
    from quadmpc.scenarios import SCENARIOS
    jobs = [(sc, c, False) for sc in SCENARIOS for c in report_controllers(SCENARIOS[sc], peers=True)
            if REGISTRY[c].compiled]
    jobs += [(sc, c, True) for sc in SCENARIOS if not SCENARIOS[sc].attitude_only for c in ("proposed",)]
    return sorted(jobs, key=lambda j: (j[1], j[2], j[0]))


def worker_share(jobs, worker, workers):
    """``jobs`` in the order worker ``worker`` (0 ... ``workers`` - 1) takes them: starting at its
    own slice of the list and going round, so that each worker first compiles a different part."""
    start = (len(jobs) * worker) // max(workers, 1)
    return jobs[start:] + jobs[:start]


def _shared_dir(tmp_path_factory):
    """A folder every worker of this run sees: the parent of the workers' base temporary folders
    (pytest-xdist gives each worker one below a common parent); a lone process's own."""
    base = tmp_path_factory.getbasetemp()
    return base.parent if "PYTEST_XDIST_WORKER" in os.environ else base


def _fly_warm(job):
    from dataclasses import replace

    from quadmpc.scenarios import get_scenario, run_scenario
    name, controller, plan_only = job
    sc = replace(get_scenario(name), t_final=WARM_T_FINAL)
    run_scenario(sc, controller, plan_only=plan_only)


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels(request, tmp_path_factory):
    """Compile (or load) the kernels of :func:`warm_flights` before this worker's first test
    when the session is large (:data:`WARM_MIN_MODULES`)."""
    if len({item.path for item in request.session.items}) < WARM_MIN_MODULES:
        return
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    jobs = warm_flights()
    for job in worker_share(jobs, int(worker.lstrip("gw") or 0), workers):
        with open(_shared_dir(tmp_path_factory) / f"warm-{jobs.index(job)}.lock", "w") as f:
            fcntl.flock(f, fcntl.LOCK_EX)   # the other worker compiling it: wait, then load its cache
            _fly_warm(job)


@pytest.fixture(scope="session")
def paper_flight(tmp_path_factory):
    """``paper_flight(name, controller, seed=0, plan_only=False)``: ``run_scenario`` of the paper's
    scenario ``name`` as the package defines it (its length, windows, noise, force and vehicle),
    flown once per test run. Several modules assert on the same flights (test_scenarios,
    test_attitude, test_dob): the first test that asks flies it and stores the result (pickle)
    in :func:`_shared_dir` under a file lock, the others, on any worker, load it. A flight is a
    function of these arguments alone (seeded noise and draws), so a loaded result is the flight
    the test would have flown (the solver's wall-clock times aside). The log is read-only, so a
    test cannot change what another one reads."""
    from quadmpc.scenarios import run_scenario
    folder = _shared_dir(tmp_path_factory) / "paper-flights"
    folder.mkdir(exist_ok=True)
    memo = {}

    def fly(name, controller="proposed", seed=0, plan_only=False):
        key = (str(name), str(controller), int(seed), bool(plan_only))
        if key not in memo:
            path = folder / ("-".join(map(str, key)) + ".pickle")
            with open(path.with_suffix(".lock"), "w") as lock:
                fcntl.flock(lock, fcntl.LOCK_EX)
                if path.exists():
                    result = pickle.loads(path.read_bytes())
                else:
                    result = run_scenario(name, controller, seed, plan_only=plan_only)
                    part = path.with_suffix(".part")
                    part.write_bytes(pickle.dumps(result))
                    os.replace(part, path)
            if result.log is not None:
                result.log.data.setflags(write=False)
            memo[key] = result
        return memo[key]
    return fly
