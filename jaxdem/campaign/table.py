"""The campaign's table: one row per test of the plan, in the criteria data format.

Columns: ``sigma1_MPa, sigma2_MPa, sigma3_MPa, sigma_I_MPa, sigma_c_MPa, F11, F22, F33,
system`` (``criteria.data``; ``python -m criteria fit`` reads the table as it is), then
``test`` (the kind), ``status`` (done, failed, blocked; capped: the plan's
``max_sigma2_steps`` cut the sigma_2 tests at a sigma_3), ``sigma_I_source``,
``peak_reached``, ``end_reason``, ``result_file`` (relative to the campaign folder),
``key`` and ``cause``. A failed or blocked test keeps its row, its strength left empty
and its cause given; ``criteria.data.load`` leaves out the rows whose status is not done
and says which.

sigma1 is the peak of sigma_1 (z); a biaxial row's sigma2 is its sigma1 (sigma_2 follows
sigma_1). sigma_c is the UCS of the campaign's intact uniaxial test. sigma_I, the intact
block's strength at the row's (sigma_2, sigma_3): an intact row's own strength; for a
jointed row, the intact test at the same (sigma_2, sigma_3) where the plan has one
(``sigma_I_source`` "test": the grids share sigma_2 = sigma_3 + k step UCS); else, where
the row's sigma_2 lies between two intact tests at its sigma_3 no more than a plan step
apart in sigma_2 (the intact biaxial test counts, at sigma_2 = its strength), the straight
line between them ("interpolated": the jointed biaxial rows, whose sigma_2 is their own
strength); else Modified Lade fitted to the intact tests ("lade"). Why the line first:
docs/database.md, "The table". Only intact rows that are strengths (``criteria.data.is_strength``)
serve. A done test whose peak is below its confinement (sigma_2; a biaxial test's sigma_3)
is a failed row: no strength datum.
"""
from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from criteria import data as cdata
from criteria.data import COLUMNS
from criteria.plan import sigma2_values
from jaxdem.campaign import manifest
from jaxdem.campaign.manifest import BIAXIAL
from jaxdem.campaign.plan import INTACT, Plan
from jaxdem.provenance import write_text_atomic

TABLE = "database.csv"
TABLE_SO_FAR = "database_so_far.csv"  # the ended tests of a campaign still running (``--table-so-far``)
EXTRA = ("system", "test", "status", "sigma_I_source", "peak_reached", "end_reason", "result_file", "key", "cause")
HEADER = COLUMNS + EXTRA
LADE_STARTS = 4


def lade_min_tests() -> int:
    """The fewest intact tests Modified Lade can be fitted to (``criteria.fit.min_tests``)."""
    from criteria import fit, intact

    return fit.min_tests(intact.CRITERIA["lade"].m)


def _lade(intact_rows):
    """sigma_I(sigma_2, sigma_3) in MPa from Modified Lade fitted (gradient descent) to the
    intact rows, or None with fewer than ``lade_min_tests()`` of them."""
    if len(intact_rows) < lade_min_tests():
        return None
    from criteria import fit, intact

    s = np.array([[r["sigma1_MPa"], r["sigma2_MPa"], r["sigma3_MPa"]] for r in intact_rows]) * 1e6
    d = cdata.make(s[:, 0], s[:, 1], s[:, 2], source="campaign intact tests")
    theta = fit.fit_gd(intact.CRITERIA["lade"], d, starts=LADE_STARTS, seed=0).theta
    return lambda s2, s3: float(intact.sigma_I("lade", theta, s2 * 1e6, s3 * 1e6)) / 1e6


def _interpolator(intact_rows, step_MPa: float):
    """sigma_I(sigma_2, sigma_3) in MPa on the straight line between the two intact tests
    at that sigma_3 (the same float: the grids share it) that bracket sigma_2, at most
    ``step_MPa`` apart in sigma_2 (so a missing test is not bridged); None where there are none."""
    by_s3 = {}
    for w in intact_rows:
        by_s3.setdefault(w["sigma3_MPa"], []).append((w["sigma2_MPa"], w["sigma1_MPa"]))
    grids = {s3: np.array(sorted(pts)) for s3, pts in by_s3.items()}

    def at(s2: float, s3: float):
        g = grids.get(s3)
        if g is None or len(g) < 2 or not g[0, 0] <= s2 <= g[-1, 0]:
            return None
        j = min(max(int(np.searchsorted(g[:, 0], s2)), 1), len(g) - 1)
        (x0, y0), (x1, y1) = g[j - 1], g[j]
        if not 0 < x1 - x0 <= step_MPa * (1 + 1e-9):  # a gap (a test missing), or two tests at one sigma_2
            return None
        return float(y0 + (y1 - y0) * (s2 - x0) / (x1 - x0))
    return at


def intact_strength(intact_rows, step_MPa: float):
    """The table's rule for sigma_I where no intact test sits at a row's stresses, as a function
    ``at(sigma_2, sigma_3) -> (MPa, source)``: the line between the bracketing intact tests
    ("interpolated", ``_interpolator``), else Modified Lade fitted to the intact rows ("lade",
    fitted at the first need); ``(None, None)`` where neither serves (no bracketing pair, and
    fewer than ``lade_min_tests()`` intact tests). step_MPa <= 0: Lade only."""
    between = _interpolator(intact_rows, step_MPa)
    lade = []

    def at(s2: float, s3: float):
        v = between(s2, s3)
        if v is not None:
            return v, "interpolated"
        if not lade:
            lade.append(_lade(intact_rows))
        return (None, None) if lade[0] is None else (lade[0](s2, s3), "lade")
    return at


def _order(plan: Plan, r: dict):
    s = r.get("spec") or r
    step = s["step"]
    return plan.blocks.index(s["block"]), s["sigma3_index"], step == BIAXIAL, step


def build(results: list[dict], plan: Plan, so_far: bool = False) -> list[dict]:
    """Table rows (dicts over HEADER) of the campaign's task results, in plan order:
    block (intact first), sigma_3, sigma_2 upward, the biaxial test last. ``so_far``: the
    results of a campaign still running: a row whose sigma_I needs more intact tests than
    have ended is "waiting", not failed."""
    results = sorted((r for r in results if r["status"] not in ("not planned", "pending")),
                     key=lambda r: _order(plan, r))
    ucs = next((r for r in results if r["status"] == "done" and r["spec"]["block"] == INTACT
                and r["spec"]["kind"] == "uniaxial"), None)
    sigma_c = ucs["summary"]["peak_MPa"] if ucs else None
    rows = []
    for r in results:
        row = dict.fromkeys(HEADER, "")
        if "spec" not in r:  # blocked: its stresses could not be decided
            row.update(system=r["block"], test="biaxial" if r["step"] == BIAXIAL else "sigma_2 tests",
                       status="blocked", cause=r["cause"])
            rows.append(row)
            continue
        s, summ = r["spec"], r["summary"] or {}
        row.update(system=s["block"], test=s["kind"], status=r["status"], key=r["key"], cause=r["cause"] or "",
                   result_file=str(Path(manifest.RESULTS) / f"{r['key']}.json"),
                   sigma3_MPa=s["sigma3_MPa"], sigma2_MPa="" if s["kind"] == "biaxial" else s["sigma2_MPa"],
                   sigma_c_MPa="" if sigma_c is None else sigma_c)
        if r["status"] == "done":
            peak = summ["peak_MPa"]
            row.update(sigma1_MPa=peak, sigma2_MPa=peak if s["kind"] == "biaxial" else s["sigma2_MPa"],
                       peak_reached=summ.get("peak_reached"), end_reason=summ.get("end_reason"),
                       F11=summ.get("F11", 0.0), F22=summ.get("F22", 0.0), F33=summ.get("F33", 0.0))
            floor, name = (s["sigma3_MPa"], "sigma_3") if s["kind"] == "biaxial" else (s["sigma2_MPa"], "sigma_2")
            if peak < floor:  # no strength above the confinement: not a data point
                row.update(status="failed", sigma1_MPa="", sigma2_MPa="" if s["kind"] == "biaxial" else floor,
                           cause=f"peak sigma_1 {peak:.6g} MPa below {name} {floor:.6g} MPa: the block had no "
                                 f"strength left above its {name} (final: the result file says done)")
        rows.append(row)
        if r["status"] == "done" and s["kind"] == "biaxial" and sigma_c is not None:
            n = len(sigma2_values(s["sigma3_MPa"], summ["peak_MPa"], sigma_c, plan.sigma2_step_fraction))
            if n > plan.max_sigma2_steps:
                rows.append({**dict.fromkeys(HEADER, ""), "system": s["block"], "test": "sigma_2 tests",
                             "status": "capped", "sigma3_MPa": s["sigma3_MPa"],
                             "cause": f"plan.max_sigma2_steps = {plan.max_sigma2_steps}: {n} tests lie under "
                                      f"this biaxial strength, the first {plan.max_sigma2_steps} were run"})
    intact_done = [w for w in rows if w["system"] == INTACT and cdata.is_strength(w["status"], _cell(w["peak_reached"]))]
    exact = {(w["sigma2_MPa"], w["sigma3_MPa"]): w["sigma1_MPa"] for w in intact_done if w["test"] != "biaxial"}
    sigma_I_at = intact_strength(intact_done, plan.sigma2_step_fraction * sigma_c if sigma_c is not None else 0.0)
    for w in rows:
        if w["status"] != "done":
            continue
        if w["system"] == INTACT:
            w.update(sigma_I_MPa=w["sigma1_MPa"], sigma_I_source="self")
        elif (w["sigma2_MPa"], w["sigma3_MPa"]) in exact and w["test"] != "biaxial":
            w.update(sigma_I_MPa=exact[(w["sigma2_MPa"], w["sigma3_MPa"])], sigma_I_source="test")
        else:
            s_I, source = sigma_I_at(w["sigma2_MPa"], w["sigma3_MPa"])
            if s_I is None and so_far:
                w.update(status="waiting", cause=f"sigma_I: fewer than {lade_min_tests()} intact tests ended so "
                                                  "far to fit Modified Lade to")
            elif s_I is None:
                w.update(status="failed", cause=f"no sigma_I: fewer than {lade_min_tests()} intact tests ended to "
                                                "fit Modified Lade to")
            else:
                w.update(sigma_I_MPa=s_I, sigma_I_source=source)
    return rows


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return " ".join(str(v).split())


def write(path, rows: list[dict]) -> Path:
    """The table as CSV (HEADER columns), written atomically."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(HEADER)
    for r in rows:
        w.writerow([_cell(r[c]) for c in HEADER])
    write_text_atomic(path, buf.getvalue())
    return Path(path)


def read(path) -> list[dict]:
    """The rows of a table file as strings (the inverse of ``write`` up to types)."""
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))
