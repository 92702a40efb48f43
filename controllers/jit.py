"""Compiled kernels: numba's ``njit`` with the machine code cached on disk, or plain Python.

A kernel is written once, as a plain function on floats and float64 arrays; ``kernel(signature)``
compiles it with numba (issue 14) so that the real-time loops, ``fxt simulate`` and the campaign
all run that one implementation, compiled. ``kernel.py_func`` is the same source, interpreted:
``fxt bench`` times both side by side.

Cache (``cache=True``): under ``$XDG_CACHE_HOME/fxt/numba/<fingerprint>`` (``~/.cache``), or
``NUMBA_CACHE_DIR`` when the user sets it; where neither is writable, a directory under the system
temporary directory. If even that fails the kernel is compiled at every start (slower start, same
results). The fingerprint hashes the kernels' source files (controllers/, sim_vehicle/): numba
checks only a cached function's own file, so a kernel that calls ``law_update`` would otherwise keep
running the old law after laws.py changed. With ``NUMBA_CACHE_DIR`` set that check is the user's. Without numba installed, or with
``NUMBA_DISABLE_JIT=1``, the kernels run interpreted (same results, ~50x slower).
"""

from __future__ import annotations

import os
import tempfile
import warnings

__all__ = ["kernel", "COMPILED", "numba_version"]

try:  # numba is a dependency; tolerate its absence (interpreted kernels) rather than fail
    import numba as _numba
except ImportError:  # pragma: no cover - numba is installed with fxt
    _numba = None

COMPILED = _numba is not None and os.environ.get("NUMBA_DISABLE_JIT", "0") in ("", "0")
numba_version = None if _numba is None else _numba.__version__

_fallback_dir_set = False


def source_fingerprint() -> str:
    """A hash of the source files that define or call kernels (controllers/*.py, sim_vehicle/*.py)."""
    import hashlib

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    h = hashlib.sha1()
    for pkg in ("controllers", "sim_vehicle"):
        d = os.path.join(root, pkg)
        for name in sorted(os.listdir(d)):
            if name.endswith(".py"):
                with open(os.path.join(d, name), "rb") as f:
                    h.update(name.encode())
                    h.update(f.read())
    return h.hexdigest()[:16]


def _writable_dir(path: str) -> bool:
    try:
        os.makedirs(path, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
        return True
    except OSError:
        return False


def _choose_cache_dir() -> None:
    """Point numba's cache at fxt's fingerprinted directory, unless the user chose one."""
    if _numba is None or os.environ.get("NUMBA_CACHE_DIR"):
        return
    from numba.core import config

    fp = source_fingerprint()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    for root in (os.path.join(base, "fxt", "numba"), _temp_root()):
        path = os.path.join(root, fp)
        if _writable_dir(path):
            config.CACHE_DIR = path
            return


def _temp_root() -> str:
    return os.path.join(tempfile.gettempdir(), f"fxt-numba-cache-{os.getuid() if hasattr(os, 'getuid') else 0}")


def _use_temp_cache_dir() -> None:
    """Point numba's user-wide cache at a per-user directory under the temporary directory."""
    global _fallback_dir_set
    from numba.core import config

    path = _temp_root()
    os.makedirs(path, exist_ok=True)
    config.CACHE_DIR = path
    _fallback_dir_set = True


def kernel(signature, lazy: bool = False):
    """Decorator: compile ``fn`` eagerly for ``signature`` (arguments converted to its types,
    e.g. an int where a float64 is declared), cached on disk; the interpreted function stays at
    ``.py_func``. ``lazy``: compile (or load from the cache) at the first call instead, for the
    argument types of that call (``signature`` then documents them): kernels that the common
    paths do not call cost nothing at start-up (fxt simulate's first start compiles only its own)."""
    if lazy:
        signature = None

    def deco(fn):
        if _numba is None:
            fn.py_func = fn
            return fn
        if not COMPILED:
            fn.py_func = fn
            return fn
        try:
            return _jit(signature, fn, cache=True)
        except RuntimeError:  # "cannot cache function ...: no locator available" (nothing writable)
            pass
        if not _fallback_dir_set:
            try:
                _use_temp_cache_dir()
                return _jit(signature, fn, cache=True)
            except (RuntimeError, OSError):
                pass
        warnings.warn(f"fxt: no writable cache directory for compiled kernels; {fn.__name__} is compiled at every "
                      "start (set NUMBA_CACHE_DIR)", RuntimeWarning, stacklevel=2)
        return _jit(signature, fn, cache=False)

    return deco


def _jit(signature, fn, cache: bool):
    if signature is None:
        return _numba.njit(cache=cache, nogil=True)(fn)
    return _numba.njit(signature, cache=cache, nogil=True)(fn)


if COMPILED:
    _choose_cache_dir()
