"""The closed loop: plant at the physics rate, controllers at their own rates, a flight log.

* ``loop``: :func:`simulate` and :class:`SimConfig`, the loop in Python;
* ``compiled``: the same loop with the attitude level compiled, for any controller
  that offers a :class:`~quadmpc.interfaces.CompiledStep`;
* ``log``: the flight log's columns, :class:`FlightLog` and :class:`FlightResult`.
"""
from ..interfaces import Command, Controller
from .log import COL, LOG_COLUMNS, FlightLog, FlightResult, read_log_csv
from .loop import SimConfig, check_state, simulate, start_state

__all__ = ["Command", "Controller", "SimConfig", "FlightLog", "FlightResult", "simulate", "LOG_COLUMNS", "COL",
           "read_log_csv", "check_state", "start_state"]
