"""User waypoints from a CSV file (``t, x, y, z[, yaw]``), interpolated as in :mod:`.splines`."""
from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np

from .base import InvalidReferenceError
from .splines import WaypointReference

__all__ = ["load_waypoints_csv"]

_CSV_COLUMNS = ("t", "x", "y", "z", "yaw")
_CSV_REQUIRED = ("t", "x", "y", "z")


def load_waypoints_csv(path) -> WaypointReference:
    """Read time-stamped waypoints from a CSV file.

    The first non-blank line is a header naming the columns ``t, x, y, z`` and
    optionally ``yaw`` in any order (case and surrounding spaces ignored); each further
    non-blank line is one waypoint: ``t`` in s, ``x, y, z`` in m (world frame, z up),
    ``yaw`` in rad (0 if the column is absent). Lines starting with ``#`` are comments.

    Parameters
    ----------
    path : str or os.PathLike
        The CSV file.

    Returns
    -------
    WaypointReference

    Raises
    ------
    InvalidReferenceError
        For an unreadable or empty file, a header with a missing, unknown or repeated
        column, a row with the wrong number of fields, a non-numeric, NaN or inf field,
        fewer than 2 rows, or times not strictly increasing. The message is one line,
        ``"<path>, line <n>: <what is wrong>"``.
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
                                         f"t, x, y, z and optionally yaw")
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
            if rows and values["t"] <= rows[-1][0]:
                raise fail(line, f"time t = {values['t']:g} is not greater than "
                                 f"t = {rows[-1][0]:g} on line {lines[-1]}")
            rows.append([values[c] if c in values else 0.0 for c in _CSV_COLUMNS])
            lines.append(line)
    except csv.Error as exc:
        raise fail(reader.line_num, f"malformed CSV ({exc})") from None

    if columns is None:
        raise fail(1, "empty file, expected a header line 't, x, y, z[, yaw]'")
    if len(rows) < 2:
        raise fail(lines[-1] if lines else header_line,
                   f"need at least 2 waypoint rows, found {len(rows)}")
    data = np.array(rows)
    return WaypointReference(data[:, 0], data[:, 1:4], data[:, 4])
