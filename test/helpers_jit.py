"""Loading a kernel module interpreted, beside its compiled self (quad_core.jit)."""
from __future__ import annotations

import importlib.util


def load_interpreted(module: str):
    """``module`` loaded once more, as a new module object, with quad_core.jit's numba
    switch off: every function in it is plain Python. (A compiled function's
    ``.py_func`` alone would still call the compiled helpers.)"""
    import quad_core.jit as jit
    spec = importlib.util.find_spec(module)
    saved = jit._NJIT
    jit._NJIT = None
    try:
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
    finally:
        jit._NJIT = saved
    compiled = [n for n in dir(mod) if hasattr(getattr(mod, n), 'py_func')]
    assert not compiled, f'{module} loaded interpreted still has compiled {compiled}'
    return mod
