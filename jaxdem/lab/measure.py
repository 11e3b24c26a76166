"""Measurements on a sample: strains from particle displacements, peak and moduli on curves."""
from __future__ import annotations

import numpy as np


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
    and the fit repeated, at most ``max_rounds`` times. One thrown-off particle of 2,000
    moved 6.5 mm against the sample's 0.1 mm and took the least-squares lateral strain,
    hence nu, from 0.22 to 0.31; the trimmed fit gives 0.220 for trim_mads from 4 to 12.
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


def secant_modulus(stress: np.ndarray, strain: np.ndarray, level: float = 0.5) -> tuple[float, int]:
    """Secant modulus (Pa) at ``level`` x peak on the rising branch: stress / strain at the
    first point where the stress reaches level x peak (interpolated). Stresses and
    strains measured from the start of the loading stage. Returns (E, index)."""
    s = np.asarray(stress, float)
    e = np.asarray(strain, float)
    kp, sp = peak(s)
    if not sp > 0:
        raise ValueError("stress curve never rises above zero: no modulus")
    target = level * sp
    k = int(np.argmax(s[: kp + 1] >= target))
    if k == 0:
        return float(s[0] / e[0]) if e[0] else float("nan"), 0
    f = (target - s[k - 1]) / (s[k] - s[k - 1])
    ek = e[k - 1] + f * (e[k] - e[k - 1])
    return float(target / ek), k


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
    """Fit sigma_1 = C0 + q sigma_3 (least squares; SPEC section 3) and return
    C0, q, friction angle phi (deg) and cohesion c = C0 (1 - sin phi) / (2 cos phi), in the
    units of the input stresses."""
    s3 = np.asarray(sigma3, float)
    s1 = np.asarray(sigma1, float)
    if s3.size < 2 or np.ptp(s3) == 0:
        raise ValueError("a Mohr-Coulomb fit needs at least two different confining stresses")
    q, c0 = np.polyfit(s3, s1, 1)
    if not q > 1:
        raise ValueError(f"Mohr-Coulomb fit gives q = {q:.3f} <= 1 (strength not rising with confinement)")
    sin_phi = (q - 1) / (q + 1)
    phi = np.arcsin(sin_phi)
    c = c0 * (1 - sin_phi) / (2 * np.cos(phi))
    return {"C0": float(c0), "q": float(q), "friction_deg": float(np.degrees(phi)), "cohesion": float(c)}
