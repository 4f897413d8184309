"""One implementation of the pure math for JAX and for NumPy.

The targets, readings, observations and terrain lookups are pure functions of
arrays.  Under training and evaluation they run on JAX arrays (traced under
``jit`` and ``vmap``); a deployed team (:mod:`quadteam.play`) runs them on
NumPy arrays with no JAX in the process.  Each function asks
:func:`namespace` which library its inputs belong to and computes with that
one, so both paths are the same code (the array API standard's
``array_namespace``, narrowed to the two libraries used here).
"""

from __future__ import annotations

from types import ModuleType
from typing import Any

import numpy as np

Array = Any
"""A NumPy array, or a JAX array or tracer."""

_NUMPY = (np.ndarray, np.generic, int, float, bool)


def namespace(*arrays: Array) -> ModuleType:
    """``numpy`` when every argument is a NumPy array or a Python number, else
    ``jax.numpy`` (imported only then: a NumPy-only caller never loads JAX)."""
    if all(isinstance(a, _NUMPY) or a is None for a in arrays):
        return np
    import jax.numpy as jnp

    return jnp
