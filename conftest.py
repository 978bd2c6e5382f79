"""Quiet, headless test sessions (tests/ and the package's doctests).

Set before any test module imports pygame, numpy or matplotlib; a variable that is
already set is left alone. The compile cache (``NMPC_GYM_CACHE``) is deliberately not
redirected: compiled solvers are expensive and shared with normal use.

* ``SDL_VIDEODRIVER`` / ``SDL_AUDIODRIVER`` = ``dummy``: ``pygame.init()`` (``render_mode=
  "human"``, ``check_env``) opens no window and no sound card (no ``ALSA lib ...`` lines);
* ``XDG_RUNTIME_DIR``: a private temporary folder if unset or unusable (SDL prints
  ``XDG_RUNTIME_DIR is invalid or not set`` otherwise);
* ``OMP_NUM_THREADS`` / ``OPENBLAS_NUM_THREADS`` = 1: small matrices, shared cores;
* ``MPLBACKEND`` = ``Agg``: figures are written, never shown.
"""

from __future__ import annotations

import os
import shutil
import stat
import tempfile

_DEFAULTS = {
    "SDL_VIDEODRIVER": "dummy",
    "SDL_AUDIODRIVER": "dummy",
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MPLBACKEND": "Agg",
}
for _name, _value in _DEFAULTS.items():
    os.environ.setdefault(_name, _value)


def _usable_runtime_dir(path: str | None) -> bool:
    """SDL's test: an existing folder owned by us, mode 0700."""
    if not path:
        return False
    try:
        st = os.stat(path)
    except OSError:
        return False
    ours = not hasattr(os, "getuid") or st.st_uid == os.getuid()
    return stat.S_ISDIR(st.st_mode) and ours and st.st_mode & 0o077 == 0


_RUNTIME_DIR: str | None = None
if not _usable_runtime_dir(os.environ.get("XDG_RUNTIME_DIR")):
    _RUNTIME_DIR = tempfile.mkdtemp(prefix="nmpc_gym-xdg-")  # mode 0700
    os.environ["XDG_RUNTIME_DIR"] = _RUNTIME_DIR


def pytest_unconfigure(config) -> None:
    if _RUNTIME_DIR is not None:
        shutil.rmtree(_RUNTIME_DIR, ignore_errors=True)
