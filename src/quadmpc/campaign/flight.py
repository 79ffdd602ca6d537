"""One campaign flight: :func:`fly` flies one seed's perturbed world (``draws``) and returns one
plain row; :func:`null_flight` returns the row of a flight that flies nothing; :func:`fly_batch`
is one Dask task of several. They run in Dask worker processes: everything they need is
importable at module level, and a worker keeps the controllers it built (``_CONTROLLERS``).
"""
from __future__ import annotations

import os
import socket
import time
from collections import OrderedDict

from .draws import as_scenario, draw_flight, flight_wind, wind_row
from .store import result_fields, row_columns, window_labels

__all__ = ["fly", "null_flight", "fly_batch", "CONTROLLERS_KEPT"]


def fly(scenario, controller, seed, vehicle=None, faults=(), envelope=10.0, wind=None, wind_draw=None):
    """Fly campaign flight ``seed`` of ``controller`` on ``scenario`` and return its row.

    Parameters
    ----------
    scenario : str or Scenario
    controller : str, a name of ``CONTROLLER_NAMES``
    seed : int >= 0
    vehicle : Vehicle, optional
        The nominal vehicle (default: the paper's Table 1); the flight's true vehicle is
        its draw around it (:meth:`FlightDraw.vehicle`), the controller keeps the nominal one.
    faults : sequence of str or Fault
        Injected faults (:mod:`quadmpc.faults`), the same in every flight.
    envelope : float or None, m
        The tube around the reference (:class:`~quadmpc.sim.SimConfig`).
    wind : str, optional
        A ``--wind`` text (:func:`quadmpc.wind.wind_from_spec`), its Dryden seeded by ``seed``.
    wind_draw : WindDraw, optional
        A mean wind drawn for this seed (:class:`~.draws.WindDraw`), added to ``wind``. With
        either, the row has the wind columns (:data:`~.draws.WIND_COLUMNS`).

    Returns
    -------
    dict
        One value per column of :func:`row_columns` (JSON-serialisable; NaN becomes None).
        Never raises: an exception becomes the status ``"error: Type: message"``; a flight
        that diverges has the simulator's status (``"diverged at t=... s: reason"``).
        ``mpc_failures`` is the final ``LinearMPC.n_failures`` (failed axis solves that used
        the fallback of :mod:`quadmpc.control.mpc`).
    """
    from ..sim import SimConfig
    from ..scenarios import run_scenario
    from ..vehicle import PAPER
    wall0 = time.perf_counter()
    row = None
    try:
        sc = as_scenario(scenario)
        windy = bool(wind) or wind_draw is not None
        row = dict.fromkeys(name for name, _ in row_columns(window_labels(sc), wind=windy))
        row.update(scenario=sc.name, controller=str(controller), seed=int(seed), status="error: not flown",
                   success=0)
        draw = draw_flight(sc, seed)
        row.update(draw.as_row())
        air = flight_wind(int(seed), wind, wind_draw) if windy else None
        if windy:
            row.update(wind_row(air, sc.t_final))
        cfg = SimConfig(t_final=sc.t_final, envelope=envelope)
        nominal = PAPER if vehicle is None else vehicle
        flown = draw.apply(sc)
        r = run_scenario(flown, _worker_controller(flown, str(controller), nominal), seed=int(seed),
                         vehicle=draw.vehicle(nominal), controller_vehicle=nominal, config=cfg, faults=faults,
                         **({"wind": air} if windy else {}))
        row.update(result_fields(r, cfg.dt_attitude))
    except Exception as e:  # a flight never takes the campaign down: its row says what happened
        _CONTROLLERS.clear()    # nor leaves a controller behind in a state no flight has tested
        if row is None:
            row = {"scenario": str(getattr(scenario, "name", scenario)), "controller": str(controller),
                   "seed": int(seed)}
        row.update(status=f"error: {type(e).__name__}: {e}", success=0)
    row.update(wall_s=time.perf_counter() - wall0, finished_at=time.time(),
               worker=f"{socket.gethostname()}:{os.getpid()}")
    return row


_CONTROLLERS = OrderedDict()
"""This process's controllers, by (name, nominal vehicle, scenario's controller settings): the
last :data:`CONTROLLERS_KEPT` used. simulate resets a controller before it flies, and a reset
controller flies as a fresh one (tests/test_contract.py), so a worker builds each once (its
construction, the MPC's prediction matrices among it, was about 8 % of a campaign flight)."""
CONTROLLERS_KEPT = 8


def _worker_controller(sc, name, vehicle):
    from ..scenarios import scenario_controller
    key = (name, vehicle, sc.attitude_only, repr(sorted(sc.mpc_overrides.items())))
    ctrl = _CONTROLLERS.pop(key, None)
    if ctrl is None:
        ctrl = scenario_controller(sc, name, vehicle)
    _CONTROLLERS[key] = ctrl
    while len(_CONTROLLERS) > CONTROLLERS_KEPT:
        _CONTROLLERS.popitem(last=False)
    return ctrl


def null_flight(scenario, controller, seed, faults=(), envelope=10.0, wind=None, wind_draw=None):
    """A flight that flies nothing: :func:`fly`'s row of the seed's draw with status "ok", zero
    errors and no MSE, in microseconds. ``quadmpc bench`` measures the engine's own rate with it
    (what the Dask cluster and the store cost per flight), and tests use it for campaigns of
    many flights."""
    sc = as_scenario(scenario)
    windy = bool(wind) or wind_draw is not None
    row = dict.fromkeys(name for name, _ in row_columns(window_labels(sc), wind=windy))
    row.update(draw_flight(sc, seed).as_row())
    if windy:
        row.update(wind_row(flight_wind(int(seed), wind, wind_draw), sc.t_final))
    row.update(scenario=sc.name, controller=str(controller), seed=int(seed), status="ok", success=1, t_end=0.0,
               saturation_s=0.0, mpc_failures=0, wall_s=0.0, finished_at=time.time(),
               worker=f"{socket.gethostname()}:{os.getpid()}")
    return row


def fly_batch(flight, scenario, pairs, options):
    """``[flight(scenario, c, s, **options) for c, s in pairs]``: one Dask task of a campaign."""
    return [flight(scenario, c, s, **options) for c, s in pairs]
