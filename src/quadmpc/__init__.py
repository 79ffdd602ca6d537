"""quadmpc: the LMPC + robust SO(3) quadrotor controller of Xu et al. (Drones 2023, 7, 557).

Implemented, verified against independent numerics, and reproduced in simulation. The
front door::

    import quadmpc
    vehicle = quadmpc.get_vehicle("crazyflie")              # a preset, a TOML file, or quadmpc.Vehicle(...)
    ref = quadmpc.load_waypoints_csv("waypoints.csv")       # t,x,y,z[,yaw]; without t: a path
    path = quadmpc.path_reference([[0, 0, 1], [2, 0, 1], [2, 2, 1]], speed=1.5)  # m, m/s
    result = quadmpc.simulate(vehicle, quadmpc.make_controller("proposed", vehicle), ref)
    print(result.status, result.log["x"])                   # a column as a numpy array
    r = quadmpc.run_scenario("aggressive", "proposed")      # the paper's Sec. 4.2.1

Everything is imported on first use, so ``import quadmpc`` itself is light.
"""
__version__ = "0.1.0"

_EXPORTS = {
    "SimConfig": "quadmpc.sim",
    "make_controller": "quadmpc.control.registry", "CONTROLLER_NAMES": "quadmpc.control.registry",
    "Vehicle": "quadmpc.vehicle", "load_vehicle": "quadmpc.vehicle", "get_vehicle": "quadmpc.vehicle",
    "run_scenario": "quadmpc.scenarios", "SCENARIOS": "quadmpc.scenarios",
    "load_waypoints_csv": "quadmpc.references", "path_reference": "quadmpc.references",
    "write_flight_animation": "quadmpc.animation",
}

__all__ = sorted([*_EXPORTS, "simulate"])


def simulate(vehicle, controller, reference, *args, **kwargs):
    """Fly ``controller`` on ``vehicle`` along ``reference``: :func:`quadmpc.sim.simulate`,
    whose arguments and result it takes, with ``controller`` also a registry name
    (:data:`CONTROLLER_NAMES`, built for ``vehicle`` by :func:`make_controller`)."""
    if isinstance(controller, str):
        from .control.registry import make_controller
        controller = make_controller(controller, vehicle)
    from .sim import simulate as sim_simulate
    return sim_simulate(vehicle, controller, reference, *args, **kwargs)


def __getattr__(name):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'quadmpc' has no attribute {name!r}")
    import importlib
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(list(globals()) + list(_EXPORTS))
