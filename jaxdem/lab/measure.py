"""Measurements, each written once: strains from particle displacements; peak, secant and
tangent moduli, Poisson's ratio on curves; line fits (Mohr-Coulomb, Coulomb friction, the
joint's B); the Brazilian tensile stress; the record-interval rule of the lab tests."""
from __future__ import annotations

import numpy as np

from criteria.intact import mohr_coulomb_c_phi


# Trimmed affine fit: a particle whose residual exceeds median + TRIM_MADS x (scaled MAD)
# of the kept particles' residuals is left out, and the fit repeated.
TRIM_MADS = 6.0


def homogeneous_strain(pos0: np.ndarray, pos: np.ndarray, trim_mads: float = TRIM_MADS,
                       max_rounds: int = 5) -> np.ndarray:
    """(3, 3) small-strain tensor (compression positive) of the best-fit affine map
    u = H x + c of the particle displacements, robust to a few particles that do not
    follow the sample (a surface particle whose last bond broke and that was thrown off).

    Least squares over all particles, then trimmed: particles whose residual |u - H x - c|
    exceeds median + ``trim_mads`` x 1.4826 MAD of the kept particles' residuals (plus
    1e-9 of the rms displacement, so an exactly affine field drops nobody) are left out
    and the fit repeated, at most ``max_rounds`` times: a single thrown-off particle moves
    far more than the sample and drags a plain least-squares lateral strain, hence nu,
    off; the trimmed fit does not depend on ``trim_mads`` over a wide range.
    ``trim_mads`` = inf: plain least squares. Used where a face is free (no wall to
    measure), e.g. lateral strain in a uniaxial test.
    """
    x = np.asarray(pos0, float)
    u = np.asarray(pos, float) - x
    if x.ndim != 2 or x.shape[1] != 3 or u.shape != x.shape:
        raise ValueError(f"homogeneous_strain: positions must be two (N, 3) arrays, got {x.shape} and {u.shape}")
    keep = np.ones(x.shape[0], bool)
    floor = 1e-9 * np.sqrt(np.mean(np.sum((u - u.mean(0)) ** 2, axis=1)))
    for _ in range(max_rounds):
        a = np.hstack([x - x[keep].mean(0), np.ones((x.shape[0], 1))])
        h, *_ = np.linalg.lstsq(a[keep], u[keep], rcond=None)
        if not np.isfinite(trim_mads):
            break
        r = np.linalg.norm(u - a @ h, axis=1)
        med = np.median(r[keep])
        new = r <= med + trim_mads * 1.4826 * np.median(np.abs(r[keep] - med)) + floor
        if np.array_equal(new, keep) or new.sum() < 4:
            break
        keep = new
    grad = h[:3].T  # du_i/dx_j
    return -0.5 * (grad + grad.T)


def peak(stress: np.ndarray) -> tuple[int, float]:
    """Index and value of the maximum of a stress curve."""
    s = np.asarray(stress, float)
    if s.size == 0:
        raise ValueError("empty stress curve")
    k = int(np.nanargmax(s))
    return k, float(s[k])


def crossing(stress: np.ndarray, strain: np.ndarray, level: float = 0.5) -> tuple[int, float]:
    """First point of the rising branch (up to the peak) where the stress reaches ``level``
    x peak: (index k, strain there linearly interpolated between rows k - 1 and k; the
    first row's strain if k = 0)."""
    s = np.asarray(stress, float)
    e = np.asarray(strain, float)
    kp, sp = peak(s)
    target = level * sp
    k = int(np.argmax(s[: kp + 1] >= target))
    if k == 0:
        return 0, float(e[0])
    f = (target - s[k - 1]) / (s[k] - s[k - 1])
    return k, float(e[k - 1] + f * (e[k] - e[k - 1]))


def secant_modulus(stress: np.ndarray, strain: np.ndarray, level: float = 0.5) -> tuple[float, int]:
    """Secant modulus (Pa) at ``level`` x peak on the rising branch: stress / strain at the
    first point where the stress reaches level x peak (``crossing``). Stresses and
    strains measured from the start of the loading stage. Returns (E, index)."""
    s = np.asarray(stress, float)
    e = np.asarray(strain, float)
    _, sp = peak(s)
    if not sp > 0:
        raise ValueError("stress curve never rises above zero: no modulus")
    k, ek = crossing(s, e, level)
    if k == 0:
        return float(s[0] / e[0]) if e[0] else float("nan"), 0
    return float(level * sp / ek), k


def tangent_modulus(stress: np.ndarray, strain: np.ndarray, lo: float = 0.3, hi: float = 0.6) -> float:
    """Tangent modulus (Pa): least-squares slope of stress vs strain between lo and hi x peak."""
    s = np.asarray(stress, float)
    e = np.asarray(strain, float)
    kp, sp = peak(s)
    m = (s[: kp + 1] >= lo * sp) & (s[: kp + 1] <= hi * sp)
    if m.sum() < 2:
        raise ValueError(f"fewer than 2 points between {lo} and {hi} x peak: record more often")
    return float(np.polyfit(e[: kp + 1][m], s[: kp + 1][m], 1)[0])


def poisson_ratio(axial: np.ndarray, lateral: np.ndarray, stress: np.ndarray, lo: float = 0.3, hi: float = 0.6) -> float:
    """Poisson's ratio -d(lateral)/d(axial) (compression positive strains) fitted between
    lo and hi x peak stress on the rising branch."""
    s = np.asarray(stress, float)
    kp, sp = peak(s)
    m = (s[: kp + 1] >= lo * sp) & (s[: kp + 1] <= hi * sp)
    if m.sum() < 2:
        raise ValueError(f"fewer than 2 points between {lo} and {hi} x peak: record more often")
    return float(-np.polyfit(np.asarray(axial)[: kp + 1][m], np.asarray(lateral)[: kp + 1][m], 1)[0])


def mohr_coulomb_fit(sigma3, sigma1) -> dict:
    """Fit sigma_1 = C0 + q sigma_3 (least squares; docs/model.md §9) and return
    C0, q, friction angle phi (deg) and cohesion c (``criteria.intact.mohr_coulomb_c_phi``),
    in the units of the input stresses."""
    s3 = np.asarray(sigma3, float)
    s1 = np.asarray(sigma1, float)
    if s3.size < 2 or np.ptp(s3) == 0:
        raise ValueError("a Mohr-Coulomb fit needs at least two different confining stresses")
    q, c0 = np.polyfit(s3, s1, 1)
    if not q > 1:
        raise ValueError(f"Mohr-Coulomb fit gives q = {q:.3f} <= 1 (strength not rising with confinement)")
    c, phi = mohr_coulomb_c_phi(c0, q)
    return {"C0": float(c0), "q": float(q), "friction_deg": float(np.degrees(phi)), "cohesion": float(c)}


def line_fit(x, y) -> tuple[float, float, float]:
    """Least-squares line y = a + b x: (slope b, intercept a, R^2; 1 if y is constant)."""
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    b, a = np.polyfit(x, y, 1)
    pred = a + b * x
    ss = float(np.sum((y - y.mean()) ** 2))
    r2 = 1 - float(np.sum((y - pred) ** 2)) / ss if ss > 0 else 1.0
    return float(b), float(a), r2


def fit_friction(normal_MPa, peak_MPa) -> dict:
    """Coulomb fit tau_peak = c + sigma_n tan(phi) by least squares (two or more normal
    stresses): friction_deg, cohesion_MPa, r2. With one normal stress: the secant angle
    atan(tau / sigma_n) (cohesion taken as 0), ``friction_method`` says which."""
    s = np.asarray(normal_MPa, float).ravel()
    t = np.asarray(peak_MPa, float).ravel()
    if s.size != t.size or s.size == 0:
        raise ValueError(f"fit_friction: need equal, non-empty normal and peak lists, got {s.size} and {t.size}")
    if not (np.all(np.isfinite(s)) and np.all(np.isfinite(t)) and np.all(s > 0)):
        raise ValueError(f"fit_friction: normal stresses must be finite and > 0 and peaks finite, got {s}, {t}")
    if np.unique(s).size < 2:
        phi = float(np.degrees(np.arctan(np.mean(t / s))))
        return {"friction_deg": phi, "cohesion_MPa": 0.0, "r2": None,
                "friction_method": "secant atan(peak / normal) at one normal stress (cohesion 0)"}
    slope, c, r2 = line_fit(s, t)
    return {"friction_deg": float(np.degrees(np.arctan(slope))), "cohesion_MPa": float(c), "r2": r2,
            "friction_method": f"least-squares Coulomb line through {s.size} normal stresses"}


def fit_B(sigma, closure, lo_Pa: float, hi_Pa: float) -> dict:
    """K_n = d sigma / d closure = B sigma, i.e. ln sigma = a + B closure: least-squares
    slope over lo_Pa <= sigma <= hi_Pa. Returns B_per_mm, r2, the range (MPa) and the
    points used."""
    s = np.asarray(sigma, float)
    c = np.asarray(closure, float)
    use = (s >= lo_Pa) & (s <= hi_Pa) & (s > 0)
    if use.sum() < 3:
        raise ValueError(f"fit_B: fewer than 3 points between {lo_Pa / 1e6} and {hi_Pa / 1e6} MPa")
    y = np.log(s[use])
    x = c[use]
    if np.ptp(x) <= 0:
        raise ValueError("fit_B: the closure does not change over the fit range (no joint response)")
    b, _, r2 = line_fit(x, y)
    return {"B_per_mm": float(b) / 1e3, "r2": r2, "fit_range_MPa": [lo_Pa / 1e6, hi_Pa / 1e6], "fit_points": int(use.sum())}


def brazilian_tensile(force_N, diameter: float, thickness: float, arc_deg: float | None = None):
    """Tensile strength (Pa) from the peak load P (N) of a disc D x t (m): the ISRM
    formula 2 P / (pi D t); with ``arc_deg`` = 2 alpha, Hondros' stress at the centre for
    a radial pressure over two arcs of 2 alpha whose resultant is P:
    2 P / (pi D t) (sin 2 alpha - alpha) / sin alpha (0.964 x ISRM at 20 deg). A float for a scalar P, an array
    for an array of loads (a curve)."""
    s = 2 * np.asarray(force_N, float) / (np.pi * diameter * thickness)
    if arc_deg is not None:
        a = np.radians(arc_deg) / 2
        s = s * (np.sin(2 * a) - a) / np.sin(a)
    return float(s) if s.ndim == 0 else s


# Steps between the rows of a test history: ``steps / rows``, clamped to 10-2,000.
RECORD_EVERY_MIN, RECORD_EVERY_MAX = 10, 2000


def record_interval(steps: float, rows: float) -> int:
    """Steps between history rows for about ``rows`` rows over a span of ``steps`` steps."""
    return int(max(RECORD_EVERY_MIN, min(RECORD_EVERY_MAX, steps / rows)))
