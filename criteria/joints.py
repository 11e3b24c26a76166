"""Joint sets: orientation, placement in a box, and the exact area of a plane clipped by a box.

Axes are (x east, y north, z up); lengths in metres; angles at this edge in degrees.
A set of ``count`` parallel joints is placed as in docs/model.md §11: the joints are
``spacing_m`` apart along the normal and centred on the box centre (for an odd count
the middle joint passes through the centre).
"""
from __future__ import annotations

import dataclasses
import math
import re

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "JointSet",
    "parse_orientation",
    "parse_system",
    "unit_normal",
    "joint_planes",
    "clipped_area",
    "joint_areas",
]

_ORIENTATION = re.compile(r"^\s*(\d+(?:\.\d*)?)\s*/\s*(\d+(?:\.\d*)?)\s*$")


# Joints per set: a lab sample is a few tens of joint spacings across, so planes beyond this
# many lie outside it and only cost (issue 15: 100,000 stalled the cut; 10^8 exhausted the
# tensor's memory).
MAX_COUNT = 10_000

@dataclasses.dataclass(frozen=True)
class JointSet:
    """One set of parallel planar joints (hashable, so usable as static jit metadata).

    dip_direction_deg: azimuth of the dip, clockwise from north, in [0, 360].
    dip_deg: dip below horizontal, in [0, 90].
    spacing_m: perpendicular spacing between neighbouring joints, m (> 0).
    count: number of joints in the set (>= 1).
    radius_m: None for persistent joints (cut the whole block), else the disc radius, m.
    """

    dip_direction_deg: float
    dip_deg: float
    spacing_m: float
    count: int = 1
    radius_m: float | None = None

    def __post_init__(self) -> None:
        a, d, s = self.dip_direction_deg, self.dip_deg, self.spacing_m
        if not isinstance(a, (int, float)) or not 0.0 <= a <= 360.0:
            raise ValueError(f"JointSet: dip direction {a!r} deg is outside 0-360")
        if not isinstance(d, (int, float)) or not 0.0 <= d <= 90.0:
            raise ValueError(f"JointSet: dip {d!r} deg is outside 0-90")
        if not isinstance(s, (int, float)) or not (s > 0.0 and math.isfinite(s)):
            raise ValueError(f"JointSet: spacing {s!r} m must be a finite number > 0")
        if isinstance(self.count, bool) or not isinstance(self.count, int) or self.count < 1:
            raise ValueError(f"JointSet: count {self.count!r} must be an integer >= 1")
        if self.count > MAX_COUNT:
            raise ValueError(f"JointSet: count {self.count} is above the limit of {MAX_COUNT} joints per set "
                             f"(each joint is a plane cut through every bond and summed over the box; more do not fit)")
        r = self.radius_m
        if r is not None and (not isinstance(r, (int, float)) or not (r > 0.0 and math.isfinite(r))):
            raise ValueError(f"JointSet: disc radius {r!r} m must be a finite number > 0 (or None for persistent)")

    @property
    def persistent(self) -> bool:
        return self.radius_m is None

    @property
    def label(self) -> str:
        """The orientation as 'ddd/dd' (dip direction/dip, degrees)."""
        return f"{self.dip_direction_deg:03g}/{self.dip_deg:02g}".replace(" ", "0")

    @classmethod
    def from_string(cls, text: str, spacing_m: float, count: int = 1, radius_m: float | None = None) -> "JointSet":
        """A set from a 'dip direction/dip' string such as '030/15'."""
        a, d = parse_orientation(text)
        return cls(a, d, spacing_m, count, radius_m)


def parse_orientation(text: str) -> tuple[float, float]:
    """Parse 'ddd/dd' (dip direction/dip in degrees, e.g. '030/15') into (dip direction, dip)."""
    m = _ORIENTATION.match(str(text))
    if m is None:
        raise ValueError(f"joint orientation {text!r} is not of the form 'dip direction/dip', e.g. '030/15'")
    a, d = float(m.group(1)), float(m.group(2))
    if not 0.0 <= a <= 360.0:
        raise ValueError(f"joint orientation {text!r}: dip direction {a:g} deg is outside 0-360")
    if not 0.0 <= d <= 90.0:
        raise ValueError(f"joint orientation {text!r}: dip {d:g} deg is outside 0-90")
    return a, d


def parse_system(text: str, spacing_m: float, count: int = 1, radius_m: float | None = None) -> tuple[JointSet, ...]:
    """Parse a joint system label such as '030/15+075/45' into joint sets sharing spacing/count/radius."""
    parts = [p for p in str(text).split("+")]
    if not parts or any(not p.strip() for p in parts):
        raise ValueError(f"joint system {text!r} is not of the form 'ddd/dd[+ddd/dd...]'")
    return tuple(JointSet.from_string(p, spacing_m, count, radius_m) for p in parts)


def unit_normal(dip_direction_deg, dip_deg) -> jax.Array:
    """Unit normal n = (sin d sin a, sin d cos a, cos d) in (x east, y north, z up); shape (..., 3)."""
    a = jnp.deg2rad(jnp.asarray(dip_direction_deg, dtype=float))
    d = jnp.deg2rad(jnp.asarray(dip_deg, dtype=float))
    return jnp.stack([jnp.sin(d) * jnp.sin(a), jnp.sin(d) * jnp.cos(a), jnp.cos(d)], axis=-1)


def _box(lo, hi) -> tuple[jax.Array, jax.Array]:
    lo = jnp.asarray(lo, dtype=float)
    hi = jnp.asarray(hi, dtype=float)
    if lo.shape != (3,) or hi.shape != (3,):
        raise ValueError(f"box corners must have shape (3,), got lo {lo.shape} and hi {hi.shape}")
    if not bool(jnp.all(hi > lo)):
        raise ValueError(f"box: hi corner {hi.tolist()} must exceed lo corner {lo.tolist()} on every axis")
    return lo, hi


def joint_planes(joint_set: JointSet, lo, hi) -> tuple[jax.Array, jax.Array]:
    """The planes of ``joint_set`` in the box [lo, hi] (m).

    Returns (normals, points), each of shape (count, 3): the unit normal of every joint
    and a point on it (its centre: the box centre shifted along the normal by the joint's
    offset, offsets (k - (count - 1)/2) * spacing). For disc joints the point is the disc centre.
    """
    lo, hi = _box(lo, hi)
    n = unit_normal(joint_set.dip_direction_deg, joint_set.dip_deg)
    k = jnp.arange(joint_set.count, dtype=float) - 0.5 * (joint_set.count - 1)
    centre = 0.5 * (lo + hi)
    points = centre + (k * joint_set.spacing_m)[:, None] * n
    normals = jnp.broadcast_to(n, points.shape)
    return normals, points


# The 8 corners of the unit cube and its 12 edges (pairs of corner indices).
_CORNERS = jnp.array([[i & 1, (i >> 1) & 1, (i >> 2) & 1] for i in range(8)], dtype=float)
_EDGES = jnp.array([(i, i | b) for i in range(8) for b in (1, 2, 4) if not i & b])


@jax.jit
def _clipped_ring(normal, point, lo, hi):
    """The plane's polygon inside the box as a fixed-size ring: (vertices (20, 3) m relative
    to the centroid, ordered by angle, invalid entries replaced by the first vertex;
    valid (20,) bool in ring order; centroid (3,) m; number of vertices ())."""
    normal = jnp.asarray(normal, dtype=float)
    corners = lo + _CORNERS * (hi - lo)
    f = corners @ normal - jnp.dot(point, normal)
    eps = 1e-12 * jnp.linalg.norm(hi - lo)
    on_plane = jnp.abs(f) <= eps
    fa, fb = f[_EDGES[:, 0]], f[_EDGES[:, 1]]
    a, b = corners[_EDGES[:, 0]], corners[_EDGES[:, 1]]
    crosses = (fa * fb < 0) & ~on_plane[_EDGES[:, 0]] & ~on_plane[_EDGES[:, 1]]
    t = jnp.where(crosses, fa / jnp.where(crosses, fa - fb, 1.0), 0.0)
    pts = jnp.concatenate([corners, a + t[:, None] * (b - a)])
    valid = jnp.concatenate([on_plane, crosses])
    nvalid = jnp.sum(valid)
    centroid = jnp.sum(jnp.where(valid[:, None], pts, 0.0), axis=0) / jnp.maximum(nvalid, 1)
    # An in-plane basis (u, v) for the angular ordering.
    helper = jnp.where(jnp.abs(normal[0]) < 0.9, jnp.array([1.0, 0.0, 0.0]), jnp.array([0.0, 1.0, 0.0]))
    u = jnp.cross(normal, helper)
    u = u / jnp.linalg.norm(u)
    v = jnp.cross(normal, u)
    rel = pts - centroid
    angle = jnp.where(valid, jnp.arctan2(rel @ v, rel @ u), jnp.inf)
    order = jnp.argsort(angle)
    ring = rel[order]
    # Invalid entries sort last; replacing them by the first vertex closes the polygon
    # with zero-area segments.
    ring = jnp.where(valid[order][:, None], ring, ring[0])
    return ring, valid[order], centroid, nvalid


def clipped_polygon(normal, point, lo, hi) -> np.ndarray:
    """Vertices (V, 3) m, in order around it, of the plane through ``point`` with unit
    ``normal`` inside the box [lo, hi]; shape (0, 3) when it misses the box. For drawing;
    ``clipped_area`` uses the same construction."""
    lo, hi = _box(lo, hi)
    ring, valid, centroid, nvalid = _clipped_ring(normal, jnp.asarray(point, float), lo, hi)
    if int(nvalid) < 3:
        return np.zeros((0, 3))
    return np.asarray(ring)[np.asarray(valid)] + np.asarray(centroid)


def clipped_area(normal, point, lo, hi) -> jax.Array:
    """Exact area (m^2) of the plane through ``point`` with unit ``normal`` inside the box [lo, hi].

    The clipped polygon's vertices are the box corners on the plane and the strict
    crossings of box edges; they are ordered by angle about their centroid and the
    shoelace formula gives the area. Shapes: normal, point, lo, hi (3,); returns ().
    Vectorise with ``jax.vmap``.
    """
    normal = jnp.asarray(normal, dtype=float)
    ring, _, _, nvalid = _clipped_ring(normal, point, lo, hi)
    cross = jnp.cross(ring, jnp.roll(ring, -1, axis=0)) @ normal
    return jnp.where(nvalid >= 3, 0.5 * jnp.abs(jnp.sum(cross)), 0.0)


def joint_areas(joint_set: JointSet, lo, hi) -> jax.Array:
    """Area (m^2) each joint of the set contributes to the fracture tensor of the box; shape (count,).

    Persistent joints: the clipped polygon area (0 when the plane misses the box).
    Disc joints: pi r^2 when the disc centre lies in the box (boundary included), else 0.
    """
    lo, hi = _box(lo, hi)
    normals, points = joint_planes(joint_set, lo, hi)
    if joint_set.persistent:
        return jax.vmap(clipped_area, in_axes=(0, 0, None, None))(normals, points, lo, hi)
    inside = jnp.all((points >= lo) & (points <= hi), axis=1)
    return jnp.where(inside, math.pi * joint_set.radius_m**2, 0.0)
