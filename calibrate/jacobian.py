"""Derivatives of the calibration residuals with respect to the free parameters.

Reverse mode through a whole lab test is useless (the tangent grows about x10 every 350
steps once contacts open and bonds break: docs/differentiability.md), so the Jacobian is
put together from two kinds of columns, in a basis of directions of the coordinates u:

* **Exact directions**, from two scalings of the model's equations (docs/calibration.md):

  - *similarity*: every modulus, bond strength (and joint stiffness) and the density x s,
    timestep unchanged. The equations of motion are those of the original run with every
    force and stress x s and the same positions: every stress property x s (UCS, Brazilian
    tensile strength, E), every strain-like property unchanged (nu). So along this
    direction d ln y / d ln s = 1 or 0, exactly. Not claimed for the properties of tests
    with imposed stresses (triaxial confinements, joint normal stresses: they do not
    scale), which get differences along it.
  - *elastic*: the moduli and the density x s, the strengths unchanged. Exact for the
    uniaxial properties while no bond breaks (the run is then linear-elastic with
    Coulomb contacts, every force x s): used only at points whose uniaxial runs ended
    with no broken bond (``Evaluation.elastic``).

  Both are exact for the equations; in floating point the runs differ by rounding, which
  the chaotic dynamics amplify (a damping sign flip at a velocity reversal): measured
  on the 300-particle cube, x 1.3 moves E by 0.03-0.09 % and the peak by 0.3 % from
  exact proportionality (x 2 is bitwise exact: tests/test_lab.py), which is this
  sample's noise, not a bias of the direction.

* **Differences** along the remaining basis directions (coordinate axes): forward
  differences of the seed-mean properties over a step ``h`` in u (3 %: the macro
  property's slope over a few-per-cent change, not its chaotic local derivative), then
  Broyden's secant update after every step of the optimiser (no new runs), restricted to
  the entries that are not exact.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calibrate.history import Evaluation
from calibrate.space import STRESS_LIKE
from calibrate.targets import PROPERTIES

# Properties that scale with every stress (exponent 1) or do not change (0) under the
# similarity, for tests without imposed stresses (uniaxial and Brazilian).
SIMILARITY_SLOPES = {"UCS_MPa": 1.0, "tensile_MPa": 1.0, "E_GPa": 1.0, "nu": 0.0}
ELASTIC_SLOPES = {"UCS_MPa": 1.0, "E_GPa": 1.0, "nu": 0.0}
_MODULI = ("E_c", "Ebar_c")
_JOINT_STIFFNESS = ("joint_k_n", "joint_k_s")


@dataclass(frozen=True)
class Direction:
    """A direction of u with exact log-slopes {property: d ln y / d alpha} for the
    properties it is exact for; ``elastic_only``: valid only at elastic points."""

    name: str
    vector: np.ndarray
    slopes: dict
    elastic_only: bool = False


def _moves(space, fields_) -> np.ndarray | None:
    """The u-direction that multiplies each of ``fields_`` by e^alpha (a field follows its
    tie leader), or None if one of them is neither free nor tied to a free log parameter
    (nor fixed at 0)."""
    v = np.zeros(len(space.names))
    log = space.log
    for f in fields_:
        leader = space.ties.get(f, f)
        if leader not in space.names and getattr(space.start, leader) == 0:
            continue  # a fixed zero (no strength spread) scales trivially
        if leader not in space.names or not log[space.names.index(leader)]:
            return None
        v[space.names.index(leader)] = 1.0
    return v


def exact_directions(space, target_names) -> list[Direction]:
    """The exact directions available in ``space`` for these targets (see the module docstring)."""
    if not space.scale_density or "Ebar_c" not in space.names:
        return []  # the density must follow the moduli (it follows Ebar_c)
    from dataclasses import fields
    from jaxdem.params import MicroParams
    have = {f.name for f in fields(MicroParams)}
    groups = {PROPERTIES[n].group for n in target_names}
    out = []
    stress = [f for f in STRESS_LIKE if f in have and (f not in _JOINT_STIFFNESS or groups & {"joint_normal",
                                                                                             "direct_shear"})]
    v = _moves(space, stress)
    if v is not None:
        out.append(Direction("similarity", v, {n: s for n, s in SIMILARITY_SLOPES.items() if n in target_names}))
    v = _moves(space, _MODULI)
    if v is not None and not groups & {"joint_normal", "direct_shear"}:
        out.append(Direction("elastic", v, {n: s for n, s in ELASTIC_SLOPES.items() if n in target_names},
                             elastic_only=True))
    return out


def basis(space, directions: list[Direction]) -> tuple[np.ndarray, list[str]]:
    """(D, labels): the exact directions then coordinate axes completing a basis (axes of
    parameters outside every exact direction first). D: (n, n), columns are directions."""
    n = len(space.names)
    cols = [d.vector for d in directions]
    labels = [d.name for d in directions]
    touched = np.zeros(n, bool)
    for d in directions:
        touched |= d.vector != 0
    order = [j for j in range(n) if not touched[j]] + [j for j in range(n) if touched[j]]
    for j in order:
        e = np.zeros(n)
        e[j] = 1.0
        trial = np.column_stack(cols + [e])
        if np.linalg.matrix_rank(trial, tol=1e-9) == trial.shape[1]:
            cols.append(e)
            labels.append(f"d/du[{space.names[j]}]")
        if len(cols) == n:
            break
    return np.column_stack(cols), labels


def difference_columns(space, target_names, names) -> np.ndarray:
    """(n,) bool: the basis columns that are the coordinate axes of the free parameters
    ``names`` (for ``SecantJacobian.estimate(only=)``); a name that is not free, or whose
    axis an exact direction replaces, is a ValueError naming it."""
    directions = exact_directions(space, target_names)
    _, labels = basis(space, directions)
    cols = np.zeros(len(labels), bool)
    for name in names:
        if name not in space.names:
            raise ValueError(f"difference: {name!r} is not a free parameter (free: {', '.join(space.names)})")
        if f"d/du[{name}]" not in labels:
            raise ValueError(f"difference: {name!r} has no column of its own (the exact directions "
                             f"{', '.join(d.name for d in directions)} span it)")
        cols[labels.index(f"d/du[{name}]")] = True
    return cols


class SecantJacobian:
    """The residual Jacobian dr/du of an ``Objective``: exact columns plus differences and
    Broyden updates (module docstring). ``J`` is (m, n) in u."""

    def __init__(self, objective, h: float = 0.03):
        if not 0 < h < 1:
            raise ValueError(f"difference step h = {h} must be in (0, 1) (a step in u)")
        self.obj = objective
        self.h = h
        self.directions = exact_directions(objective.space, objective.names)
        self.D, self.labels = basis(objective.space, self.directions)
        self.Dinv = np.linalg.inv(self.D)
        m, n = len(objective.targets), len(objective.space.names)
        self.JB = np.full((m, n), np.nan)    # in the basis: column k = dr / d alpha_k
        self.exact = np.zeros((m, n), bool)  # entries given by an exact direction
        self.differenced = np.zeros(n, bool)

    def columns_of(self, names) -> np.ndarray:
        """``difference_columns`` of this Jacobian's space and targets."""
        return difference_columns(self.obj.space, self.obj.names, names)

    @property
    def J(self) -> np.ndarray:
        return self.JB @ self.Dinv

    def _exact_entries(self, ev: Evaluation):
        """Set the exact entries at ``ev``: d r_i / d alpha = w_i / |t_i| x slope x y_i."""
        self.exact[:] = False
        for k, d in enumerate(self.directions):
            if d.elastic_only and not ev.elastic:
                continue
            for i, t in enumerate(self.obj.targets):
                if t.name in d.slopes:
                    self.JB[i, k] = t.weight / abs(t.value) * d.slopes[t.name] * ev.properties[i]
                    self.exact[i, k] = True

    def estimate(self, ev: Evaluation, only=None) -> np.ndarray:
        """The Jacobian at ``ev``: exact entries, forward differences for every column that
        is not exact in all rows (one evaluation each); ``only`` (n,) bool: difference just
        those columns (the rest as they are). Returns J (m, n)."""
        self._exact_entries(ev)
        lo, hi = self.obj.space.u_bounds
        for k in range(self.D.shape[1]):
            if self.exact[:, k].all() or (only is not None and not only[k]):
                continue
            d = self.D[:, k]
            step = self.h
            if np.any((ev.u + step * d > hi + 1e-12) & (d != 0)):
                step = -step  # at an upper bound: difference backwards
            col = None
            for s in (step, -step):  # a run that cannot measure a property: try the other side
                e2 = self.obj(ev.u + s * d, kind="jacobian")
                alpha = float((e2.u - ev.u) @ d / (d @ d))
                if alpha != 0 and np.all(np.isfinite(e2.residuals)):
                    col = (e2.residuals - ev.residuals) / alpha
                    break
            if col is None:
                col = np.zeros(len(ev.residuals))  # no information: the direction stays out of the step
            keep = ~self.exact[:, k]
            self.JB[keep, k] = col[keep]
            self.differenced[k] = True
        return self.J

    def regress(self, evaluations, centre: Evaluation, radius: float = 0.2) -> np.ndarray:
        """The Jacobian at ``centre`` from earlier evaluations (a previous run's history),
        no runs: exact entries as in ``estimate``, every other entry from a weighted
        least-squares fit of an affine model r = r0 + JB alpha over the evaluations,
        weights 1 / (1 + (|u - u_c| / radius)^2). The intercept r0 is fitted too, one per
        ``Evaluation.source`` (the runs of another resolution, sample or start sit at another
        level, and only their slopes carry over), so the centre's own noise is averaged like
        everyone else's; with many more points than columns the fit averages the runs'
        noise that a forward difference keeps.
        Returns (n,) bool: the basis columns it did not determine, because no point moves
        along them (a parameter the earlier run held fixed) - for ``estimate(only=)``; all
        True (nothing changed) where the other columns are not spanned either."""
        n = self.D.shape[1]
        pts = [e for e in evaluations if np.all(np.isfinite(e.residuals))]
        if not pts:
            return np.ones(n, bool)
        du = np.stack([e.u - centre.u for e in pts])
        A = du @ self.Dinv.T                       # (K, n): the points in the basis
        R = np.stack([e.residuals for e in pts])   # (K, m)
        missing = np.abs(A).max(axis=0) < 1e-12
        sw = np.sqrt(1.0 / (1.0 + (np.linalg.norm(du, axis=1) / radius) ** 2))
        sources = sorted({e.source for e in pts})
        levels = np.array([[e.source == g for g in sources] for e in pts], float)  # one intercept each
        JB, exact = self.JB.copy(), self.exact.copy()
        self._exact_entries(centre)
        for i in range(R.shape[1]):
            free = ~self.exact[i] & ~missing
            known = self.exact[i]
            y = R[:, i] - A[:, known] @ self.JB[i, known]
            X = np.column_stack([levels, A[:, free]])
            if len(pts) < X.shape[1]:
                rank = -1
            else:
                coef, _, rank, _ = np.linalg.lstsq(X * sw[:, None], y * sw, rcond=None)
            if rank < X.shape[1]:
                self.JB, self.exact = JB, exact
                return np.ones(n, bool)
            self.JB[i, free] = coef[levels.shape[1]:]
        self.differenced |= ~missing
        return missing & ~self.exact.all(axis=0)

    def update(self, old: Evaluation, new: Evaluation) -> np.ndarray:
        """Broyden's update from the step old -> new (no runs): each row's inexact entries
        change least (Euclidean) so that J (u_new - u_old) = r_new - r_old; then the exact
        entries are set at ``new``."""
        if not np.all(np.isfinite(new.residuals)):
            return self.J  # nothing measured there: keep the Jacobian
        dv = self.Dinv @ (new.u - old.u)
        dr = new.residuals - old.residuals
        if np.all(np.isfinite(dr)) and np.any(dv != 0):
            pred = self.JB @ dv
            for i in range(self.JB.shape[0]):
                free = ~self.exact[i]
                denom = float(dv[free] @ dv[free])
                if denom > 1e-30:
                    self.JB[i, free] += (dr[i] - pred[i]) * dv[free] / denom
        self._exact_entries(new)
        return self.J

    def property_derivatives(self, ev: Evaluation) -> dict:
        """{property: {parameter: d property / d u_parameter}} at ``ev`` (u = ln p for log
        parameters: d y / d ln p), from the current J."""
        J = self.J
        out = {}
        for i, t in enumerate(self.obj.targets):
            scale = abs(t.value) / t.weight
            out[t.name] = {p: float(J[i, j] * scale) for j, p in enumerate(self.obj.space.names)}
        return out
