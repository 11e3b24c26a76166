"""Fracture tensors, 3D rock mass strength criteria and intact true-triaxial criteria."""
import jax

jax.config.update("jax_enable_x64", True)
