"""Strict JSON for every file the package writes: NaN and infinities become ``null``.

``json.dumps`` writes ``NaN`` / ``Infinity`` by default, which is not JSON (RFC 8259) and
which strict parsers (``jq``, JavaScript, ``json.loads(..., parse_constant=...)``)
reject. :func:`dumps` converts numpy scalars and arrays, paths and non-finite floats
first (missing values are ``null``) and then serialises with ``allow_nan=False``, so a
value that slipped through raises instead of producing an invalid file.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["dumps", "jsonable"]


def jsonable(obj: Any) -> Any:
    """Numpy scalars/arrays, tuples, paths and non-finite floats made JSON-safe.

    >>> jsonable({"a": float("nan"), "b": np.arange(2), "c": (np.float32(1.5), None)})
    {'a': None, 'b': [0, 1], 'c': [1.5, None]}
    """
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer, int)):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, Path):
        return str(obj)
    return obj if obj is None or isinstance(obj, str) else str(obj)


def dumps(obj: Any, indent: int | None = 2, **kwargs: Any) -> str:
    """``json.dumps`` of :func:`jsonable` ``(obj)`` with ``allow_nan=False``.

    >>> dumps({"x": float("inf"), "y": [1.0, float("nan")]}, indent=None)
    '{"x": null, "y": [1.0, null]}'
    """
    return json.dumps(jsonable(obj), indent=indent, allow_nan=False, **kwargs)
