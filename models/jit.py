"""The one import guard of the compiled kernels (``rlpf.kernels``, ``docking.kkt``): numba when
it is installed and not disabled with ``RLPF_NO_JIT=1``."""

from __future__ import annotations

import os

AVAILABLE = os.environ.get("RLPF_NO_JIT", "") not in ("1", "true", "yes")

try:  # pragma: no cover - import guard
    import numba
except ImportError:  # pragma: no cover
    numba = None
    AVAILABLE = False


def jit(f=None, *, always: bool = False, **options):
    """``f`` compiled with ``numba.njit(cache=True, nogil=True, **options)`` (cached on disk)
    when :data:`AVAILABLE` (``always``: whenever numba is installed); else ``f`` itself, the
    plain Python loop. Usable as ``@jit`` or ``@jit(always=True, error_model="numpy")``."""
    if f is None:
        return lambda g: jit(g, always=always, **options)
    if numba is None or not (AVAILABLE or always):
        return f
    return numba.njit(cache=True, nogil=True, **options)(f)


__all__ = ["AVAILABLE", "jit", "numba"]
