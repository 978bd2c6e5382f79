"""Compiled CasADi functions and C kernels: re-exported from :mod:`nmpc_gym._codegen`.

The package has one compile-and-cache helper (flags, compiler, cache folder, atomic
writes, verification of cached objects); see :mod:`nmpc_gym._codegen`.
:func:`compile_function_lib` also returns the shared object's path, so the C kernel
can call the generated function directly (:class:`~nmpc_gym.nmpc.condensing.CasadiEntry`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import casadi as ca

from nmpc_gym._codegen import cache_dir, compile_c_source, compile_function, compile_shared

__all__ = ["cache_dir", "compile_c_source", "compile_function", "compile_function_lib"]


def compile_function_lib(
    fun: ca.Function, compiler: str | None = None
) -> tuple[Any, float, bool, Path | None]:
    """:func:`compile_function` plus the path of the verified shared object (or None).

    Returns ``(function, compile_seconds, compiled, library)``; ``library`` is None
    whenever ``function`` is not the compiled one (compiling off or failed).
    """
    lib, seconds = compile_shared(fun, cc=compiler, stacklevel=3)
    if lib is None:
        return fun, 0.0, False, None
    try:
        return ca.external(fun.name(), str(lib)), seconds, True, lib
    except Exception:  # casadi raises RuntimeError: let compile_function discard and warn
        f, s, ok = compile_function(fun, compiler)
        return f, s, ok, None
