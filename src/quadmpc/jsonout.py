"""Strict JSON for every document quadmpc writes.

JSON has no NaN and no infinity. ``json.dumps`` writes them as ``NaN`` and ``Infinity`` by
default, and strict parsers (JavaScript's ``JSON.parse``, ``jq``) reject the whole document. Every
writer goes through :func:`dumps`: non-finite numbers become ``null`` (the writer puts the reason
beside them where there is one) and ``allow_nan=False`` makes a NaN that slips through an error,
not a broken file.
"""
from __future__ import annotations

import json
import math

__all__ = ["plain", "dumps"]


def plain(x):
    """``x`` as JSON's own types: dicts (string keys), lists, str, int, float, bool, None.

    Numpy arrays and scalars become lists and Python numbers; NaN and infinities become None.
    Anything else raises TypeError (a writer decides how to show its own objects). Numpy is not
    imported here: ``quadmpc --help`` imports neither numpy nor the library.
    """
    if isinstance(x, dict):
        return {str(k): plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [plain(v) for v in x]
    if type(x).__module__ == "numpy" and hasattr(x, "tolist"):   # arrays and numpy scalars
        return plain(x.tolist())
    if isinstance(x, bool):
        return x
    if isinstance(x, int):
        return int(x)
    if isinstance(x, float):
        x = float(x)
        return x if math.isfinite(x) else None
    if x is None or isinstance(x, str):
        return x
    raise TypeError(f"{type(x).__name__} is not a JSON value: {x!r}")


def dumps(obj, **kwargs):
    """``json.dumps(plain(obj), allow_nan=False, **kwargs)``: strict JSON text."""
    return json.dumps(plain(obj), allow_nan=False, **kwargs)

