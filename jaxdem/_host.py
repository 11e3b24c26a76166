"""Arrays made on the host, for code that runs outside jit (scene assembly, sizing, growth).

Outside jit, ``jnp.zeros``, ``jnp.full``, ``jnp.where``, indexing and the like each run as
an XLA program compiled for its shapes and dtypes (tens of milliseconds each, once per new
shape); assembling a scene of a new size compiled dozens of them. Made in numpy and
transferred once (``jnp.asarray`` of a numpy array compiles nothing), the arrays are the
same, bit for bit.
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np


def zeros(shape, dtype) -> jnp.ndarray:
    return jnp.asarray(np.zeros(shape, dtype))


def ones(shape, dtype) -> jnp.ndarray:
    return jnp.asarray(np.ones(shape, dtype))


def full(shape, value, dtype) -> jnp.ndarray:
    return jnp.asarray(np.full(shape, value, dtype))
