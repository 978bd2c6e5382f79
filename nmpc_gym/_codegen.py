"""Compiled code: one compile-and-cache helper for every shared object of the package.

Three kinds of C are compiled at run time, all through :func:`compile_shared`:

* CasADi functions (the RTI preparation, policy rollouts): ``Function`` -> C via
  ``casadi.CodeGenerator`` -> shared object -> ``casadi.external``
  (:func:`compile_function`);
* hand-written C files of the package with ``-D`` definitions (the condensing kernel
  ``nmpc/condense_kernel.c``), loaded with ``ctypes`` (:func:`compile_c_source`).

Cache: ``$NMPC_GYM_CACHE``, else ``$XDG_CACHE_HOME/nmpc_gym``, else
``~/.cache/nmpc_gym`` (:func:`cache_dir`). A library is named
``<name>_<key>.so`` where the key is the sha256 of the source (C text or function
serialization), the CasADi version, the compiler, the flags, the ``-D`` definitions
and the CPU (:func:`cpu_id`, because of ``-march=native``).

Flags: ``-O3 -march=native -fPIC -shared`` (``$NMPC_GYM_CFLAGS`` replaces them; ``-fPIC
-shared`` are always added). Compiler: ``$CC``, else ``gcc``, else ``cc``.
``NMPC_GYM_NO_CODEGEN=1`` disables compiling everywhere (callers take their fallback).

Writes are atomic: the library is built in a temporary folder inside the cache, its
sha256 written to a sidecar ``<lib>.sha256``, then both are moved in with
``os.replace``, the sidecar last. Before a cached library is loaded the sidecar is
checked against the file's hash (once per process and file): a truncated or
corrupted library (which would kill the process with SIGBUS or SIGILL when loaded)
is deleted and rebuilt.

Failures (no compiler, compile error, load error) give one ``RuntimeWarning`` and the
caller's fallback (``None`` / the CasADi VM), unless ``on_error="raise"``.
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
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import casadi as ca

__all__ = [
    "DEFAULT_CFLAGS",
    "cache_dir",
    "cflags",
    "codegen_disabled",
    "compile_c_source",
    "compile_function",
    "compile_shared",
    "compiler",
    "cpu_id",
]

#: Flags of every compiled object (``$NMPC_GYM_CFLAGS`` replaces them).
DEFAULT_CFLAGS = ("-O3", "-march=native", "-fPIC", "-shared")
_TMP_PREFIX = ".tmp-"
_STALE_TMP_SECONDS = 24 * 3600.0
OnError = Literal["warn", "raise"]

#: Libraries whose hash matched their sidecar in this process: path -> stat signature.
_verified: dict[Path, tuple[int, int, int]] = {}


def cache_dir() -> Path:
    """The cache: ``$NMPC_GYM_CACHE``, ``$XDG_CACHE_HOME/nmpc_gym`` or ``~/.cache/nmpc_gym``."""
    root = os.environ.get("NMPC_GYM_CACHE")
    if root:
        return Path(root).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg).expanduser() if xdg else Path.home() / ".cache") / "nmpc_gym"


def codegen_disabled() -> bool:
    """Whether ``NMPC_GYM_NO_CODEGEN`` is set (to anything but ``""``/``0``)."""
    return os.environ.get("NMPC_GYM_NO_CODEGEN", "").strip() not in ("", "0")


def cflags() -> tuple[str, ...]:
    """The compiler flags: :data:`DEFAULT_CFLAGS` or ``$NMPC_GYM_CFLAGS`` (+ ``-fPIC -shared``)."""
    env = os.environ.get("NMPC_GYM_CFLAGS", "").split()
    if not env:
        return DEFAULT_CFLAGS
    return tuple(env) + tuple(f for f in ("-fPIC", "-shared") if f not in env)


def compiler(name: str | None = None) -> str | None:
    """Absolute path of the C compiler (``name``, else ``$CC``, else gcc, else cc), or None."""
    if name is not None:
        return shutil.which(name)
    if os.environ.get("CC"):
        return shutil.which(os.environ["CC"])
    return shutil.which("gcc") or shutil.which("cc")


def cpu_id() -> str:
    """The CPU model and a hash of its feature flags, e.g. ``"Intel(R) Xeon(R) [flags 1a2b3c4d]"``.

    Part of the cache key (the objects are built with ``-march=native``) and of the
    experiments' environment record.
    """
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            lines = fh.readlines()
    except OSError:
        lines = []
    models = sorted({ln.split(":", 1)[1].strip() for ln in lines if ln.startswith("model name")})
    flags = sorted({ln.split(":", 1)[1].strip() for ln in lines if ln.startswith("flags")})
    model = " / ".join(models) or platform.processor() or platform.machine() or "unknown"
    if not flags:
        return f"{model} ({platform.machine()})"
    return f"{model} [flags {hashlib.sha256(chr(10).join(flags).encode()).hexdigest()[:8]}]"


# ------------------------------------------------------------------ cache entries
def _sidecar(lib: Path) -> Path:
    return lib.with_name(lib.name + ".sha256")


def _file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _signature(st: os.stat_result) -> tuple[int, int, int]:
    return (st.st_ino, st.st_size, st.st_mtime_ns)


def _discard(lib: Path) -> None:
    _verified.pop(lib, None)
    for p in (lib, _sidecar(lib)):
        try:
            p.unlink()
        except FileNotFoundError:
            pass


def _cached(lib: Path) -> bool:
    """Whether ``lib`` is in the cache and intact; an entry failing the check is deleted.

    Hashes the file once per process (memoised by inode, size and mtime).
    """
    try:
        sig = _signature(lib.stat())
    except OSError:
        return False
    if _verified.get(lib) == sig and _sidecar(lib).exists():
        return True
    try:
        expected = _sidecar(lib).read_text(encoding="ascii").strip()
        ok = expected == _file_sha256(lib)
    except (OSError, UnicodeDecodeError):
        ok = False
    if not ok:  # truncated, corrupted or half-written: rebuild
        _discard(lib)
        return False
    _verified[lib] = sig
    return True


def _remove_stale_tmp(folder: Path) -> None:
    """Temporary folders left by killed processes (SIGKILL skips the cleanup)."""
    now = time.time()
    for p in folder.glob(_TMP_PREFIX + "*"):
        try:
            if now - p.stat().st_mtime > _STALE_TMP_SECONDS:
                shutil.rmtree(p, ignore_errors=True)
        except OSError:
            pass


def _fail(msg: str, on_error: OnError, exc_type: type[Exception], stacklevel: int) -> None:
    if on_error == "raise":
        raise exc_type(msg)
    warnings.warn(msg, RuntimeWarning, stacklevel=stacklevel + 1)


# ------------------------------------------------------------------ the compiler
def compile_shared(
    source: ca.Function | str | Path,
    defines: Mapping[str, int | float | str] | None = None,
    *,
    name: str | None = None,
    cc: str | None = None,
    on_error: OnError = "warn",
    stacklevel: int = 2,
) -> tuple[Path | None, float]:
    """Compile a CasADi ``Function`` or a C file (with ``-D`` defines) into the cache.

    Args:
        source: a CasADi function (its C is generated with ``casadi.CodeGenerator``)
            or the path of a C source file.
        defines: ``-DNAME=value`` definitions (e.g. problem dimensions).
        name: stem of the library name (default: the function's name or the file's
            stem).
        cc: compiler executable (default: ``$CC``, else gcc, else cc).
        on_error: ``"warn"``: return ``(None, 0.0)`` with one ``RuntimeWarning`` when
            compiling is disabled or fails; ``"raise"``: raise ``OSError`` (disabled,
            no compiler) or ``RuntimeError`` (the compiler failed).
        stacklevel: of the warning, counted from the caller of this function.

    Returns:
        ``(path of the verified shared object or None, compile_seconds)``;
        ``compile_seconds`` is 0.0 on a cache hit.
    """
    is_fun = isinstance(source, ca.Function)
    if is_fun:
        stem = name or source.name()
        label = repr(source.name())
    else:
        stem = name or Path(source).stem
        label = Path(source).name
    if codegen_disabled():
        if on_error == "raise":
            raise OSError(f"nmpc_gym: compiling {label} is disabled (NMPC_GYM_NO_CODEGEN=1)")
        return None, 0.0
    path = compiler(cc)
    if path is None:
        want = cc or os.environ.get("CC") or "gcc/cc"
        msg = f"nmpc_gym: no C compiler {want!r} found for {label}; using the slower fallback"
        _fail(msg, on_error, OSError, stacklevel)
        return None, 0.0
    flags = cflags()
    dflags = [f"-D{k}={v}" for k, v in sorted((defines or {}).items())]
    text = source.serialize() if is_fun else Path(source).read_text(encoding="utf-8")
    key = hashlib.sha256()
    for part in ("function" if is_fun else "c", text, ca.__version__, path, *flags, *dflags):
        key.update(part.encode() + b"\0")
    key.update(cpu_id().encode())
    folder = cache_dir()
    lib = folder / f"{stem}_{key.hexdigest()[:24]}.so"
    if _cached(lib):
        return lib, 0.0

    t0 = time.perf_counter()
    tmp: str | None = None
    try:
        folder.mkdir(parents=True, exist_ok=True)
        _remove_stale_tmp(folder)
        tmp = tempfile.mkdtemp(prefix=_TMP_PREFIX, dir=folder)
        if is_fun:
            src = f"{stem}.c"
            gen = ca.CodeGenerator(src, {"with_header": False})
            gen.add(source)
            gen.generate(tmp + os.sep)
        else:
            src = str(Path(source).resolve())
        # relative names inside the temporary folder: the object does not depend on it
        proc = subprocess.run(
            [path, *flags, *dflags, src, "-o", lib.name, "-lm"],
            cwd=tmp,
            capture_output=True,
            text=True,
            timeout=600,
        )
        if proc.returncode != 0:
            raise RuntimeError(proc.stderr.strip()[-2000:] or f"exit code {proc.returncode}")
        out = Path(tmp) / lib.name
        digest = _file_sha256(out)
        Path(tmp, lib.name + ".sha256").write_text(digest + "\n", encoding="ascii")
        os.replace(out, lib)
        os.replace(Path(tmp, lib.name + ".sha256"), _sidecar(lib))  # last: marks it valid
        _verified[lib] = _signature(lib.stat())
    except (OSError, RuntimeError, subprocess.SubprocessError) as exc:
        msg = f"nmpc_gym: compiling {label} failed ({exc}); using the slower fallback"
        _fail(msg, on_error, RuntimeError, stacklevel)
        return None, 0.0
    finally:  # also on KeyboardInterrupt
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    return lib, time.perf_counter() - t0


# ------------------------------------------------------------------ the two callers
def compile_function(
    fun: ca.Function, compiler: str | None = None, *, on_error: OnError = "warn"
) -> tuple[Any, float, bool]:
    """A compiled equivalent of ``fun`` (or ``fun`` itself if compiling is off or fails).

    Args:
        fun: the CasADi function (SX or MX) to compile.
        compiler: the C compiler executable (default: ``$CC``, else gcc, else cc).
        on_error: ``"warn"`` (fall back to ``fun``, one ``RuntimeWarning``) or
            ``"raise"`` (see :func:`compile_shared`).

    Returns:
        ``(function, compile_seconds, compiled)``; ``compile_seconds`` is 0 on a cache
        hit and ``compiled`` is False when ``fun`` itself (the CasADi VM) is returned.
    """
    lib, seconds = compile_shared(fun, cc=compiler, on_error=on_error, stacklevel=3)
    if lib is None:
        return fun, 0.0, False
    try:
        return ca.external(fun.name(), str(lib)), seconds, True
    except Exception as exc:  # casadi raises RuntimeError; never stop a controller
        _discard(lib)
        _fail(f"nmpc_gym: loading {lib} failed ({exc})", on_error, RuntimeError, 2)
        return fun, 0.0, False


def compile_c_source(
    source: str | Path,
    defines: Mapping[str, int | float | str],
    compiler: str | None = None,
    *,
    on_error: OnError = "warn",
) -> tuple[Path | None, float]:
    """Compile a C file of the package with ``-D`` definitions (cached, verified).

    Returns:
        ``(library path or None, compile_seconds)``; ``None`` (with a warning) when
        compiling fails and ``None`` silently when it is disabled — callers load the
        library with ``ctypes`` or fall back to numpy.
    """
    return compile_shared(source, defines, cc=compiler, on_error=on_error, stacklevel=3)
