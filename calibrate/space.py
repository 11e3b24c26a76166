"""The free micro-parameters of a calibration: names, bounds, ties, and the map between
``jaxdem.params.MicroParams`` and the optimiser's coordinates.

Coordinates: ``u = ln p`` for a parameter whose lower bound is > 0 (moduli, ratios,
strengths, frictions: a relative step is what matters), ``u = p / (hi - lo)`` for one
whose range starts at 0 (the bond friction angle, beta). Bounds are a box in u.

Ties make a parameter follow another (``follower = leader``, equal values): the paper's
E_c = Ebar_c and k_r = kbar_r (and tensile = shear bond strength mean and spread, when
the parameter set has them apart: ``MicroParams`` holds one mean and one spread for both).

``scale_density`` (default on): the density follows the bond modulus,
``density = density_0 x Ebar_c / Ebar_c_0``. Quasi-static results do not depend on the
density, but the lab tests' timestep is a fixed fraction of the critical one, which goes
as sqrt(m / k): with the density tied, a change of the moduli leaves the timestep, the
number of steps and the dynamic (rate) error of every test unchanged, and moduli and
strengths scaled together give the same motion with every stress scaled (the exact
similarity that ``calibrate.jacobian`` uses). Measured without the tie on the 300-particle
cube at strain rate 1/s: E moves 3.5 % off proportionality for a 30 % modulus change
(docs/calibration.md).

TOML (``[parameters]`` of a calibration file), values in the units of a ``--params`` file
(``UNITS``)::

    [parameters]
    free = ["Ebar_c", "k_ratio_bar", "bond_strength_mean"]
    ties = { E_c = "Ebar_c", k_ratio = "k_ratio_bar" }
    start = "start.toml"          # a --params file (relative to this file) or a shipped name; default: the paper's values
    scale_density = true
    [parameters.bounds]
    Ebar_c = [0.1, 20.0]          # GPa
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from jaxdem.params import _TOML_JOINT_KEYS, _TOML_KEYS, MicroParams, load_toml, shipped_params

# MicroParams field -> (user unit, factor to SI), from the --params format.
UNITS: dict[str, tuple[str, float]] = {}
_SUFFIX = (("_GPa_per_m", "GPa/m"), ("_GPa", "GPa"), ("_MPa", "MPa"), ("_per_mm", "1/mm"), ("_deg", "deg"),
           ("_kg_m3", "kg/m^3"))
for _keys in (_TOML_KEYS, _TOML_JOINT_KEYS):
    for _key, (_name, _factor) in _keys.items():
        UNITS[_name] = (next((u for suf, u in _SUFFIX if _key.endswith(suf)), ""), _factor)

# Default bounds (SI). Log coordinates for the positive ranges.
DEFAULT_BOUNDS: dict[str, tuple[float, float]] = {
    "E_c": (1e7, 1e11), "Ebar_c": (1e7, 1e11), "k_ratio": (1.0, 10.0), "k_ratio_bar": (1.0, 10.0),
    "friction": (0.05, 2.0), "bond_strength_mean": (1e5, 1e8), "bond_strength_std": (1e4, 5e7),
    "bond_cohesion_ratio": (0.1, 10.0),
    "radius_multiplier": (0.3, 1.5), "friction_angle_bar_deg": (0.0, 60.0), "beta": (0.0, 1.0),
    "damping": (0.05, 0.9), "wall_friction": (0.01, 1.0),
    "joint_friction": (0.05, 2.0), "joint_k_n": (1e7, 1e13), "joint_k_s": (1e7, 1e13), "joint_B": (10.0, 1e6),
    "joint_dilation_deg": (0.0, 30.0), "joint_radius_multiplier": (0.3, 1.5),
}
INTACT_FREE = ("Ebar_c", "k_ratio_bar", "friction", "bond_strength_mean", "bond_strength_std",
               "bond_cohesion_ratio", "radius_multiplier", "friction_angle_bar_deg")
JOINT_FREE = ("joint_friction", "joint_k_n", "joint_k_s", "joint_B")
# The paper's ties (its third, cohesion = tensile strength of the bonds, is
# bond_cohesion_ratio = 1, the default while that ratio is not free).
PAPER_TIES = {"E_c": "Ebar_c", "k_ratio": "k_ratio_bar"}
FIELDS = tuple(f.name for f in fields(MicroParams))
# Parameters with the dimension of a modulus or a stress (the similarity direction scales
# them all; joint_B, 1/m, does not scale).
STRESS_LIKE = ("E_c", "Ebar_c", "bond_strength_mean", "bond_strength_std", "joint_k_n", "joint_k_s")


def default_ties() -> dict[str, str]:
    return {f: l for f, l in PAPER_TIES.items() if f in FIELDS and l in FIELDS}


@dataclass(frozen=True)
class Space:
    """Free parameters ``names`` with SI ``bounds`` {name: (lo, hi)}, ``ties`` {follower:
    leader} and the fixed rest from ``start``. Validated at construction (ValueError)."""

    names: tuple[str, ...]
    start: MicroParams = MicroParams()
    bounds: dict = field(default_factory=dict)
    ties: dict = field(default_factory=default_ties)
    scale_density: bool = True

    def __post_init__(self):
        names = tuple(self.names)
        object.__setattr__(self, "names", names)
        if not names:
            raise ValueError("parameters.free is empty: nothing to calibrate")
        for n in names:
            if n not in FIELDS:
                raise ValueError(f"parameters.free: unknown micro-parameter {n!r}; known: {', '.join(FIELDS)}")
            if n == "density":
                raise ValueError("parameters.free: density does not set a quasi-static result; it follows "
                                 "the moduli (scale_density)")
        if len(set(names)) != len(names):
            raise ValueError(f"parameters.free has duplicates: {list(names)}")
        ties = dict(self.ties)
        for f, l in ties.items():
            for n in (f, l):
                if n not in FIELDS:
                    raise ValueError(f"parameters.ties: unknown micro-parameter {n!r}")
            if f in names:
                raise ValueError(f"parameters.ties: {f} is free; a tied parameter follows its leader {l}")
            if l in ties:
                raise ValueError(f"parameters.ties: {f} = {l} but {l} itself follows {ties[l]} (tie to the leader)")
            if f == l:
                raise ValueError(f"parameters.ties: {f} tied to itself")
        object.__setattr__(self, "ties", ties)
        b = {n: tuple(float(x) for x in self.bounds.get(n, DEFAULT_BOUNDS.get(n, (math.nan, math.nan))))
             for n in names}
        for n, (lo, hi) in b.items():
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(f"parameters.bounds.{n}: need finite lo < hi, got [{lo}, {hi}] (SI)")
            v = getattr(self.start, n)
            if not lo <= v <= hi:
                raise ValueError(f"parameters: start value of {n} = {v:g} is outside its bounds [{lo:g}, {hi:g}] (SI)")
        extra = set(self.bounds) - set(names)
        if extra:
            raise ValueError(f"parameters.bounds for parameters that are not free: {sorted(extra)}")
        object.__setattr__(self, "bounds", b)

    # --- coordinates -------------------------------------------------------------------

    @property
    def log(self) -> np.ndarray:
        """(n,) bool: log coordinate (lower bound > 0)."""
        return np.array([self.bounds[n][0] > 0 for n in self.names])

    def _scale(self) -> np.ndarray:
        return np.array([self.bounds[n][1] - self.bounds[n][0] for n in self.names])

    def to_u(self, values) -> np.ndarray:
        v = np.asarray(values, float)
        return np.where(self.log, np.log(np.where(self.log, v, 1.0)), v / self._scale())

    def from_u(self, u) -> np.ndarray:
        u = np.asarray(u, float)
        return np.where(self.log, np.exp(np.where(self.log, u, 0.0)), u * self._scale())

    @property
    def u_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lo = np.array([self.bounds[n][0] for n in self.names])
        hi = np.array([self.bounds[n][1] for n in self.names])
        return self.to_u(lo), self.to_u(hi)

    def clip(self, u) -> np.ndarray:
        lo, hi = self.u_bounds
        return np.clip(u, lo, hi)

    def values(self, params: MicroParams) -> np.ndarray:
        return np.array([float(getattr(params, n)) for n in self.names])

    def u0(self) -> np.ndarray:
        return self.to_u(self.values(self.start))

    def params(self, u) -> MicroParams:
        """The MicroParams at coordinates ``u`` (clipped to the bounds), ties and density applied."""
        v = self.from_u(self.clip(u))
        kw = dict(zip(self.names, (float(x) for x in v)))
        full = {**{f: getattr(self.start, f) for f in FIELDS}, **kw}
        for f, l in self.ties.items():
            full[f] = full[l]
        if self.scale_density and "Ebar_c" in full:
            full["density"] = self.start.density * full["Ebar_c"] / self.start.Ebar_c
        return dataclasses.replace(self.start, **{k: full[k] for k in FIELDS})

    def at_bound(self, u, rtol: float = 1e-9) -> list[str]:
        lo, hi = self.u_bounds
        span = hi - lo
        return [n for n, x, a, b, s in zip(self.names, u, lo, hi, span) if x <= a + rtol * s or x >= b - rtol * s]

    def describe(self) -> dict:
        return {"free": list(self.names), "bounds_SI": {n: list(b) for n, b in self.bounds.items()},
                "ties": dict(self.ties), "scale_density": self.scale_density,
                "log": dict(zip(self.names, self.log.tolist()))}


def default_free(target_names) -> tuple[str, ...]:
    """The intact parameters if any intact property is targeted, the joint's if any joint property is."""
    from calibrate.targets import PROPERTIES
    groups = {PROPERTIES[n].group for n in target_names}
    intact = bool(groups & {"uniaxial", "macro"})
    joint = bool(groups & {"joint_normal", "direct_shear"})
    return (INTACT_FREE if intact else ()) + (JOINT_FREE if joint else ())


def parse_space(table: dict | None, where: str, target_names, base_dir: Path | None = None) -> Space:
    """A Space from a ``[parameters]`` table (None: the defaults for the targets)."""
    table = {} if table is None else table
    if not isinstance(table, dict):
        raise ValueError(f"{where}: [parameters] must be a table, got {table!r}")
    unknown = set(table) - {"free", "ties", "start", "scale_density", "bounds"}
    if unknown:
        raise ValueError(f"{where}: unknown key(s) parameters.{sorted(unknown)[0]}; "
                         "expected free, ties, start, scale_density, bounds")
    free = table.get("free", default_free(target_names))
    if not isinstance(free, (list, tuple)) or not all(isinstance(x, str) for x in free):
        raise ValueError(f"{where}: parameters.free must be a list of names, got {free!r}")
    ties = table.get("ties", default_ties())
    if not isinstance(ties, dict) or not all(isinstance(v, str) for v in ties.values()):
        raise ValueError(f"{where}: parameters.ties must be a table follower = \"leader\", got {ties!r}")
    sd = table.get("scale_density", True)
    if not isinstance(sd, bool):
        raise ValueError(f"{where}: parameters.scale_density must be true or false, got {sd!r}")
    start = MicroParams()
    if "start" in table:
        if not isinstance(table["start"], str):
            raise ValueError(f"{where}: parameters.start must be a path to a --params file, got {table['start']!r}")
        p = Path(table["start"])
        if base_dir is not None and not p.is_absolute():
            local = base_dir / p  # relative to the calibration file, unless a shipped name not there
            p = local if local.exists() or str(p) not in shipped_params() else shipped_params()[str(p)]
        try:
            start = load_toml(p)
        except ValueError as e:  # names that file and key
            raise ValueError(f"{where}: parameters.start: {e}") from None
    bounds = {}
    braw = table.get("bounds", {})
    if not isinstance(braw, dict):
        raise ValueError(f"{where}: parameters.bounds must be a table name = [lo, hi], got {braw!r}")
    for n, b in braw.items():
        if n not in UNITS:
            raise ValueError(f"{where}: parameters.bounds.{n}: unknown micro-parameter; known: {', '.join(UNITS)}")
        if (not isinstance(b, list) or len(b) != 2
                or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in b)):
            raise ValueError(f"{where}: parameters.bounds.{n} must be [lo, hi]"
                             f"{' in ' + UNITS[n][0] if UNITS[n][0] else ''}, got {b!r}")
        if not (math.isfinite(b[0]) and math.isfinite(b[1]) and b[0] < b[1]):
            raise ValueError(f"{where}: parameters.bounds.{n}: need finite lo < hi, got {b}"
                             f"{' ' + UNITS[n][0] if UNITS[n][0] else ''}")
        bounds[n] = (b[0] * UNITS[n][1], b[1] * UNITS[n][1])
    try:
        return Space(tuple(free), start, bounds, ties, sd)
    except ValueError as e:
        raise ValueError(f"{where}: {e}") from None
