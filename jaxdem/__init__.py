"""jaxdem: a differentiable bonded-particle discrete element method in JAX.

Float64 is the default (quasi-static DEM accumulates tiny increments); pass
``dtype=jnp.float32`` where a function takes a dtype for the measured fast option.
"""
import jax

jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"
