"""Compiled CasADi functions and C kernels: re-exported from :mod:`nmpc_gym._codegen`.

The package has one compile-and-cache helper (flags, compiler, cache folder, atomic
writes, verification of cached objects); see :mod:`nmpc_gym._codegen`.
"""

from __future__ import annotations

from nmpc_gym._codegen import cache_dir, compile_c_source, compile_function

__all__ = ["cache_dir", "compile_c_source", "compile_function"]
