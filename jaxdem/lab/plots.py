"""Plots of lab tests (PNG files): stress-strain curves and cracks, the Brazilian load
curve, the Mohr-Coulomb fit, direct shear and joint closure curves. ``plot(result,
path)`` draws a result's own figure.

The figures are ``matplotlib.figure.Figure`` objects drawn straight to their files: no
pyplot figure, no change of the session's backend (a notebook that imports the lab keeps
its inline plots; a machine without a display needs none).
"""
from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from jaxdem.lab import measure
from jaxdem.lab.results import JointTestResult, LabResult
from jaxdem.provenance import atomic_path


def save_figure(fig, path) -> Path:
    """Lay out, write (PNG at 110 dpi, parent folders made) and close ``fig`` (a pyplot
    figure is closed too); returns the path."""
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:  # a reader never sees half a PNG
        fig.savefig(tmp, dpi=110, format=path.suffix.lstrip(".") or "png")
    plt.close(fig)
    return path


def _figure(ncols: int, figsize):
    fig = Figure(figsize=figsize)
    return fig, fig.subplots(1, ncols)


def _cracks(ax, x, rows, xlabel: str) -> None:
    """Broken bonds by mode against ``x`` on ``ax``."""
    ax.plot(x, rows["broken_tensile"], label="tensile")
    ax.plot(x, rows["broken_shear"], label="shear")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("broken bonds")
    ax.legend()


def compression(result: LabResult, path) -> Path:
    """Axial stress against axial, lateral and volumetric strain; cracks against axial strain."""
    r = result.stages[-1].rows
    ax_strain = r["wall_strain"][:, 2] * 100  # sigma_1 = z (the biaxial test's y follows it)
    s1 = r["stress_Pa"][:, 2] / 1e6
    free = result.summary.get("sigma3_MPa", 0) == 0
    lat = (r["fit_strain"] if free else r["wall_strain"])[:, 0] * 100
    vol = r["volumetric_strain"] * 100
    fig, (a, b) = _figure(2, (10, 4))
    a.plot(ax_strain, s1, label="axial")
    a.plot(lat, s1, label="lateral (x)")
    a.plot(vol, s1, label="volumetric")
    a.set_xlabel("strain, % (compression +)")
    a.set_ylabel("sigma_1, MPa")
    a.set_title(f"{result.test}: peak {result.summary['peak_MPa']:.2f} MPa")
    a.legend()
    _cracks(b, ax_strain, r, "axial strain, %")
    return save_figure(fig, path)


def brazilian(result: LabResult, path) -> Path:
    """Load as 2 P / (pi D t) against platen closure / D, and cracks against closure."""
    r, s = result.stages[-1].rows, result.summary
    jaws = "jaw_force_N" in r
    force = r["jaw_force_N"] if jaws else r["force_N"][:, 2]
    closure = (r["jaw_strain"] if jaws else r["wall_strain"][:, 2]) * 100
    isrm = measure.brazilian_tensile(force, s["disc_D_m"], s["disc_t_m"]) / 1e6
    fig, (a, b) = _figure(2, (10, 4))
    a.plot(closure, isrm)
    a.set_xlabel("platen closure / D, %")
    a.set_ylabel("2 P / (pi D t), MPa")
    a.set_title(f"brazilian ({s.get('loading', '')}, t/D {s.get('disc_t_over_D', 0):.2f}): "
                f"sigma_t = 2P/(pi D t) {s['peak_MPa']:.2f} MPa")
    _cracks(b, closure, r, "platen closure / D, %")
    return save_figure(fig, path)


def direct_shear(result: JointTestResult, path) -> Path:
    """Shear stress and normal displacement against shear displacement."""
    r = result.rows["shear"]
    s = result.summary
    fig, (a, b) = _figure(2, (9, 3.6))
    u = 1e3 * r["shear_displacement_m"]
    a.plot(u, r["shear_stress_Pa"] / 1e6)
    a.axhline(s["joint_friction"] * s["normal_MPa"], ls=":", c="k", lw=0.8, label=r"$\mu_J \sigma_n$")
    a.set(xlabel="shear displacement (mm)", ylabel="shear stress (MPa)",
          title=f"direct shear, $\\sigma_n$ = {s['normal_MPa']:g} MPa")
    a.legend()
    b.plot(u, 1e3 * r["normal_displacement_m"])
    b.set(xlabel="shear displacement (mm)", ylabel="normal displacement (mm, + dilation)")
    return save_figure(fig, path)


def joint_normal(result: JointTestResult, path) -> Path:
    """Axial stress against joint closure, linear and log stress."""
    c = result.rows["closure"]
    s = result.summary
    fig, (a, b) = _figure(2, (9, 3.6))
    x = 1e3 * c["closure_m"]
    a.plot(x, c["axial_stress_Pa"] / 1e6)
    a.set(xlabel="joint closure (mm)", ylabel="normal stress (MPa)", title="joint normal stiffness test")
    b.semilogy(x, c["axial_stress_Pa"] / 1e6)
    b.set(xlabel="joint closure (mm)", ylabel="normal stress (MPa, log)",
          title=f"B = {s['B_per_mm']:.3g} /mm (R$^2$ {s['r2']:.3f})")
    return save_figure(fig, path)


def mohr_coulomb(props: dict, path) -> Path:
    """Triaxial peaks against sigma_3 with the fitted line sigma_1 = C0 + q sigma_3."""
    s3 = np.asarray(props["triaxial_sigma3_MPa"])
    s1 = np.asarray(props["triaxial_peak_MPa"])
    x = np.linspace(0, s3.max() * 1.1, 50)
    fig, a = _figure(1, (5, 4))
    a.plot(s3, s1, "o", label="simulated peaks")
    a.plot(x, props["C0_MPa"] + props["q"] * x, "-",
           label=f"c = {props['cohesion_MPa']:.2f} MPa, phi = {props['friction_deg']:.1f} deg")
    a.set_xlabel("sigma_3, MPa")
    a.set_ylabel("sigma_1 at peak, MPa")
    a.legend()
    return save_figure(fig, path)


PLOTS = {"brazilian": brazilian, "direct-shear": direct_shear, "joint-normal": joint_normal}


def plot(result, path) -> Path:
    """The figure of a result's test (compression tests: ``compression``)."""
    return PLOTS.get(result.test, compression)(result, path)


stress_strain = plot  # the stress-strain figure of a compression or Brazilian result
