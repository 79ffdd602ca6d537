"""The registry of controllers: name -> factory and capabilities.

The CLI's ``--controller`` choices, the scenarios, the report, the campaign, the RotorPy
adapter and the gymnasium environment all read this one table; a controller added here
is available everywhere (and the contract tests fly it through every loop).
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

from .mpc import MPCSettings
from .names import CONTROLLERS

__all__ = ["ControllerSpec", "REGISTRY", "CONTROLLER_NAMES", "make_controller", "controller_spec", "TUNED_MPC"]

TUNED_MPC = MPCSettings(g2_first=5e-6, g2=2.5e-6, thrust_fraction=0.45, rotation_share=0.25)
"""Settings of ``proposed-tuned`` (docs/design/tuning-and-baselines.md "Tuned weights"), which also allocates within
the motor speeds reachable by the next step (``reachable_allocation``): Table 2 with G2 scaled by
5e-4 and the acceleration box at 0.45 of the thrust, chosen by benchmarks/tune_proposed.py: of
a closed-loop grid (G2 scale x thrust fraction x rotation share) the points that keep Eq. (45)
no worse than ``proposed``, Eq. (46) 6-12 s under 1e-4 and Eq. (47) 4-8 s under 5e-3 m^2, and
that still fly vehicles 2 % and 4 % lighter or heavier, the one with the largest G2."""


@dataclass(frozen=True)
class ControllerSpec:
    """One registered controller.

    Attributes
    ----------
    name : str
        The name everywhere (CLI, campaigns, RotorPy, gymnasium).
    factory : callable
        ``factory(vehicle, mpc_overrides=None, **options) -> Controller`` for the nominal
        ``vehicle``; ``mpc_overrides`` are :class:`~quadmpc.control.mpc.MPCSettings` fields a
        scenario sets (a controller without an MPC reads only ``inverted``).
    summary : str
        One line for ``--help`` and the guide (from :mod:`quadmpc.control.names`).
    origin : str
        "paper" (Sec. 3), "baseline" (Sec. 4.2), "ours" (beyond the paper) or "peer" (the state
        of the art the paper does not measure against; Sec. 1 argues against NMPC).
    has_mpc : bool
        Has a slow-rate planner (``mpc``, ``plan_period``): the LMPC of Sec. 3.1 (with a plan-only
        floor) or a peer's NMPC.
    compiled : bool
        Offers a compiled step, so it flies in the compiled loop.
    wants_preview : bool
        Reads reference positions over a horizon (RotorPy: pass the trajectory object).
    attitude_only : callable or None
        ``attitude_only(vehicle) -> Controller`` for the attitude-only test of Sec. 4.1 (an
        attitude reference), when the controller has its own attitude level for it; None: the
        scenario flies Eq. (27) with the controller's gains (``quadmpc.scenarios.scenario_controller``).
    """

    name: str
    factory: Callable
    summary: str
    origin: str
    has_mpc: bool
    compiled: bool = True
    wants_preview: bool = False
    attitude_only: Callable | None = None


def _mpc_controller(settings, **defaults):
    def factory(vehicle, mpc_overrides=None, **kw):
        from .controllers import MPCController
        for k, v in defaults.items():
            kw.setdefault(k, v)
        return MPCController(vehicle, replace(settings, **dict(mpc_overrides or {})), **kw)
    return factory


def _paper_literal(vehicle, mpc_overrides=None, **kw):
    from .attitude import PAPER_LITERAL_GAINS, AttitudeLaw
    from .controllers import MPCController
    return MPCController(vehicle, replace(MPCSettings(), **dict(mpc_overrides or {})),
                         attitude_law=AttitudeLaw(vehicle.inertia, PAPER_LITERAL_GAINS),
                         **{"name": "paper-literal", **kw})


def _mpc_pid(vehicle, mpc_overrides=None, **kw):
    from .pid import make_mpc_pid
    return make_mpc_pid(vehicle, mpc_overrides=mpc_overrides, **kw)


def _pid_ff(vehicle, mpc_overrides=None, **kw):
    from .pid import make_pid_ff
    return make_pid_ff(vehicle, mpc_overrides=mpc_overrides, **kw)


def _dob(vehicle, mpc_overrides=None, **kw):
    from .dob import DOBController
    return DOBController(vehicle, replace(MPCSettings(), **dict(mpc_overrides or {})), **kw)


def _indi(vehicle, mpc_overrides=None, **kw):
    from .indi import make_indi
    return make_indi(vehicle, mpc_overrides=mpc_overrides, **kw)


def _indi_attitude_only(vehicle, **kw):
    from .indi import make_indi_attitude_only
    return make_indi_attitude_only(vehicle, **kw)


def _robust(vehicle, mpc_overrides=None, **kw):
    from .robust import RobustController
    return RobustController(vehicle, mpc_overrides=mpc_overrides, **kw)


def _nmpc(offset):
    def factory(vehicle, mpc_overrides=None, settings=None, **kw):
        from .nmpc import NMPCController, NMPCSettings
        base = settings if settings is not None else NMPCSettings()
        return NMPCController(vehicle, mpc_overrides, settings=base.replace(offset=offset), **kw)
    return factory


_FACTORIES = {
    "proposed": (_mpc_controller(MPCSettings(), name="proposed"), dict(has_mpc=True, wants_preview=True)),
    "proposed-tuned": (_mpc_controller(TUNED_MPC, name="proposed-tuned", reachable_allocation=True),
                       dict(has_mpc=True, wants_preview=True)),
    "paper-literal": (_paper_literal, dict(has_mpc=True, wants_preview=True)),
    "mpc-pid": (_mpc_pid, dict(has_mpc=True, wants_preview=True)),
    "pid-ff": (_pid_ff, dict(has_mpc=False)),
    "proposed-dob": (_dob, dict(has_mpc=True, wants_preview=True)),
    "robust": (_robust, dict(has_mpc=True, wants_preview=True)),
    "indi": (_indi, dict(has_mpc=False, attitude_only=_indi_attitude_only)),
    "nmpc": (_nmpc(False), dict(has_mpc=True, compiled=False, wants_preview=True)),
    "nmpc-offset": (_nmpc(True), dict(has_mpc=True, compiled=False, wants_preview=True)),
}
"""Name -> (factory, capabilities); names, summaries and origins live in
:mod:`quadmpc.control.names`, which the CLI reads without importing this module."""

REGISTRY = {name: ControllerSpec(name, _FACTORIES[name][0], summary, origin, **_FACTORIES[name][1])
            for name, origin, summary in CONTROLLERS}
"""Every controller by name, in the order the CLI lists them."""

CONTROLLER_NAMES = tuple(REGISTRY)


def controller_spec(name):
    """The :class:`ControllerSpec` of ``name``; an unknown name raises ValueError listing the known ones."""
    try:
        return REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown controller '{name}' (known: {', '.join(CONTROLLER_NAMES)})") from None


def make_controller(name, vehicle, mpc_overrides=None, **options):
    """A controller by its registry name, for the nominal ``vehicle``.

    Parameters
    ----------
    name : str
        A name of :data:`CONTROLLER_NAMES`.
    vehicle : Vehicle
        The vehicle the controller believes it flies.
    mpc_overrides : dict, optional
        :class:`~quadmpc.control.mpc.MPCSettings` fields (a scenario's, e.g. ``inverted``).
    **options
        Passed on to the controller (``dt_attitude``, ``compiled``, ``lead`` ...).
    """
    return controller_spec(name).factory(vehicle, mpc_overrides=mpc_overrides, **options)
