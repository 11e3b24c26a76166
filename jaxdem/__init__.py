"""jaxdem: a differentiable bonded-particle discrete element method in JAX.

Float64 is the default (quasi-static DEM accumulates tiny increments); pass
``dtype=jnp.float32`` where a function takes a dtype for the measured fast option.
"""
import os

import jax
import jaxlib

# XLA CPU (jaxlib 0.10) hands reductions over a size-3 axis (dot products and norms of
# (P, 3) vectors) to YNNPACK kernels that are much slower there than XLA's own loops:
# turning them off makes a step much faster (docs/benchmarks.md). Read when the CPU
# backend starts, so it only applies if jaxdem is imported before jax first computes;
# a value already in XLA_FLAGS is kept. Other jaxlib versions: untested, left alone.
if jaxlib.__version__.startswith("0.10.") and "xla_cpu_experimental_ynn_fusion_type" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_cpu_experimental_ynn_fusion_type=").strip()

jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"
