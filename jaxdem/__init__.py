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
# Its newer fusion emitters compile a step program 20-40 % slower than the older code
# generator, for no faster step (benchmarks/xla_codegen.py); the older one is used. The
# two round differently: a run's numbers differ at round-off (amplified by the contacts'
# chaos into ~0.5 % on a peak), so a campaign keeps the one it started with
# (docs/database.md). Same rules: jaxlib 0.10 only, a value in XLA_FLAGS kept.
_XLA_CPU_DEFAULTS = {"xla_cpu_experimental_ynn_fusion_type": "", "xla_cpu_use_fusion_emitters": "false"}
if jaxlib.__version__.startswith("0.10."):
    for _flag, _value in _XLA_CPU_DEFAULTS.items():
        if _flag not in os.environ.get("XLA_FLAGS", ""):
            os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + f" --{_flag}={_value}").strip()

jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"
