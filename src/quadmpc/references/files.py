"""User waypoints from a CSV file: ``t, x, y, z[, yaw]`` interpolated as in :mod:`.splines`,
or, without a ``t`` column, a path ``x, y, z[, yaw]`` timed at a mean speed (:mod:`.paths`)."""
from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np

from .base import InvalidReferenceError
from .paths import DEFAULT_PATH_SPEED, PathReference
from .splines import WaypointReference

__all__ = ["load_waypoints_csv"]

_CSV_COLUMNS = ("t", "x", "y", "z", "yaw")
_CSV_REQUIRED = ("x", "y", "z")


def load_waypoints_csv(path, speed=None):
    """Read waypoints from a CSV file: time-stamped waypoints, or a path without times.

    The first non-blank line is a header naming the columns ``x, y, z``, optionally ``t``
    and optionally ``yaw``, in any order (case and surrounding spaces ignored); each further
    non-blank line is one waypoint: ``t`` in s, ``x, y, z`` in m (world frame, z up),
    ``yaw`` in rad (0 if the column is absent). Lines starting with ``#`` are comments.

    With a ``t`` column the waypoints are interpolated at their times
    (:class:`WaypointReference`). Without one the file is a path: a minimum-snap trajectory
    through every point at the mean ``speed``, at rest at both ends (:class:`PathReference`).

    Parameters
    ----------
    path : str or os.PathLike
        The CSV file.
    speed : float, optional
        Mean speed of a path, m/s (default :data:`~quadmpc.references.DEFAULT_PATH_SPEED`,
        1 m/s). A file with a ``t`` column has its own timing: giving a speed for it is an error.

    Returns
    -------
    WaypointReference or PathReference

    Raises
    ------
    InvalidReferenceError
        For an unreadable or empty file, a header with a missing, unknown or repeated
        column, a row with the wrong number of fields, a non-numeric, NaN or inf field,
        fewer than 2 rows, times not strictly increasing, two consecutive path points at
        the same position, a bad speed, or a speed given for a timed file. The message is
        one line, ``"<path>[, line <n>]: <what is wrong>"``.
    """
    path = Path(path)

    def fail(line, msg):
        return InvalidReferenceError(f"{path}, line {line}: {msg}")

    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise InvalidReferenceError(f"{path}: cannot read file ({exc.strerror or exc})") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise fail(raw[:exc.start].count(b"\n") + 1, "not UTF-8 text") from None

    columns = None
    rows, lines = [], []
    reader = csv.reader(io.StringIO(text, newline=""))
    try:
        for fields in reader:
            line = reader.line_num
            if (not fields or (len(fields) == 1 and not fields[0].strip())
                    or fields[0].lstrip().startswith("#")):
                continue
            if columns is None:
                columns = [f.strip().lower() for f in fields]
                header_line = line
                for name in columns:
                    if name not in _CSV_COLUMNS:
                        raise fail(line, f"unknown column {name!r} in header, expected "
                                         f"x, y, z and optionally t and yaw")
                    if columns.count(name) > 1:
                        raise fail(line, f"column {name!r} appears twice in header")
                missing = [c for c in _CSV_REQUIRED if c not in columns]
                if missing:
                    raise fail(line, f"header lacks column(s) {', '.join(missing)}")
                continue
            if len(fields) != len(columns):
                raise fail(line, f"expected {len(columns)} fields ({', '.join(columns)}), "
                                 f"found {len(fields)}")
            values = {}
            for name, field in zip(columns, fields):
                try:
                    value = float(field)
                except ValueError:
                    raise fail(line, f"{name} = {field.strip()!r} is not a number") from None
                if not math.isfinite(value):
                    raise fail(line, f"{name} = {field.strip()!r} is not finite")
                values[name] = value
            if "t" in values and rows and values["t"] <= rows[-1][0]:
                raise fail(line, f"time t = {values['t']:g} is not greater than "
                                 f"t = {rows[-1][0]:g} on line {lines[-1]}")
            rows.append([values[c] if c in values else 0.0 for c in _CSV_COLUMNS])
            lines.append(line)
    except csv.Error as exc:
        raise fail(reader.line_num, f"malformed CSV ({exc})") from None

    if columns is None:
        raise fail(1, "empty file, expected a header line 't, x, y, z[, yaw]' or 'x, y, z[, yaw]'")
    if len(rows) < 2:
        raise fail(lines[-1] if lines else header_line,
                   f"need at least 2 waypoint rows, found {len(rows)}")
    data = np.array(rows)
    if "t" in columns:
        if speed is not None:
            raise InvalidReferenceError(f"{path}: has a t column, so its waypoints are timed; "
                                        f"a speed applies only to a path (a file without t)")
        return WaypointReference(data[:, 0], data[:, 1:4], data[:, 4])
    for i in range(1, len(rows)):
        if np.array_equal(data[i, 1:4], data[i - 1, 1:4]):
            raise fail(lines[i], f"path point repeats the previous one (line {lines[i - 1]}); "
                                 f"consecutive points must differ")
    try:
        return PathReference(data[:, 1:4], DEFAULT_PATH_SPEED if speed is None else speed, data[:, 4])
    except InvalidReferenceError as e:
        raise InvalidReferenceError(f"{path}: {e}") from None
