"""Micro-parameters of the bonded-particle model (SI units), defaults = the paper's calibration.

docs/model.md §8: E_c = Ebar_c = 1.25 GPa, k_r = kbar_r = 2.5, mu = 0.6, bond tensile
strength and cohesion ~ N(4.4 MPa, 1.1 MPa) per bond, drawn independently, lambda_bar = 1; modified smooth joint
mu_J = 0.5, k_s^J = 1.0 GPa/m, k_n,min^J = 4.0 GPa/m, B^J = 31.0 1/mm. The ball density
is not given by the paper; 2000 kg/m^3 is used (quasi-static results do not depend on it).
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path

import jax.numpy as jnp

from jaxdem.laws import linear_contact, parallel_bond, smooth_joint
from jaxdem.state import Model


@dataclass(frozen=True)
class MicroParams:
    """User-level micro-parameters (SI).

    E_c, Ebar_c: Pa; k_ratio, k_ratio_bar: normal/shear stiffness ratios; friction: mu;
    bond_strength_mean, bond_strength_std: Pa (of the tensile strength and of the cohesion,
    per bond); bond_strength_correlation: correlation rho in [-1, 1] of a bond's tensile
    strength and cohesion scores (0: independent draws, PFC's; 1: one draw, tensile =
    cohesion; ``genesis.bond_strengths``); bond_cohesion_ratio: the bonds' cohesion over
    their tensile strength, mean and spread alike (PFC's pb_coh / pb_ten; 1: the paper's
    tie, tensile strength = cohesion);
    radius_multiplier: lambda_bar; beta: moment contribution to edge stresses in [0, 1];
    friction_angle_bar_deg: bond friction angle phi_bar (deg); density: kg/m^3;
    damping: local damping alpha; wall_friction: mu of sphere-wall contacts.
    joint_*: the (modified) smooth joint (docs/model.md §6): joint_friction mu_J; joint_k_n
    (k_n,min, Pa/m) and joint_k_s (Pa/m) per unit area; joint_B (1/m, 0 = plain smooth
    joint); joint_dilation_deg; joint_radius_multiplier lambda of the joint area.
    """

    E_c: float = 1.25e9
    Ebar_c: float = 1.25e9
    k_ratio: float = 2.5
    k_ratio_bar: float = 2.5
    friction: float = 0.6
    bond_strength_mean: float = 4.4e6
    bond_strength_std: float = 1.1e6
    bond_strength_correlation: float = 0.0
    bond_cohesion_ratio: float = 1.0
    radius_multiplier: float = 1.0
    beta: float = 1.0
    friction_angle_bar_deg: float = 0.0
    density: float = 2000.0
    damping: float = 0.7
    wall_friction: float = 0.0
    joint_friction: float = 0.5
    joint_k_n: float = 4.0e9
    joint_k_s: float = 1.0e9
    joint_B: float = 31.0e3
    joint_dilation_deg: float = 0.0
    joint_radius_multiplier: float = 1.0

    def __post_init__(self):
        positive = ["E_c", "Ebar_c", "k_ratio", "k_ratio_bar", "bond_strength_mean", "bond_cohesion_ratio",
                    "radius_multiplier", "density",
                    "joint_k_n", "joint_k_s", "joint_radius_multiplier"]
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"micro-parameter {f.name} must be a finite number, got {v!r}")
            if f.name in positive and not v > 0:
                raise ValueError(f"micro-parameter {f.name} must be positive, got {v!r}")
        for name in ("friction", "wall_friction", "bond_strength_std", "joint_friction", "joint_B"):
            if getattr(self, name) < 0:
                raise ValueError(f"micro-parameter {name} must be >= 0, got {getattr(self, name)!r}")
        if not -1 <= self.bond_strength_correlation <= 1:
            raise ValueError("micro-parameter bond_strength_correlation must be in [-1, 1], "
                             f"got {self.bond_strength_correlation!r}")
        if not 0 <= self.beta <= 1:
            raise ValueError(f"micro-parameter beta must be in [0, 1], got {self.beta!r}")
        if not 0 <= self.damping < 1:
            raise ValueError(f"micro-parameter damping must be in [0, 1), got {self.damping!r}")
        if not 0 <= self.joint_dilation_deg < 90:
            raise ValueError(f"micro-parameter joint_dilation_deg must be in [0, 90), got {self.joint_dilation_deg!r}")
        if not 0 <= self.friction_angle_bar_deg < 90:
            raise ValueError(f"micro-parameter friction_angle_bar_deg must be in [0, 90), got {self.friction_angle_bar_deg!r}")

    def as_settings(self) -> dict:
        """The fields as a dict for result keys (``provenance.run_key``): every field but
        those added after results were keyed, while at the value that reproduces them
        (``ADDED_LATER``), so that the keys of earlier results stay valid."""
        return {f.name: getattr(self, f.name) for f in fields(self)
                if ADDED_LATER.get(f.name, object()) != getattr(self, f.name)}

    def settings_repr(self) -> str:
        """``repr`` over ``as_settings`` (the calibration histories' record of the start)."""
        return "MicroParams(" + ", ".join(f"{k}={v!r}" for k, v in self.as_settings().items()) + ")"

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
            joint=smooth_joint.Params(
                k_n=a(self.joint_k_n), k_s=a(self.joint_k_s), B=a(self.joint_B), friction=a(self.joint_friction),
                dilation_deg=a(self.joint_dilation_deg), radius_multiplier=a(self.joint_radius_multiplier),
                gap_tolerance=a(0.0),
            ),
        )


# Fields added after results were keyed -> the value that reproduces those results.
ADDED_LATER = {"bond_cohesion_ratio": 1.0}


# Names in the TOML file (user units) -> (MicroParams field, factor to SI).
_TOML_KEYS = {
    "E_c_GPa": ("E_c", 1e9), "Ebar_c_GPa": ("Ebar_c", 1e9), "k_ratio": ("k_ratio", 1.0),
    "k_ratio_bar": ("k_ratio_bar", 1.0), "friction": ("friction", 1.0),
    "bond_strength_mean_MPa": ("bond_strength_mean", 1e6), "bond_strength_std_MPa": ("bond_strength_std", 1e6),
    "bond_strength_correlation": ("bond_strength_correlation", 1.0),
    "bond_cohesion_ratio": ("bond_cohesion_ratio", 1.0),
    "radius_multiplier": ("radius_multiplier", 1.0), "beta": ("beta", 1.0),
    "bond_friction_angle_deg": ("friction_angle_bar_deg", 1.0), "density_kg_m3": ("density", 1.0),
    "damping": ("damping", 1.0), "wall_friction": ("wall_friction", 1.0),
}
# Section [joint].
_TOML_JOINT_KEYS = {
    "friction": ("joint_friction", 1.0), "k_n_GPa_per_m": ("joint_k_n", 1e9), "k_s_GPa_per_m": ("joint_k_s", 1e9),
    "B_per_mm": ("joint_B", 1e3), "dilation_deg": ("joint_dilation_deg", 1.0),
    "radius_multiplier": ("joint_radius_multiplier", 1.0),
}
_SECTIONS = {"rock": _TOML_KEYS, "joint": _TOML_JOINT_KEYS}


# Parameter files shipped with the package, loadable by name (``--params calibrated-2000``):
# the calibrations of docs/calibration.md, each recording in comments how it was made.
SHIPPED_DIR = Path(__file__).parent / "data" / "params"


def shipped_params() -> dict[str, Path]:
    """{name: path} of the shipped parameter files (``SHIPPED_DIR/<name>.toml``)."""
    return {p.stem: p for p in sorted(SHIPPED_DIR.glob("*.toml"))}


def params_path(name_or_path) -> Path:
    """The file behind ``--params``: a shipped name (no folder, no .toml suffix, e.g.
    ``calibrated-2000``) or a path."""
    text = str(name_or_path)
    shipped = shipped_params()
    if text in shipped and not Path(text).exists():
        return shipped[text]
    return Path(text)


def load_toml(path) -> MicroParams:
    """Micro-parameters from a TOML file or a shipped name (``shipped_params``): sections
    ``[rock]`` and ``[joint]`` (user units: GPa, MPa, GPa/m, 1/mm, deg).

    Missing keys keep the paper's defaults; unknown sections or keys and bad values are
    errors that name the file and the key.
    """
    path = params_path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        names = ", ".join(shipped_params()) or "none"
        raise ValueError(f"{path}: parameter file not found (shipped names: {names})") from None
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path}: not valid TOML ({e})") from None
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not UTF-8 text (byte {e.start}: {e.reason}); a TOML file is") from None
    except OSError as e:  # a folder, no permission
        raise ValueError(f"{path}: cannot read the parameter file ({e.strerror})") from None
    unknown_sections = set(data) - set(_SECTIONS)
    if unknown_sections:
        raise ValueError(f"{path}: unknown section(s) {sorted(unknown_sections)}; expected [rock] and/or [joint]")
    kw = {}
    for section, keys in _SECTIONS.items():
        table = data.get(section, {})
        if not isinstance(table, dict):
            raise ValueError(f"{path}: {section} must be a table [{section}], got {table!r}")
        for key, value in table.items():
            if key not in keys:
                raise ValueError(f"{path}: unknown key {section}.{key}; known: {', '.join(keys)}")
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"{path}: {section}.{key} must be a number, got {value!r}")
            name, factor = keys[key]
            kw[name] = float(value) * factor
    try:
        return MicroParams(**kw)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None


def dump_toml(params: MicroParams) -> str:
    """TOML text of ``params`` in user units (round-trips through load_toml)."""
    lines = []
    for section, keys in _SECTIONS.items():
        lines.append(f"[{section}]")
        for key, (name, factor) in keys.items():
            lines.append(f"{key} = {getattr(params, name) / factor!r}")
        lines.append("")
    return "\n".join(lines)


JOINT_FIELDS = tuple(f.name for f in fields(MicroParams) if f.name.startswith("joint_"))  # the joint's micro-parameters
