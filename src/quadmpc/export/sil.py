"""Software in the loop: the exported C controller flown in quadmpc's closed loop beside the
Python controller it transcribes (docs/design/c-export.md "C export").

Both fly the same scenario, vehicle, seed, observation errors and disturbances; the C one
through :class:`~.build.CController` (the :class:`~quadmpc.interfaces.Controller` protocol
on the ctypes library) in quadmpc's Python loop, the Python one as ``quadmpc run`` flies it.
"""
from __future__ import annotations

import tempfile
from dataclasses import dataclass

import numpy as np

from .build import CController

__all__ = ["SilResult", "software_in_the_loop", "RPM_CMD_COLUMNS"]

RPM_CMD_COLUMNS = ("motor1_cmd_rpm", "motor2_cmd_rpm", "motor3_cmd_rpm", "motor4_cmd_rpm")


@dataclass
class SilResult:
    """The two flights and how far apart their commands are.

    Attributes
    ----------
    python, c : RunResult
        The Python controller's flight and the C library's (``c.controller`` names the build).
    max_rpm_cmd_diff : float
        Largest difference between the two flights' commanded motor speeds, RPM (over the
        steps both flew).
    float32 : bool
        The C library's ``real_t`` is float.
    """

    python: object
    c: object
    max_rpm_cmd_diff: float
    float32: bool

    def to_json(self):
        from ..metrics import EMPTY_WINDOW_REASON

        def one(r):
            out = {"status": r.status,
                   "mse": {k: None if v is None else [float(x) for x in v] for k, v in r.mse.items()}}
            if any(v is None for v in r.mse.values()):
                out["null_reasons"] = {"mse": EMPTY_WINDOW_REASON}
            return out
        return {"scenario": self.python.scenario, "float32": self.float32, "python": one(self.python),
                "c": one(self.c), "max_rpm_cmd_diff": self.max_rpm_cmd_diff}


def software_in_the_loop(scenario, controller="proposed", vehicle=None, float32=False, seed=0, config=None,
                         build_dir=None):
    """Fly ``controller``'s C export and the Python controller on ``scenario``.

    Parameters
    ----------
    scenario : str or Scenario
    controller : str
        An exportable controller (:data:`~.generator.EXPORTABLE`).
    vehicle : Vehicle, optional
        The vehicle flown and the one the controllers are built for (default Table 1's).
    float32 : bool
        Build the C library with ``real_t`` float.
    seed : int
    config : SimConfig, optional
        The loop's settings (default the scenario's duration).
    build_dir : path, optional
        Where the export is built (default a temporary folder).
    """
    from ..scenarios import get_scenario, run_scenario, scenario_controller
    from ..sim import SimConfig
    from ..vehicle import PAPER
    sc = get_scenario(scenario) if isinstance(scenario, str) else scenario
    vehicle = vehicle or PAPER
    cfg = config or SimConfig(t_final=sc.t_final)
    if controller == "robust" and float32:
        from .generator import ExportError
        raise ExportError("export-c: robust's plan in float32 is not exported (its MPC solve is double only)")
    py = run_scenario(sc, controller, seed=seed, vehicle=vehicle, config=cfg)
    with tempfile.TemporaryDirectory(prefix="quadmpc-sil-") as tmp:
        inner = scenario_controller(sc, controller, vehicle)
        if controller == "robust":   # robust's whole step (export_robust): plan and attitude step in C
            from .robust_plan import CRobust
            c_ctrl = CRobust(inner, build_dir or tmp)
        else:
            c_ctrl = CController(inner, build_dir or tmp, float32=float32)
        c = run_scenario(sc, c_ctrl, seed=seed, vehicle=vehicle, config=cfg)
    n = min(len(py.log), len(c.log))
    diff = max(float(np.nanmax(np.abs(py.log[k][:n] - c.log[k][:n]))) for k in RPM_CMD_COLUMNS)
    return SilResult(py, c, diff, bool(float32))
