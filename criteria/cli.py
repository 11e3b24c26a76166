"""Command line: python -m criteria tensor | fit | intact-fit | crossval | figures | demo  (lengths mm, stresses MPa).

Bad input anywhere exits with status 2 and one line on stderr.
"""
from __future__ import annotations

import argparse
import math
import sys

from criteria import data as cdata
from criteria import fit, intact, rockmass
from criteria.fracture_tensor import fracture_tensor, principal_components
from criteria.joints import JointSet, parse_orientation
from jaxdem.lab.options import parse_strict
from jaxdem.provenance import dumps

__all__ = ["main"]

ROCKMASS = ("eq10", "eq11", "eq13", "eq14", "he2016", "kulatilake2006")
INTACT = ("mohr-coulomb", "hoek-brown", "drucker-prager", "mogi", "mogi-linear", "lade", "wiebols-cook")


class _UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage dump
        raise _UsageError(f"{self.prog}: {message}")


def _positive(kind):
    def conv(text):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a {'whole ' if kind is int else ''}number") from None
        if not (v > 0 and math.isfinite(v)):
            raise argparse.ArgumentTypeError(f"{text!r} must be > 0")
        return v
    return conv


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="criteria", description="Fracture tensors and 3D rock mass strength criteria.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    t = sub.add_parser("tensor", help="fracture tensor of a joint system in a box")
    t.add_argument("--set", action="append", required=True, metavar="DDD/DD",
                   help="joint set as dip direction/dip in degrees, e.g. 030/15 (repeat for more sets)")
    t.add_argument("--spacing", type=_positive(float), default=42.0, help="joint spacing, mm (default 42)")
    t.add_argument("--count", type=_positive(int), default=3, help="joints per set (default 3)")
    t.add_argument("--edge", type=_positive(float), default=160.0, help="cube edge, mm (default 160)")
    t.add_argument("--radius", type=_positive(float), default=None, help="disc joints of this radius, mm "
                   "(default: persistent)")
    t.add_argument("--json", action="store_true")
    for name, choices in (("fit", ROCKMASS + ("all",)), ("intact-fit", INTACT)):
        f = sub.add_parser(name, help=f"fit a {'rock mass' if name == 'fit' else 'intact'} criterion to DATA")
        f.add_argument("data", metavar="DATA", help="strength data, .csv or .h5")
        f.add_argument("--criterion", required=True, choices=choices,
                       help="all (fit only): every rock mass criterion to the jointed rows, gradient descent "
                       "confirmed by a grid around the optimum, beside the paper's")
        f.add_argument("--method", choices=("gd", "grid", "both"), default=None,
                       help=f"default {'gd' if name == 'intact-fit' else 'both'}; not with --criterion all")
        f.add_argument("--starts", type=_positive(int), default=8, help="gradient-descent starting points")
        f.add_argument("--grid-points", type=_positive(int), default=None,
                       help="grid-search combinations (default 40,000 for intact-fit, 1,000,000 for fit)")
        f.add_argument("--seed", type=int, default=0)
        f.add_argument("--json", action="store_true")
    cv = sub.add_parser("crossval", help="leave-one-joint-system-out cross-validation of a rock mass criterion")
    cv.add_argument("data", metavar="TABLE", help="strength table, .csv or .h5, with a system column")
    cv.add_argument("--criterion", default="eq13", choices=ROCKMASS + ("all",))
    cv.add_argument("--starts", type=_positive(int), default=8, help="gradient-descent starting points")
    cv.add_argument("--drop-small", action="store_true",
                    help="keep systems with one row in every training set instead of refusing the table")
    cv.add_argument("--biaxial", choices=("solved", "measured"), default="solved",
                    help="held-out biaxial rows (sigma_1 = sigma_2): their strength solved for from sigma_3 "
                    "and F with the table's intact rows (default), or predicted at their measured sigma_2")
    cv.add_argument("--seed", type=int, default=0)
    cv.add_argument("--json", action="store_true")
    fg = sub.add_parser("figures", help="the database figures (fits, S_r, cross-validation, intact) of TABLE")
    fg.add_argument("data", metavar="TABLE", help="campaign table (database.csv)")
    fg.add_argument("--out", required=True, help="output folder for the PNG files")
    fg.add_argument("--prefix", default="database_", help="file name prefix (default database_)")
    fg.add_argument("--starts", type=_positive(int), default=8, help="gradient-descent starting points")
    d = sub.add_parser("demo", help="the criteria fitted to the committed database (else a synthetic one)")
    d.add_argument("--out", default="results/criteria_demo", help="output folder")
    d.add_argument("--table", default=None, help="a campaign table, or 'synthetic' (default: the committed "
                   "database data/database/database.csv when it exists, else synthetic)")
    d.add_argument("--noise", type=float, default=0.02, help="relative noise of the synthetic strengths")
    d.add_argument("--seed", type=int, default=0)
    return p


def _tensor(a) -> int:
    radius = None if a.radius is None else a.radius / 1e3
    sets = []
    for text in a.set:
        try:
            dd, dip = parse_orientation(text)
        except ValueError as e:
            raise ValueError(f"--set: {e}") from None
        sets.append(JointSet(dd, dip, a.spacing / 1e3, a.count, radius))
    F = fracture_tensor(sets, [0.0] * 3, [a.edge / 1e3] * 3)
    F11, F22, F33 = (float(x) for x in principal_components(F))
    rows = [[float(x) for x in row] for row in F.tolist()]
    if a.json:
        print(dumps({"F": rows, "F11": F11, "F22": F22, "F33": F33}))
    else:
        print(f"fracture tensor of {' + '.join(a.set)} ({a.count} joints per set, spacing {a.spacing:g} mm, "
              f"{'persistent' if radius is None else f'discs r = {a.radius:g} mm'}) in a {a.edge:g} mm cube")
        print("F (x east, y north, z up):")
        for row in rows:
            print("  " + "  ".join(f"{x:10.6f}" for x in row))
        print(f"F11 (sigma_1, z) = {F11:.6f}   F22 (sigma_2, y) = {F22:.6f}   F33 (sigma_3, x) = {F33:.6f}")
    return 0


def _left_out_note(data) -> str:
    return (f" ({len(data.left_out)} rows whose status is not done left out: {', '.join(map(str, data.left_out))})"
            if data.left_out else "")


def _fit_all(a) -> int:
    from criteria import database

    for flag, value in (("--method", a.method), ("--grid-points", a.grid_points)):
        if value is not None:
            raise ValueError(f"{flag} {value} does not apply to --criterion all (each criterion is fitted by "
                             f"gradient descent and confirmed by a grid around its optimum)")
    data = cdata.load(a.data)
    fits = database.fit_all(data, starts=a.starts, seed=a.seed)
    n = next(iter(fits.values())).n
    if a.json:
        print(dumps({"table": a.data, "n_jointed": n, "left_out_rows": list(data.left_out),
                     "fits": {k: v.to_json() for k, v in fits.items()}}))
        return 0
    print(f"every rock mass criterion fitted to the {n} jointed tests of {a.data}{_left_out_note(data)}")
    for f in fits.values():
        print("  " + f.line())
    return 0


def _crossval(a) -> int:
    from criteria import database

    data = cdata.load(a.data)
    cvs = [database.crossval(data, name, starts=a.starts, seed=a.seed, drop_small=a.drop_small,
                              biaxial=a.biaxial)
           for name in database.resolve_criteria(a.criterion)]
    if a.json:
        obj = [cv.to_json() for cv in cvs]
        out = obj[0] if len(obj) == 1 else {"table": a.data, "crossval": obj}
        out["left_out_rows"] = list(data.left_out)
        print(dumps(out))
        return 0
    print(f"cross-validation on {a.data}{_left_out_note(data)}")
    for cv in cvs:
        for line in cv.lines():
            print("  " + line)
    return 0


def _figures(a) -> int:
    from criteria import plots  # matplotlib: only for the figures

    paths = plots.database_figures(a.data, a.out, prefix=a.prefix, starts=a.starts)
    for p in paths.values():
        print(p)
    return 0


def _fit(a, intact_fit: bool) -> int:
    if a.criterion == "all":
        return _fit_all(a)
    from criteria import database

    a.method = a.method or ("gd" if intact_fit else "both")
    data = cdata.load(a.data, intact=intact_fit)
    intact_rows = jointed_rows = 0
    if not intact_fit and data.system and not database.is_jointed(data).all():
        # A campaign table: its intact rows (F = 0) say nothing of a rock mass criterion (as --criterion all).
        jointed = database.jointed(data)
        intact_rows, data = data.n - jointed.n, jointed
    if intact_fit and database.is_jointed(data).any():
        # A campaign table: its jointed rows are not the intact rock's strengths.
        only = database.intact_tests(data)
        jointed_rows, data = data.n - only.n, only
    c = (intact.CRITERIA if intact_fit else rockmass.CRITERIA)[a.criterion]
    # Grid sizes: implicit intact criteria cost ~100 evaluations per point, so their grids are smaller.
    points, refine = (40_000, 3) if intact_fit else (1_000_000, 2)
    points = a.grid_points or points
    out = {}
    if a.method in ("gd", "both"):
        out["gd"] = fit.fit_gd(c, data, starts=a.starts, seed=a.seed)
    if a.method in ("grid", "both"):
        out["grid"] = fit.fit_grid(c, data, points=points, refine=refine)
    for k, r in out.items():  # the loader refuses data without spread; this is the backstop
        if not math.isfinite(r.r2):
            raise ValueError(f"{a.data}: the {k} fit of {c.name} has R^2 = {r.r2} (undefined): the data cannot "
                             f"be fitted (no spread in sigma1_MPa, or values that overflow)")
    ok, why = True, ""
    if not intact_fit:  # the rule of --criterion all: a limiting form or a flat direction is said
        ok, why, _ = database.determined(c, (out.get("gd") or out["grid"]).theta, data)
    if a.json:
        obj = {k: v.to_json() for k, v in out.items()}
        if len(out) == 2:
            obj["difference"] = fit.compare(out["gd"], out["grid"])
        else:
            obj = next(iter(obj.values()))
        if data.left_out:
            obj["left_out_rows"] = list(data.left_out)
        if not intact_fit:
            obj["determined"], obj["reason"], obj["intact_rows_left_out"] = ok, why or None, intact_rows
        else:
            obj["jointed_rows_left_out"] = jointed_rows
        print(dumps(obj))
        return 0
    print(f"{c.name} fitted to {data.n} tests from {a.data}" + _left_out_note(data)
          + (f" ({intact_rows} intact rows left out: F = 0)" if intact_rows else "")
          + (f" ({jointed_rows} jointed rows left out: not the intact rock)" if jointed_rows else ""))
    if not ok:
        print(f"  NOT DETERMINED by these data: {why}")
    for k, r in out.items():
        ps = ", ".join(f"{n} = {x:.5g} +/- {s:.2g}" for (n, x), s in zip(r.params.items(), r.stderr_params.values()))
        print(f"  {k:4s}: {ps}")
        print(f"        R^2 = {r.r2:.5f}, RMSE = {r.rmse_MPa:.4f} MPa, n = {r.n}, m = {r.m}, {r.seconds:.2f} s")
        if r.convergence is not None:
            s = r.convergence.summary()
            print(f"        {s['starts']} starts, best {s['best_start']}: {s['adam_iterations']} Adam + "
                  f"{s['lbfgs_iterations']} L-BFGS iterations, gradient norm {s['final_grad_norm']:.1e}, "
                  f"{s['starts_within_1pct_of_best_loss']} starts within 1 % of the best loss")
    if len(out) == 2:
        print(f"  grid - gd: R^2 {out['grid'].r2 - out['gd'].r2:+.2e}")
    return 0


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    try:
        a = parse_strict(_parser(), argv)
        if a.command == "tensor":
            return _tensor(a)
        if a.command in ("fit", "intact-fit"):
            return _fit(a, a.command == "intact-fit")
        if a.command == "crossval":
            return _crossval(a)
        if a.command == "figures":
            return _figures(a)
        if a.command == "demo":
            if not (0 <= a.noise < 1):
                raise ValueError(f"--noise {a.noise:g} must be in [0, 1)")
            from criteria import demo  # imports matplotlib (plots): only for the demo

            demo.main(a.out, table=a.table, noise=a.noise, seed=a.seed)
            return 0
    except SystemExit as e:  # --help
        return int(e.code or 0)
    except (_UsageError, ValueError, OSError) as e:
        msg = " ".join(str(e).split())
        print(f"criteria: error: {msg}", file=sys.stderr)
        return 2
    return 2
