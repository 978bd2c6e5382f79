"""Pickling and deep copies of objects that hold compiled CasADi / C state.

Models, environments, solvers and safety filters hold CasADi ``SX`` symbols, compiled
functions, numpy views into their buffers and ``ctypes`` pointers: none of that can be
pickled, and it need not be — it is all *derived* from the constructor's arguments.
:class:`Rebuildable` pickles an object as

1. the class and the arguments it was constructed with (recorded by ``__new__``), and
2. its **runtime state**: every attribute that is plain data (numbers, strings, numpy
   arrays, random generators, dataclasses and containers of those), and, for attributes
   that are themselves :class:`Rebuildable`, their runtime state (an overlay).

Unpickling (or ``copy.deepcopy``) constructs a fresh object from the arguments — which
rebuilds the compiled parts from the on-disk code cache — and then writes the runtime
state back. Arrays are written **in place** when the rebuilt object has an array of the
same shape and dtype at that attribute, so views into solver buffers and pointers held
by compiled code stay valid. What is lost is only what lives inside compiled objects
(e.g. a QP solver's internal working set): the copy continues with the same iterates
and warm starts, equal to the original up to the QP solver's tolerance.

``copy.copy`` keeps Python's shallow semantics (a new object sharing the attributes).

This is what SB3's ``SubprocVecEnv`` (with ``start_method="spawn"``), checkpointing,
``copy.deepcopy`` and ``multiprocessing`` need from an env or a filter.
"""

from __future__ import annotations

import dataclasses
import enum
from typing import Any

import numpy as np

__all__ = ["Rebuildable"]

_SCALARS = (type(None), bool, int, float, complex, str, bytes, np.generic, enum.Enum, range)


class _Skip:
    """Marker: the attribute is derived (rebuilt by the constructor), not restored."""


_SKIP = _Skip()


@dataclasses.dataclass
class _Overlay:
    """The runtime state of a :class:`Rebuildable` attribute, applied onto the rebuilt one."""

    cls: type
    state: dict[str, Any]


def _is_data(value: Any, depth: int = 0) -> bool:
    """Whether ``value`` is plain data that pickles by value (no compiled state)."""
    if depth > 20:
        return False
    if isinstance(value, _SCALARS):
        return True
    if isinstance(value, np.ndarray):
        return value.dtype != object
    if isinstance(value, np.random.Generator | np.random.BitGenerator):
        return True
    if isinstance(value, tuple | list | set | frozenset):
        return all(_is_data(v, depth + 1) for v in value)
    if isinstance(value, dict):
        return all(_is_data(k, depth + 1) and _is_data(v, depth + 1) for k, v in value.items())
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return all(
            _is_data(getattr(value, f.name), depth + 1) for f in dataclasses.fields(value)
        )
    return False


def _capture(value: Any) -> Any:
    if isinstance(value, Rebuildable):
        return _Overlay(type(value), value._runtime_state())
    if _is_data(value):
        return value
    return _SKIP


def _merge(old: Any, new: Any) -> Any:
    """The value to store for an attribute that was ``old`` after the rebuild and
    ``new`` in the original: arrays are written into ``old`` in place (views into
    compiled buffers stay views), recursively through lists, tuples and dicts of the
    same layout; anything else is replaced."""
    if isinstance(old, np.ndarray) and isinstance(new, np.ndarray):
        if old.shape == new.shape and old.dtype == new.dtype and old.flags.writeable:
            np.copyto(old, new)
            return old
        return new
    if type(old) is type(new) and isinstance(old, list | tuple) and len(old) == len(new):
        merged = [_merge(o, n) for o, n in zip(old, new, strict=True)]
        if isinstance(old, list):
            old[:] = merged
            return old
        return old if all(m is o for m, o in zip(merged, old, strict=True)) else type(old)(merged)
    if type(old) is type(new) and isinstance(old, dict) and old.keys() == new.keys():
        for key in new:
            old[key] = _merge(old[key], new[key])
        return old
    return new


def _apply(obj: Any, state: dict[str, Any]) -> None:
    """Write a captured runtime state onto ``obj`` (arrays in place where possible)."""
    current = obj.__dict__
    for name, value in state.items():
        if isinstance(value, _Overlay):
            target = current.get(name)
            if type(target) is value.cls:
                _apply(target, value.state)
            continue  # no such attribute after the rebuild: it was transient
        current[name] = _merge(current.get(name), value)
    if hasattr(obj, "_after_restore"):
        obj._after_restore()


def _rebuild(cls: type, args: tuple, kwargs: dict) -> Any:
    return cls(*args, **kwargs)


class Rebuildable:
    """Mixin: pickle and deep-copy by reconstruction from the constructor arguments plus
    the runtime state (see the module docstring).

    Subclasses may list attribute names in ``_rebuild_transient`` that must not be
    restored (e.g. a renderer window) and define ``_after_restore()`` to re-derive
    compiled state from restored data (e.g. a randomised plant's parameters).
    """

    _rebuild_transient: tuple[str, ...] = ()

    def __new__(cls, *args: Any, **kwargs: Any) -> Any:
        obj = super().__new__(cls)
        obj.__dict__["_rebuild_args"] = (args, kwargs)
        return obj

    def _runtime_state(self) -> dict[str, Any]:
        skip = {"_rebuild_args", *self._rebuild_transient}
        state = {}
        for name, value in self.__dict__.items():
            if name in skip:
                continue
            captured = _capture(value)
            if captured is not _SKIP:
                state[name] = captured
        return state

    def __reduce__(self) -> tuple:
        try:
            args, kwargs = self.__dict__["_rebuild_args"]
        except KeyError:  # pragma: no cover - constructed without __new__ (impossible)
            raise TypeError(f"{type(self).__name__}: cannot pickle, constructor unknown") from None
        return (_rebuild, (type(self), args, kwargs), self._runtime_state())

    def __setstate__(self, state: dict[str, Any]) -> None:
        _apply(self, state)

    def __copy__(self) -> Any:
        new = object.__new__(type(self))
        new.__dict__.update(self.__dict__)
        return new
