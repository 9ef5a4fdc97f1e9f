"""The one way the core compiles its hot passes: numba ``njit`` with an on-disk cache.

Kernels compile at their first call and are cached next to their module (numba's
``cache=True``), so only the first run after an install pays for compilation. The first
compilation of a process prints one line to stderr, so a user is not left wondering why
the first step takes seconds.
"""
from __future__ import annotations

import sys

import numba
from numba.core import event

__all__ = ["njit"]

MESSAGE = "compiling FE kernels (first run only)…"


class _FirstCompile(event.Listener):
    """Prints :data:`MESSAGE` once, at the first cache miss of a catheter_drake kernel."""

    said = False

    def on_start(self, ev):
        if not _FirstCompile.said and ev.data is not None:
            disp = ev.data.get("dispatcher")
            mod = getattr(getattr(disp, "py_func", None), "__module__", "") or ""
            if mod.startswith("catheter_drake"):
                _FirstCompile.said = True
                print(MESSAGE, file=sys.stderr, flush=True)

    def on_end(self, ev):
        pass


event.register("numba:compile", _FirstCompile())


def njit(fn=None, **kw):
    """``numba.njit(cache=True, nogil=True, error_model="numpy")`` (options may be added)."""
    kw.setdefault("cache", True)
    kw.setdefault("nogil", True)
    kw.setdefault("error_model", "numpy")
    if fn is None:
        return lambda f: numba.njit(**kw)(f)
    return numba.njit(**kw)(fn)
