"""Micro-parameters of the bonded-particle model (SI units), defaults = the paper's calibration.

SPEC section 2: E_c = Ebar_c = 1.25 GPa, k_r = kbar_r = 2.5, mu = 0.6, bond tensile
strength = cohesion ~ N(4.4 MPa, 1.1 MPa) per bond, lambda_bar = 1. The ball density is
not given by the paper; 2000 kg/m^3 is used (quasi-static results do not depend on it).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

import jax.numpy as jnp

from jaxdem.laws import linear_contact, parallel_bond
from jaxdem.step import Model


@dataclass(frozen=True)
class MicroParams:
    """User-level micro-parameters (SI).

    E_c, Ebar_c: Pa; k_ratio, k_ratio_bar: normal/shear stiffness ratios; friction: mu;
    bond_strength_mean, bond_strength_std: Pa (tensile strength = cohesion, per bond);
    radius_multiplier: lambda_bar; beta: moment contribution to edge stresses in [0, 1];
    friction_angle_bar_deg: bond friction angle phi_bar (deg); density: kg/m^3;
    damping: local damping alpha; wall_friction: mu of sphere-wall contacts.
    """

    E_c: float = 1.25e9
    Ebar_c: float = 1.25e9
    k_ratio: float = 2.5
    k_ratio_bar: float = 2.5
    friction: float = 0.6
    bond_strength_mean: float = 4.4e6
    bond_strength_std: float = 1.1e6
    radius_multiplier: float = 1.0
    beta: float = 1.0
    friction_angle_bar_deg: float = 0.0
    density: float = 2000.0
    damping: float = 0.7
    wall_friction: float = 0.0

    def __post_init__(self):
        positive = ["E_c", "Ebar_c", "k_ratio", "k_ratio_bar", "bond_strength_mean", "radius_multiplier", "density"]
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"micro-parameter {f.name} must be a finite number, got {v!r}")
            if f.name in positive and not v > 0:
                raise ValueError(f"micro-parameter {f.name} must be positive, got {v!r}")
        for name in ("friction", "wall_friction", "bond_strength_std"):
            if getattr(self, name) < 0:
                raise ValueError(f"micro-parameter {name} must be >= 0, got {getattr(self, name)!r}")
        if not 0 <= self.beta <= 1:
            raise ValueError(f"micro-parameter beta must be in [0, 1], got {self.beta!r}")
        if not 0 <= self.damping < 1:
            raise ValueError(f"micro-parameter damping must be in [0, 1), got {self.damping!r}")
        if not 0 <= self.friction_angle_bar_deg < 90:
            raise ValueError(f"micro-parameter friction_angle_bar_deg must be in [0, 90), got {self.friction_angle_bar_deg!r}")

    def model(self, dt: float, dtype=jnp.float64, softening: float = 0.0) -> Model:
        """The engine's Model pytree for timestep ``dt`` (s)."""
        a = lambda x: jnp.asarray(x, dtype)
        return Model(
            contact=linear_contact.Params(E_c=a(self.E_c), k_ratio=a(self.k_ratio), friction=a(self.friction)),
            wall_contact=linear_contact.Params(E_c=a(self.E_c), k_ratio=a(self.k_ratio), friction=a(self.wall_friction)),
            bond=parallel_bond.Params(
                Ebar_c=a(self.Ebar_c), k_ratio_bar=a(self.k_ratio_bar), radius_multiplier=a(self.radius_multiplier),
                beta=a(self.beta), friction_angle_bar_deg=a(self.friction_angle_bar_deg), softening=a(softening),
            ),
            damping=a(self.damping),
            dt=a(dt),
        )


# Names in the TOML file (user units) -> (MicroParams field, factor to SI).
_TOML_KEYS = {
    "E_c_GPa": ("E_c", 1e9), "Ebar_c_GPa": ("Ebar_c", 1e9), "k_ratio": ("k_ratio", 1.0),
    "k_ratio_bar": ("k_ratio_bar", 1.0), "friction": ("friction", 1.0),
    "bond_strength_mean_MPa": ("bond_strength_mean", 1e6), "bond_strength_std_MPa": ("bond_strength_std", 1e6),
    "radius_multiplier": ("radius_multiplier", 1.0), "beta": ("beta", 1.0),
    "bond_friction_angle_deg": ("friction_angle_bar_deg", 1.0), "density_kg_m3": ("density", 1.0),
    "damping": ("damping", 1.0), "wall_friction": ("wall_friction", 1.0),
}


def load_toml(path) -> MicroParams:
    """Micro-parameters from a TOML file, section ``[rock]`` (user units: GPa, MPa, deg).

    Missing keys keep the paper's defaults; unknown keys and bad values are errors that
    name the file and the key. Joint parameters (section ``[joint]``) come with the
    jointed-rock issue.
    """
    import tomllib
    from pathlib import Path

    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{path}: parameter file not found") from None
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path}: not valid TOML ({e})") from None
    unknown_sections = set(data) - {"rock", "joint"}
    if unknown_sections:
        raise ValueError(f"{path}: unknown section(s) {sorted(unknown_sections)}; expected [rock]")
    rock = data.get("rock", {})
    kw = {}
    for key, value in rock.items():
        if key not in _TOML_KEYS:
            raise ValueError(f"{path}: unknown key rock.{key}; known: {', '.join(_TOML_KEYS)}")
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{path}: rock.{key} must be a number, got {value!r}")
        name, factor = _TOML_KEYS[key]
        kw[name] = float(value) * factor
    try:
        return MicroParams(**kw)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None


def dump_toml(params: MicroParams) -> str:
    """TOML text of ``params`` in user units (round-trips through load_toml)."""
    lines = ["[rock]"]
    for key, (name, factor) in _TOML_KEYS.items():
        lines.append(f"{key} = {getattr(params, name) / factor!r}")
    return "\n".join(lines) + "\n"
