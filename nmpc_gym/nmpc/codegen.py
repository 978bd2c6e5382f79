"""Compiled CasADi functions: ``Function.generate()`` + gcc + ``casadi.external``, cached.

The C source of a function is compiled once with ``gcc -O3 -march=native -fPIC
-shared`` and cached in ``$NMPC_GYM_CACHE`` (default ``~/.cache/nmpc_gym``) under a
hash of the function's serialization, the CasADi version, the compiler flags and the
CPU (because of ``-march=native``). Without a working compiler the CasADi virtual
machine is used instead, with a warning; results are the same either way.
"""

from __future__ import annotations

import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
import time
import warnings
from pathlib import Path

import casadi as ca

__all__ = ["cache_dir", "compile_c_source", "compile_function"]

CFLAGS = ("-O3", "-march=native", "-fPIC", "-shared")


def cache_dir() -> Path:
    """The directory holding compiled functions (``$NMPC_GYM_CACHE`` or ``~/.cache/nmpc_gym``)."""
    root = os.environ.get("NMPC_GYM_CACHE")
    if root:
        return Path(root).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "nmpc_gym"


def _cpu_id() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            lines = [ln for ln in fh if ln.startswith(("model name", "flags"))]
        return "".join(sorted(set(lines)))
    except OSError:
        return platform.processor() + platform.machine()


def compile_function(fun: ca.Function, compiler: str = "gcc") -> tuple[ca.Function, float, bool]:
    """Return a compiled equivalent of ``fun`` (or ``fun`` itself if compiling fails).

    Args:
        fun: the CasADi function (SX or MX) to compile.
        compiler: the C compiler executable.

    Returns:
        ``(function, compile_seconds, compiled)``; ``compile_seconds`` is 0 on a cache
        hit and ``compiled`` is False when the VM fallback is returned.
    """
    key = hashlib.sha256()
    key.update(fun.serialize().encode())
    key.update(ca.__version__.encode())
    key.update(" ".join(CFLAGS).encode())
    key.update(_cpu_id().encode())
    digest = key.hexdigest()[:24]
    name = fun.name()
    folder = cache_dir()
    lib = folder / f"{name}_{digest}.so"
    t0 = time.perf_counter()
    if not lib.exists():
        cc = shutil.which(compiler)
        if cc is None:
            warnings.warn(
                f"nmpc_gym: no C compiler {compiler!r} found; using the CasADi VM for {name!r} "
                "(correct but slower)",
                RuntimeWarning,
                stacklevel=3,
            )
            return fun, 0.0, False
        try:
            folder.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=folder) as tmp:
                src = Path(tmp) / f"{name}.c"
                cg = ca.CodeGenerator(src.name, {"with_header": False})
                cg.add(fun)
                cg.generate(tmp + os.sep)
                out = Path(tmp) / lib.name
                proc = subprocess.run(
                    [cc, *CFLAGS, str(src), "-o", str(out), "-lm"],
                    capture_output=True,
                    text=True,
                    timeout=600,
                )
                if proc.returncode != 0:
                    raise RuntimeError(proc.stderr[-2000:])
                os.replace(out, lib)  # atomic: concurrent processes never see half a file
        except Exception as exc:  # compile failure must not stop a controller
            warnings.warn(
                f"nmpc_gym: compiling {name!r} failed ({exc}); using the CasADi VM instead",
                RuntimeWarning,
                stacklevel=3,
            )
            return fun, 0.0, False
    seconds = time.perf_counter() - t0
    try:
        ext = ca.external(name, str(lib))
    except Exception as exc:
        warnings.warn(
            f"nmpc_gym: loading {lib} failed ({exc}); using the CasADi VM instead",
            RuntimeWarning,
            stacklevel=3,
        )
        return fun, 0.0, False
    return ext, seconds, True


def compile_c_source(
    source: Path, defines: dict[str, int], compiler: str = "gcc"
) -> tuple[Path | None, float]:
    """Compile a hand-written C file of the package to a shared library, cached.

    The cache key hashes the source text, the ``-D`` definitions (problem
    dimensions), the compiler flags and the CPU, exactly like :func:`compile_function`.

    Returns:
        ``(library path or None, compile_seconds)``; ``None`` (with a warning) when
        there is no compiler or compiling fails — callers fall back to numpy.
    """
    text = Path(source).read_text(encoding="utf-8")
    dflags = [f"-D{k}={int(v)}" for k, v in sorted(defines.items())]
    key = hashlib.sha256()
    key.update(text.encode())
    key.update(" ".join(CFLAGS + tuple(dflags)).encode())
    key.update(_cpu_id().encode())
    digest = key.hexdigest()[:24]
    folder = cache_dir()
    lib = folder / f"{Path(source).stem}_{digest}.so"
    t0 = time.perf_counter()
    if lib.exists():
        return lib, 0.0
    cc = shutil.which(compiler)
    if cc is None:
        warnings.warn(
            f"nmpc_gym: no C compiler {compiler!r} found; "
            f"using numpy instead of {Path(source).name}",
            RuntimeWarning,
            stacklevel=3,
        )
        return None, 0.0
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=folder) as tmp:
            out = Path(tmp) / lib.name
            proc = subprocess.run(
                [cc, *CFLAGS, *dflags, str(source), "-o", str(out), "-lm"],
                capture_output=True,
                text=True,
                timeout=120,
            )
            if proc.returncode != 0:
                raise RuntimeError(proc.stderr[-2000:])
            os.replace(out, lib)
    except Exception as exc:
        warnings.warn(
            f"nmpc_gym: compiling {Path(source).name} failed ({exc}); using numpy instead",
            RuntimeWarning,
            stacklevel=3,
        )
        return None, 0.0
    return lib, time.perf_counter() - t0
