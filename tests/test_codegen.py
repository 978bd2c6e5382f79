"""The compile-and-cache helper :mod:`nmpc_gym._codegen` and its three callers."""

from __future__ import annotations

import ctypes
import hashlib
import json
import os
import signal
import struct
import subprocess
import sys
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from nmpc_gym import _codegen
from nmpc_gym._codegen import (
    DEFAULT_CFLAGS,
    cache_dir,
    cflags,
    compile_c_source,
    compile_function,
    compile_shared,
    cpu_id,
)

ROOT = Path(__file__).resolve().parents[1]
X_TEST = [0.3, -1.2, 2.5]

# the same function in this process and in the subprocesses (same cache key)
FUN_SRC = """
import casadi as ca
x = ca.SX.sym("x", 3)
FUN = ca.Function("nmpc_gym_test_fun", [x], [ca.sin(x) * x**2 + ca.sum1(x) * ca.exp(-x)])
"""

C_SRC = """
double scaled(double x) { return SCALE * x + OFFSET; }
int dims(void) { return NX * 100 + NU; }
"""


def make_fun() -> ca.Function:
    ns: dict = {}
    exec(FUN_SRC, ns)
    return ns["FUN"]


def vm_value() -> np.ndarray:
    return make_fun()(X_TEST).full().ravel()


@pytest.fixture
def cache(tmp_path, monkeypatch) -> Path:
    """A private, empty cache; compiling enabled with the default compiler and flags."""
    d = tmp_path / "cache"
    monkeypatch.setenv("NMPC_GYM_CACHE", str(d))
    for var in ("NMPC_GYM_NO_CODEGEN", "NMPC_GYM_CFLAGS", "CC"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setattr(_codegen, "_verified", {})
    if _codegen.compiler() is None:
        pytest.skip("no C compiler")
    return d


def entries(d: Path) -> list[str]:
    return sorted(p.name for p in d.iterdir()) if d.exists() else []


def c_file(tmp_path: Path, text: str = C_SRC, name: str = "kern.c") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


# ------------------------------------------------------------------ configuration
def test_cache_dir_resolution(tmp_path, monkeypatch):
    monkeypatch.setenv("NMPC_GYM_CACHE", str(tmp_path / "a"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "x"))
    assert cache_dir() == tmp_path / "a"
    monkeypatch.delenv("NMPC_GYM_CACHE")
    assert cache_dir() == tmp_path / "x" / "nmpc_gym"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "h"))
    assert cache_dir() == tmp_path / "h" / ".cache" / "nmpc_gym"
    # the deprecated module re-exports the helper
    from nmpc_gym.nmpc import codegen

    assert codegen.compile_function is compile_function and codegen.cache_dir is cache_dir


def test_cflags_default_and_override(monkeypatch):
    monkeypatch.delenv("NMPC_GYM_CFLAGS", raising=False)
    assert cflags() == DEFAULT_CFLAGS == ("-O3", "-march=native", "-fPIC", "-shared")
    monkeypatch.setenv("NMPC_GYM_CFLAGS", "-O1 -g")
    assert cflags() == ("-O1", "-g", "-fPIC", "-shared")


def test_compiler_resolution(monkeypatch):
    monkeypatch.setenv("CC", "no-such-cc")
    assert _codegen.compiler() is None
    monkeypatch.delenv("CC")
    found = _codegen.compiler()
    assert found is None or Path(found).name in ("gcc", "cc") or "gcc" in found


def test_cpu_id_is_stable_and_in_environment_info():
    from nmpc_gym.experiments.common import environment_info
    from nmpc_gym.nmpc.qp import daqp_available

    info = environment_info()
    assert cpu_id() == cpu_id() == info["cpu"] and cpu_id()
    assert info["daqp"] is daqp_available()


# ------------------------------------------------------------------ CasADi functions
def test_compile_function_matches_vm_and_hits_cache(cache):
    fun = make_fun()
    g, secs, ok = compile_function(fun)
    assert ok and secs > 0 and isinstance(g, ca.Function)
    np.testing.assert_allclose(g(X_TEST).full().ravel(), vm_value(), rtol=1e-14, atol=1e-14)
    libs = [p for p in cache.iterdir() if p.suffix == ".so"]
    assert len(libs) == 1 and libs[0].name.startswith("nmpc_gym_test_fun_")
    assert entries(cache) == [libs[0].name, libs[0].name + ".sha256"]  # no temp dirs
    side = (cache / (libs[0].name + ".sha256")).read_text().strip()
    assert side == hashlib.sha256(libs[0].read_bytes()).hexdigest()
    g2, secs2, ok2 = compile_function(make_fun())  # a new but identical function
    assert ok2 and secs2 == 0.0
    np.testing.assert_allclose(g2(X_TEST).full().ravel(), vm_value(), rtol=1e-14, atol=1e-14)


def test_cached_library_hashed_once_per_process(cache, monkeypatch):
    calls = []
    real = _codegen._file_sha256

    def counting(path):
        calls.append(path)
        return real(path)

    monkeypatch.setattr(_codegen, "_file_sha256", counting)
    compile_function(make_fun())
    assert len(calls) == 1  # the new library, hashed for its sidecar
    for _ in range(3):
        assert compile_function(make_fun())[1] == 0.0
    assert len(calls) == 1  # memoised
    monkeypatch.setattr(_codegen, "_verified", {})  # "a fresh process"
    assert compile_function(make_fun())[1] == 0.0
    assert len(calls) == 2


def test_cflags_and_defines_enter_the_key(cache, tmp_path, monkeypatch):
    src = c_file(tmp_path)
    a, _ = compile_c_source(src, {"SCALE": 2, "OFFSET": 1, "NX": 4, "NU": 1})
    b, _ = compile_c_source(src, {"SCALE": 3, "OFFSET": 1, "NX": 4, "NU": 1})
    monkeypatch.setenv("NMPC_GYM_CFLAGS", "-O1")
    c, _ = compile_c_source(src, {"SCALE": 2, "OFFSET": 1, "NX": 4, "NU": 1})
    assert a is not None and b is not None and c is not None
    assert len({a, b, c}) == 3
    lib = ctypes.CDLL(str(c))
    lib.scaled.restype, lib.scaled.argtypes = ctypes.c_double, [ctypes.c_double]
    assert lib.scaled(5.0) == 11.0


def test_missing_sidecar_counts_as_absent(cache):
    compile_function(make_fun())
    (side,) = cache.glob("*.sha256")
    side.unlink()
    _g, secs, ok = compile_function(make_fun())
    assert ok and secs > 0 and side.exists()


# ------------------------------------------------------------------ C sources
def test_compile_c_source_with_defines(cache, tmp_path):
    src = c_file(tmp_path)
    defines = {"SCALE": 2, "OFFSET": 7, "NX": 4, "NU": 1}
    path, secs = compile_c_source(src, defines)
    assert path is not None and secs > 0 and path.parent == cache
    lib = ctypes.CDLL(str(path))
    lib.scaled.restype, lib.scaled.argtypes = ctypes.c_double, [ctypes.c_double]
    assert lib.scaled(1.5) == 10.0 and lib.dims() == 401
    assert compile_c_source(src, defines) == (path, 0.0)


def test_condensing_kernel_cached(cache):
    from nmpc_gym.nmpc.condensing import CCondenser

    path, secs = CCondenser.compile(4, 1, 5, 4)
    assert path is not None and secs > 0 and path.parent == cache
    assert CCondenser.compile(4, 1, 5, 4) == (path, 0.0)


def test_failed_compile_leaves_nothing(cache, tmp_path):
    src = c_file(tmp_path, "double f(double x) { return x +; }\n", "broken.c")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert compile_c_source(src, {}) == (None, 0.0)
    assert [w.category for w in caught] == [RuntimeWarning]
    assert "broken.c" in str(caught[0].message) and "error" in str(caught[0].message)
    assert entries(cache) == []
    with pytest.raises(RuntimeError, match="error"):
        compile_shared(src, on_error="raise")
    assert entries(cache) == []


def test_interrupted_compile_leaves_nothing(cache, monkeypatch):
    def interrupted(*_a, **_k):
        raise KeyboardInterrupt

    monkeypatch.setattr(_codegen.subprocess, "run", interrupted)
    with pytest.raises(KeyboardInterrupt):
        compile_function(make_fun())
    assert entries(cache) == []


def test_no_compiler_falls_back_with_one_warning(cache, tmp_path, monkeypatch):
    monkeypatch.setenv("CC", "no-such-cc")
    fun = make_fun()
    with pytest.warns(RuntimeWarning, match="no C compiler 'no-such-cc'") as rec:
        g, secs, ok = compile_function(fun)
    assert len(rec) == 1 and g is fun and secs == 0.0 and not ok
    with pytest.warns(RuntimeWarning, match="no C compiler"):
        assert compile_c_source(c_file(tmp_path), {"SCALE": 1}) == (None, 0.0)
    with pytest.raises(OSError, match="no C compiler"):
        compile_function(fun, on_error="raise")
    assert entries(cache) == []


def test_no_codegen_env_gives_the_fallbacks(cache, tmp_path, monkeypatch):
    from nmpc_gym.nmpc import RTISolver
    from nmpc_gym.nmpc.condensing import CCondenser

    try:
        from nmpc_gym.nmpc import pendubot_ocp
    except ImportError:  # the OCP builders moving to the robot presets
        from nmpc_gym.presets.pendubot import pendubot_ocp

    monkeypatch.setenv("NMPC_GYM_NO_CODEGEN", "1")
    fun = make_fun()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # disabled on purpose: silent
        assert compile_function(fun) == (fun, 0.0, False)
        assert compile_c_source(c_file(tmp_path), {"SCALE": 1}) == (None, 0.0)
        assert CCondenser.compile(4, 1, 5, 4) == (None, 0.0)
        s = RTISolver(pendubot_ocp(), codegen=True)
    assert not s.compiled and s.compile_time == 0.0 and s.condensing != "c"
    with pytest.raises(OSError, match="NMPC_GYM_NO_CODEGEN"):
        compile_function(fun, on_error="raise")
    assert entries(cache) == []


# ------------------------------------------------------------------ policy rollouts
def test_policy_rollout_uses_the_helper(cache, monkeypatch):
    from nmpc_gym.policies import load_policy

    pi = load_policy("pendubot-ddpg")
    x0 = pi.model.down_down + np.array([0.05, -0.03, 0.2, 0.1])
    Xc, Uc = pi.rollout(x0, 10, 0.02, 10, backend="compiled")
    Xv, Uv = pi.rollout(x0, 10, 0.02, 10, backend="casadi")
    np.testing.assert_allclose(Xc, Xv, atol=1e-10)
    np.testing.assert_allclose(Uc, Uv, atol=1e-10)
    libs = list(cache.glob("nmpc_gym_rollout_*.so"))
    assert len(libs) == 1 and (cache / (libs[0].name + ".sha256")).exists()
    # disabled: "compiled" is an error, "auto" falls back to the VM
    monkeypatch.setenv("NMPC_GYM_NO_CODEGEN", "1")
    pi2 = load_policy("pendubot-ddpg")
    with pytest.raises(RuntimeError, match="NMPC_GYM_NO_CODEGEN"):
        pi2.rollout(x0, 10, 0.02, 10, backend="compiled")
    with pytest.warns(RuntimeWarning, match="no compiled rollout"):
        Xa, _ = pi2.rollout(x0, 10, 0.02, 10, backend="auto")
    np.testing.assert_allclose(Xa, Xv, atol=1e-10)


# ------------------------------------------------------------------ damaged cache
def _text_section(data: bytes) -> tuple[int, int]:
    """File offset and size of ``.text`` in an ELF64 little-endian object."""
    (shoff,) = struct.unpack_from("<Q", data, 0x28)
    shentsize, shnum, shstrndx = struct.unpack_from("<HHH", data, 0x3A)

    def header(i: int) -> tuple:
        return struct.unpack_from("<IIQQQQ", data, shoff + i * shentsize)

    strtab = header(shstrndx)[4]
    for i in range(shnum):
        name, _type, _flags, _addr, off, size = header(i)
        if data[strtab + name : data.index(b"\0", strtab + name)] == b".text":
            return off, size
    raise AssertionError("no .text section")


def _damage(lib: Path, how: str) -> None:
    if how == "truncate":
        os.truncate(lib, lib.stat().st_size // 2)
    else:  # the machine code replaced by ud2 (0f 0b): "illegal instruction"
        data = bytearray(lib.read_bytes())
        off, size = _text_section(bytes(data))
        data[off : off + size // 2 * 2] = b"\x0f\x0b" * (size // 2)
        lib.write_bytes(bytes(data))


def _run(code: str, cache: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("NMPC_GYM_NO_CODEGEN", "CC")}
    env["NMPC_GYM_CACHE"] = str(cache)
    return subprocess.run(
        [sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True, text=True
    )


LOAD_SCRIPT = (
    FUN_SRC
    + f"""
import json
from nmpc_gym._codegen import compile_function
g, secs, ok = compile_function(FUN)
print(json.dumps({{"y": g({X_TEST}).full().ravel().tolist(), "secs": secs, "ok": ok}}))
"""
)


@pytest.mark.skipif(sys.platform != "linux", reason="ELF shared objects, Linux signals")
@pytest.mark.parametrize(("how", "sig"), [("truncate", signal.SIGBUS), ("ud2", signal.SIGILL)])
def test_damaged_cache_entry_is_rebuilt_not_loaded(cache, how, sig):
    first = _run(LOAD_SCRIPT, cache)
    assert first.returncode == 0, first.stderr
    out = json.loads(first.stdout)
    assert out["ok"] and out["secs"] > 0
    np.testing.assert_allclose(out["y"], vm_value(), rtol=1e-14, atol=1e-14)
    (lib,) = cache.glob("nmpc_gym_test_fun_*.so")
    good = lib.read_bytes()
    hit = json.loads(_run(LOAD_SCRIPT, cache).stdout)  # same key in a new process
    assert hit["ok"] and hit["secs"] == 0.0

    _damage(lib, how)
    # what the old cache did: load whatever file is there -> the process dies
    raw = _run(
        f"import casadi as ca; print(ca.external('nmpc_gym_test_fun', {str(lib)!r})({X_TEST}))",
        cache,
    )
    assert raw.returncode == -sig, (raw.returncode, raw.stderr[-500:])

    again = _run(LOAD_SCRIPT, cache)
    assert again.returncode == 0, again.stderr
    out = json.loads(again.stdout)
    assert out["ok"] and out["secs"] > 0  # detected and recompiled
    np.testing.assert_allclose(out["y"], vm_value(), rtol=1e-14, atol=1e-14)
    assert lib.read_bytes() == good  # the same object again (deterministic build)
    assert entries(cache) == [lib.name, lib.name + ".sha256"]
