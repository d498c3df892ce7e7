"""The one switch between compiled and interpreted per-step kernels.

Kernels (RK4 dynamics, SE(3) control, allocation) are written once, in the scalar
float / small-array style numba compiles, and decorated with :func:`njit`. With numba
installed they run as machine code (issue 8: CPython's per-operation overhead, not the
arithmetic, set their cost); without it, or with ``QUAD_FLIGHT_NO_JIT=1`` in the
environment, the same functions run as plain Python, so results never depend on
whether numba is present (the tests run both ways on the kernels).

Compiled code is cached on disk (numba's ``cache=True``: next to the module, or in the
user's cache directory when the package directory is read-only, as on a ROS install),
so only the first process after an install pays the compilation.
"""
from __future__ import annotations

import os

__all__ = ['JIT_ENABLED', 'njit']


def _numba_njit():
    if os.environ.get('QUAD_FLIGHT_NO_JIT', '').strip() not in ('', '0'):
        return None
    try:
        import numba
    except ImportError:
        return None
    return numba.njit


_NJIT = _numba_njit()
JIT_ENABLED = _NJIT is not None


def njit(fn=None, **kwargs):
    """``numba.njit(cache=True, ...)`` when numba is available, else the identity.

    ``fastmath`` stays off: results must match the interpreted path and the
    independent oracles bit for bit where the tests say so.
    """
    def wrap(f):
        if _NJIT is None:
            return f
        return _NJIT(cache=True, **kwargs)(f)
    return wrap(fn) if fn is not None else wrap
