"""Argument validation shared by every public entry point (a leaf module: numpy only).

The contract (README "Guarantees"): a bad argument raises **before any state changes**

* ``TypeError`` when the value has the wrong type (a string where a number is expected,
  ``None`` where it is not allowed, a mapping where a sequence is expected, ...);
* ``ValueError`` when the type is right but the value is not (non-finite, out of its
  range, wrong shape, unknown option),

and the message names the argument, the accepted range and the value received, e.g.
``PendubotEnv: dt must be a finite number in [1e-06, 10], got inf``.

Callers validate everything first and only then assign (validate-then-mutate), so an
object that rejected a call is as usable as before it.

>>> as_finite_float("dt", 0.02, 1e-6, 10.0, where="PendubotEnv")
0.02
>>> as_int("substeps", 10**6, 1, 10_000, where="PendubotEnv")
Traceback (most recent call last):
...
ValueError: PendubotEnv: substeps must be an integer in [1, 10000], got 1000000
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

__all__ = [
    "as_bool",
    "as_choice",
    "as_finite_float",
    "as_int",
    "as_mapping",
    "as_vector",
    "check_options",
    "fmt_range",
]

_REAL_KINDS = "biuf"


def _prefix(where: str) -> str:
    return f"{where}: " if where else ""


def _short(value: Any, limit: int = 80) -> str:
    r = repr(value)
    return r if len(r) <= limit else r[: limit - 3] + "..."


def fmt_range(lo: float, hi: float, lo_open: bool = False, hi_open: bool = False) -> str:
    """``[lo, hi]`` with ``(`` / ``)`` for open ends (``-inf`` / ``inf`` always open)."""
    left = "(" if lo_open or lo == -math.inf else "["
    right = ")" if hi_open or hi == math.inf else "]"
    return f"{left}{lo:g}, {hi:g}{right}"


def _is_real_scalar(value: Any) -> bool:
    if isinstance(value, bool | np.bool_):
        return False
    if isinstance(value, numbers.Real):
        return True
    return isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind in "iuf"


def as_finite_float(
    name: str,
    value: Any,
    lo: float = -math.inf,
    hi: float = math.inf,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
    where: str = "",
) -> float:
    """``value`` as a finite Python float in the range ``lo .. hi``.

    Raises:
        TypeError: if ``value`` is not a real number (``bool``, ``str``, ``None``,
            complex, arrays of more than 0 dimensions, ...).
        ValueError: if it is non-finite, too large for a float, or out of the range.
    """
    rng = fmt_range(lo, hi, lo_open, hi_open)
    if not _is_real_scalar(value):
        raise TypeError(
            f"{_prefix(where)}{name} must be a real number in {rng}, "
            f"got {_short(value)} ({type(value).__name__})"
        )
    try:
        v = float(value)
    except OverflowError:
        v = math.inf if value > 0 else -math.inf
    if not math.isfinite(v) or v < lo or v > hi or (lo_open and v == lo) or (hi_open and v == hi):
        raise ValueError(
            f"{_prefix(where)}{name} must be a finite number in {rng}, got {_short(value)}"
        )
    return v + 0.0  # -0.0 -> 0.0


def as_int(name: str, value: Any, lo: int, hi: int, *, where: str = "") -> int:
    """``value`` as a Python int in ``[lo, hi]`` (integral floats such as ``10.0`` accepted).

    Raises:
        TypeError: for a non-number (``bool``, ``str``, ``None``, ...).
        ValueError: for a non-integral, non-finite or out-of-range number.
    """
    rng = f"[{lo}, {hi}]"
    if not _is_real_scalar(value):
        raise TypeError(
            f"{_prefix(where)}{name} must be an integer in {rng}, "
            f"got {_short(value)} ({type(value).__name__})"
        )
    if isinstance(value, numbers.Integral) or (
        isinstance(value, np.ndarray) and value.dtype.kind in "iu"
    ):
        iv = int(value)
    else:
        fv = float(value)
        if not math.isfinite(fv) or fv != math.floor(fv):
            raise ValueError(
                f"{_prefix(where)}{name} must be an integer in {rng}, got {_short(value)}"
            )
        iv = int(fv)
    if iv < lo or iv > hi:
        raise ValueError(f"{_prefix(where)}{name} must be an integer in {rng}, got {_short(value)}")
    return iv


def as_bool(name: str, value: Any, *, where: str = "") -> bool:
    """``value`` as a bool (``True``/``False``/numpy bools only; ``TypeError`` otherwise)."""
    if isinstance(value, bool | np.bool_):
        return bool(value)
    raise TypeError(f"{_prefix(where)}{name} must be True or False, got {_short(value)}")


def as_vector(
    name: str,
    value: Any,
    n: int | None = None,
    lo: float | np.ndarray = -math.inf,
    hi: float | np.ndarray = math.inf,
    *,
    allow_inf: bool = False,
    allow_nan: bool = False,
    broadcast: bool = False,
    where: str = "",
    labels: Iterable[str] | None = None,
) -> np.ndarray:
    """``value`` as a new float64 array of shape ``(n,)`` with ``lo <= v <= hi`` elementwise.

    Singleton axes around the ``n`` entries (``(1, n)``, ``(n, 1)``) are accepted; with
    ``broadcast`` a scalar fills all ``n`` entries. ``n=None`` accepts any length >= 1.
    ``allow_inf`` accepts infinities, ``allow_nan`` NaN and infinities (callers that
    handle non-finite values themselves, e.g. a solver's fallback).
    ``labels`` (one per entry) name the offending entry in range errors.

    Raises:
        TypeError: for a string, bytes, a mapping, ``None``, a set or non-numeric entries.
        ValueError: for a wrong shape, ragged nesting, NaN, infinities (unless
            ``allow_inf``), numbers too large for a float, or entries out of range.
    """
    if (  # fast path (control loops): an exact-shape float64 vector without range limits
        type(value) is np.ndarray
        and value.dtype == np.float64
        and value.ndim == 1
        and (n is None or value.shape[0] == n)
        and value.size >= 1
        and type(lo) is float
        and type(hi) is float
        and lo == -math.inf
        and hi == math.inf
        and (allow_nan or (not np.isnan(value).any() if allow_inf else np.isfinite(value).all()))
    ):
        return value.copy()
    pre = _prefix(where)
    shape_s = f"({n},)" if n is not None else "(n,)"
    if value is None or isinstance(value, str | bytes | Mapping | set | frozenset):
        raise TypeError(
            f"{pre}{name} must be a sequence of {n if n is not None else 'n'} numbers "
            f"(shape {shape_s}), got {_short(value)} ({type(value).__name__})"
        )
    try:
        raw = np.asarray(value)
    except (ValueError, TypeError) as exc:  # ragged nesting
        raise ValueError(f"{pre}{name} must have shape {shape_s}, got {_short(value)}") from exc
    if raw.dtype.kind == "O":
        try:
            arr = np.array([float(v) for v in raw.ravel().tolist()]).reshape(raw.shape)
        except OverflowError as exc:
            raise ValueError(
                f"{pre}{name} has an entry too large for a float: {_short(value)}"
            ) from exc
        except (TypeError, ValueError) as exc:
            raise TypeError(f"{pre}{name} must contain numbers only, got {_short(value)}") from exc
    elif raw.dtype.kind in _REAL_KINDS:
        if raw.dtype.kind == "b":
            raise TypeError(f"{pre}{name} must contain numbers, not booleans, got {_short(value)}")
        arr = raw.astype(np.float64)
    else:
        raise TypeError(
            f"{pre}{name} must contain real numbers, got {_short(value)} (dtype {raw.dtype})"
        )
    if broadcast and arr.ndim == 0 and n is not None:
        arr = np.full(n, float(arr))
    core = [d for d in arr.shape if d != 1]  # singleton axes around the entries are fine
    ok = len(core) <= 1 and (arr.size >= 1 if n is None else arr.size == n)
    if not ok:
        raise ValueError(f"{pre}{name} must have shape {shape_s}, got shape {arr.shape}")
    arr = arr.reshape(-1).copy()
    if allow_nan:
        bad = np.zeros(arr.shape, dtype=bool)
    else:
        bad = np.isnan(arr) if allow_inf else ~np.isfinite(arr)
    if bad.any():
        what = "must not contain NaN" if allow_inf else "must be finite"
        raise ValueError(f"{pre}{name} {what}, got {_short(arr.tolist())}")
    lo_a = np.broadcast_to(np.asarray(lo, dtype=np.float64), arr.shape)
    hi_a = np.broadcast_to(np.asarray(hi, dtype=np.float64), arr.shape)
    out = (arr < lo_a) | (arr > hi_a)
    if out.any():
        i = int(np.argmax(out))
        lab = list(labels)[i] if labels is not None else f"{name}[{i}]"
        raise ValueError(
            f"{pre}{name}: entry {lab} = {arr[i]:.6g} is outside its valid range "
            f"{fmt_range(float(lo_a[i]), float(hi_a[i]))}"
        )
    return arr


def as_mapping(
    name: str, value: Any, *, where: str = "", allow_none: bool = True
) -> dict[str, Any]:
    """``value`` as a new dict (``None`` -> ``{}`` if ``allow_none``); keys must be strings.

    Raises:
        TypeError: for anything but a mapping with string keys.
    """
    if value is None and allow_none:
        return {}
    if not isinstance(value, Mapping):
        raise TypeError(
            f"{_prefix(where)}{name} must be a mapping (dict), got {_short(value)} "
            f"({type(value).__name__})"
        )
    bad = [k for k in value if not isinstance(k, str)]
    if bad:
        raise TypeError(f"{_prefix(where)}{name}: keys must be strings, got {_short(bad)}")
    return dict(value)


def check_options(
    name: str, value: Any, known: Iterable[str], *, where: str = ""
) -> dict[str, Any]:
    """An options mapping (``None`` -> ``{}``) whose keys are all in ``known``.

    Raises:
        TypeError: if ``value`` is not a mapping with string keys.
        ValueError: naming the unknown keys and the known ones.
    """
    opts = as_mapping(name, value, where=where)
    known = list(known)
    unknown = sorted(set(opts) - set(known))
    if unknown:
        raise ValueError(
            f"{_prefix(where)}{name}: unknown option(s) {unknown}; known: {sorted(known)}"
        )
    return opts


def as_choice(name: str, value: Any, choices: Iterable[Any], *, where: str = "") -> Any:
    """``value`` if it is one of ``choices`` (compared with ``==`` among same-type values).

    Raises:
        TypeError: if ``value`` has another type than every choice.
        ValueError: if it has a choice's type but is none of them.
    """
    choices = list(choices)
    types = {type(c) for c in choices}
    if type(value) not in types:
        raise TypeError(f"{_prefix(where)}{name} must be one of {choices}, got {_short(value)}")
    if value not in choices:
        raise ValueError(f"{_prefix(where)}{name} must be one of {choices}, got {_short(value)}")
    return value
