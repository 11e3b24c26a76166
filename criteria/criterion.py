"""What the fitting code needs to know about a criterion: its parameters, bounds and prediction."""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable

import jax
import jax.numpy as jnp

__all__ = ["Param", "Criterion"]

_UNIT_SUFFIX = {"": "", "Pa": "_MPa", "rad": "_deg"}
_UNIT_SCALE = {"": 1.0, "Pa": 1e-6, "rad": 180.0 / math.pi}


@dataclasses.dataclass(frozen=True)
class Param:
    """One fitted coefficient in SI units inside the code.

    unit: '' (dimensionless), 'Pa' (reported in MPa) or 'rad' (reported in degrees).
    lower, upper: hard bounds, enforced by a transform of the parameter (may be +/-inf).
    """

    name: str
    unit: str = ""
    lower: float = 0.0
    upper: float = math.inf

    @property
    def report_name(self) -> str:
        return self.name + _UNIT_SUFFIX[self.unit]

    def to_report(self, value: float) -> float:
        return float(value) * _UNIT_SCALE[self.unit]


@dataclasses.dataclass(frozen=True)
class Criterion:
    """A fittable strength criterion.

    predict(theta, data) -> predicted sigma_1 at failure, Pa, shape (n,), where theta has
    shape (m,) in SI units and data is a ``criteria.data.StrengthData``.
    box(data) -> (low, high), each shape (m,): the region where starting points and the
    default grid are drawn (inside the bounds).
    """

    name: str
    params: tuple[Param, ...]
    predict: Callable[[jax.Array, Any], jax.Array]
    box: Callable[[Any], tuple[Any, Any]]

    @property
    def m(self) -> int:
        return len(self.params)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.params)

    def report(self, theta) -> dict[str, float]:
        """Parameters keyed by their report names, in MPa/degrees/dimensionless."""
        return {p.report_name: p.to_report(v) for p, v in zip(self.params, list(jnp.asarray(theta)))}

    def to_unbounded(self, theta) -> jax.Array:
        """Map parameters inside their bounds to unconstrained values u (inverse of ``from_unbounded``)."""
        out = []
        for i, p in enumerate(self.params):
            t = theta[..., i]
            lo, hi = p.lower, p.upper
            if math.isfinite(lo) and math.isfinite(hi):
                z = (t - lo) / (hi - lo)
                out.append(jnp.log(z) - jnp.log1p(-z))
            elif math.isfinite(lo):
                out.append(jnp.log(t - lo))
            elif math.isfinite(hi):
                out.append(jnp.log(hi - t))
            else:
                out.append(t)
        return jnp.stack(out, axis=-1)

    def from_unbounded(self, u) -> jax.Array:
        """Parameters from unconstrained u: logistic for two bounds, exp for one, identity for none."""
        out = []
        for i, p in enumerate(self.params):
            v = u[..., i]
            lo, hi = p.lower, p.upper
            if math.isfinite(lo) and math.isfinite(hi):
                out.append(lo + (hi - lo) * jax.nn.sigmoid(v))
            elif math.isfinite(lo):
                out.append(lo + jnp.exp(v))
            elif math.isfinite(hi):
                out.append(hi - jnp.exp(v))
            else:
                out.append(v)
        return jnp.stack(out, axis=-1)
