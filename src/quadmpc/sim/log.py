"""The flight log: one row per attitude step, its columns, and one flight's result.

Every writer of a row (the Python loop, the compiled loop) indexes the columns by name
through :data:`COL` and the index constants below, never by a number of its own.
"""
from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..interfaces import STATUS_OK

__all__ = ["LOG_COLUMNS", "COL", "FlightLog", "FlightResult", "read_log_csv"]

LOG_COLUMNS = (
    "t", "x", "y", "z", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "wx", "wy", "wz",
    "x_ref", "y_ref", "z_ref", "yaw_ref",
    "motor1_rpm", "motor2_rpm", "motor3_rpm", "motor4_rpm",
    "f_ext_x", "f_ext_y", "f_ext_z", "tau_ext_x", "tau_ext_y", "tau_ext_z",
    "ax", "ay", "az", "roll", "pitch", "yaw",
    "x_meas", "y_meas", "z_meas", "vx_meas", "vy_meas", "vz_meas", "ax_meas", "ay_meas", "az_meas",
    "roll_meas", "pitch_meas", "yaw_meas", "wx_meas", "wy_meas", "wz_meas",
    "x_des", "y_des", "z_des", "vx_des", "vy_des", "vz_des", "ax_des", "ay_des", "az_des",
    "roll_des", "pitch_des", "yaw_des", "wx_des", "wy_des", "wz_des", "dwx_des", "dwy_des", "dwz_des",
    "thrust_cmd", "tau_x_cmd", "tau_y_cmd", "tau_z_cmd",
    "motor1_cmd_rpm", "motor2_cmd_rpm", "motor3_cmd_rpm", "motor4_cmd_rpm",
    "solver_ok", "solve_ms", "saturated", "mpc_failures",
    "wind_x", "wind_y", "wind_z", "f_aero_x", "f_aero_y", "f_aero_z",
)
"""The columns of a flight log, in order (docs/guide/getting-started.md, "Flight logs")."""

COL = {name: i for i, name in enumerate(LOG_COLUMNS)}
"""Column name -> index."""

# The first column of each group that a loop writes as a block (contiguous in LOG_COLUMNS).
T_ = COL["t"]
STATE = COL["x"]            # x (13): p, v, q, w of the true state
REF = COL["x_ref"]          # x_ref, y_ref, z_ref, yaw_ref
RPM = COL["motor1_rpm"]     # the true motor speeds (4)
F_EXT = COL["f_ext_x"]      # external force (3), then TAU_EXT
TAU_EXT = COL["tau_ext_x"]
ACC = COL["ax"]             # true kinematic acceleration (3)
EULER = COL["roll"]         # true roll, pitch, yaw
P_MEAS, V_MEAS, A_MEAS = COL["x_meas"], COL["vx_meas"], COL["ax_meas"]
EULER_MEAS, W_MEAS = COL["roll_meas"], COL["wx_meas"]
P_DES, V_DES, A_DES = COL["x_des"], COL["vx_des"], COL["ax_des"]
EULER_DES, W_DES, DW_DES = COL["roll_des"], COL["wx_des"], COL["dwx_des"]
THRUST_CMD, TORQUE_CMD, RPM_CMD = COL["thrust_cmd"], COL["tau_x_cmd"], COL["motor1_cmd_rpm"]
SOLVER_OK, SOLVE_MS, SATURATED, MPC_FAILURES = (COL["solver_ok"], COL["solve_ms"], COL["saturated"],
                                                COL["mpc_failures"])
WIND, F_AERO = COL["wind_x"], COL["f_aero_x"]   # the wind the vehicle flies in, its aerodynamic force (3 each)
for _first, _names in ((STATE, ("x", "y", "z", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "wx", "wy", "wz")),
                       (P_DES, ("x_des", "y_des", "z_des", "vx_des", "vy_des", "vz_des", "ax_des", "ay_des",
                                "az_des")),
                       (RPM_CMD, ("motor1_cmd_rpm", "motor2_cmd_rpm", "motor3_cmd_rpm", "motor4_cmd_rpm"))):
    assert all(COL[n] == _first + i for i, n in enumerate(_names)), "log column groups must stay contiguous"


class FlightLog:
    """A flight log: one row per attitude-rate step, columns of :data:`LOG_COLUMNS`.

    ``log["x"]`` is a column (time first) as a numpy array, ``log[["x", "y"]]`` several;
    ``log.data`` the (n, k) array; :meth:`to_pandas` a DataFrame (pandas installed).
    """

    def __init__(self, data, columns=LOG_COLUMNS):
        self.data = np.asarray(data, dtype=float).reshape(-1, len(columns))
        self.columns = tuple(columns)
        self._index = {c: i for i, c in enumerate(self.columns)}

    def __getitem__(self, name):
        if isinstance(name, (list, tuple)):
            return self.data[:, [self._index[n] for n in name]]
        try:
            return self.data[:, self._index[name]]
        except KeyError:
            raise KeyError(f"no log column {name!r} (see quadmpc.sim.LOG_COLUMNS)") from None

    def __len__(self):
        return len(self.data)

    @property
    def t(self):
        return self["t"]

    def position(self):
        return self[["x", "y", "z"]]

    def reference_position(self):
        return self[["x_ref", "y_ref", "z_ref"]]

    def to_pandas(self):
        """The log as a ``pandas.DataFrame`` (one column per log column); needs pandas
        (``pip install 'quadmpc[pandas]'``)."""
        try:
            import pandas as pd
        except ImportError:
            raise ImportError("FlightLog.to_pandas needs pandas: pip install 'quadmpc[pandas]'") from None
        return pd.DataFrame(self.data, columns=list(self.columns))

    def to_csv(self, path):
        """Write the log as CSV with one header line (written to a temporary file, then
        renamed, so an interrupted write never leaves a half file under the final name)."""
        path = Path(path)
        tmp = path.with_name(path.name + ".part")
        with open(tmp, "w", newline="") as f:
            f.write(",".join(self.columns) + "\n")
            np.savetxt(f, self.data, delimiter=",", fmt="%.9g")
        tmp.replace(path)


def read_log_csv(path):
    """Load a log written by :meth:`FlightLog.to_csv`."""
    with open(path, newline="") as f:
        header = next(csv.reader(f))
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return FlightLog(data, header)


@dataclass
class FlightResult:
    """The result of one flight.

    Attributes
    ----------
    log : FlightLog
    status : str
        ``"ok"``, or a readable reason the run stopped (e.g. ``"diverged at t=3.215 s:
        speed 104 m/s above 100"``).
    controller : str
    wall_time : float, s
    """

    log: FlightLog
    status: str
    controller: str = ""
    wall_time: float = 0.0

    @property
    def ok(self):
        return self.status == STATUS_OK
