"""Command line: ``python -m calibrate run [TARGETS.toml] [--method gd|adam|nelder-mead|cmaes|bo]
[--particles N] [--seeds S [S ...]] [--validate-seeds S ...] [--budget K] [--seed S] [--rate R]
[--tensile centre|isrm] [--joint-dmin MM] [--joint-rate R] [--warm-start HISTORY.h5 ...] [--refresh-after K] [--max-step S]
[--difference-step H] [--difference PARAM ...] [--measurements DIR] [--out DIR]
[--json]``.

Progress on stderr (one line per evaluation: properties, errors, wall time); at the end a
table (target, achieved, error, the paper's PFC3D value) or, with --json, one object with
``properties`` (each: target, achieved, error_pct), ``evaluations``, ``simulated_tests``,
``wall_s``, ``params_file``. Bad input: one line on stderr, exit status 2.
"""
from __future__ import annotations

import argparse
import sys

from calibrate.optimise import METHODS
from jaxdem.lab.options import number, parse_strict, positive_float, positive_int, writable_folder
from jaxdem.provenance import dumps


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, status 2, no usage dump
        print(f"calibrate: error: {message}", file=sys.stderr)
        sys.exit(2)


def _seed(text):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seed must be an integer >= 0, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"--seed must be an integer >= 0, got {text}")
    return v


def parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m calibrate", description="calibrate micro-parameters to lab macro properties")
    sub = p.add_subparsers(dest="cmd", required=True, parser_class=_Parser)
    r = sub.add_parser("run", help="run a calibration")
    r.add_argument("targets", nargs="?", default=None,
                   help="calibration TOML ([targets], [parameters]); default: the six intact lab means")
    r.add_argument("--method", choices=METHODS, default="gd",
                   help="gd: Levenberg-Marquardt with the exact-scaling + secant Jacobian (default); adam; "
                        "baselines nelder-mead, cmaes, bo (pip install 'jaxdem-rock[baselines]')")
    r.add_argument("--particles", type=positive_int("--particles"), default=2000, help="particles in the cube")
    r.add_argument("--seeds", type=_seed, nargs="+", default=[0], help="sample seeds averaged per evaluation")
    r.add_argument("--validate-seeds", type=_seed, nargs="+", default=(),
                   help="unseen sample seeds to check the result on (spread reported; not in the budget)")
    r.add_argument("--budget", type=positive_int("--budget"), default=None, help="most simulated tests in all")
    r.add_argument("--seed", type=_seed, default=0, help="optimiser seed (cmaes, bo)")
    r.add_argument("--rate", type=positive_float("--rate"), default=None, help="axial strain rate of the tests, 1/s")
    r.add_argument("--tensile", choices=("centre", "isrm"), default="centre",
                   help="tensile strength: centre = Hondros' centre stress of a disc split between 60 deg jaws "
                        "(default), isrm = 2P/(pi D t) with the ISRM jaws (crushes under the jaws at <= 8,000 "
                        "particles; docs/calibration.md)")
    r.add_argument("--joint-dmin", type=positive_float("--joint-dmin"), default=None, metavar="MM",
                   help="smallest particle diameter of the joint tests' cylinders, mm (default 5.5; the paper's 2.7)")
    r.add_argument("--joint-rate", type=positive_float("--joint-rate"), default=None, metavar="R",
                   help="axial strain rate of the joint normal test, 1/s (default 0.1; the calibrated joint's B is "
                        "the same at 1 and 0.3 /s, docs/calibration.md)")
    r.add_argument("--warm-start", default=None, nargs="+", metavar="HISTORY.h5",
                   help="start at the best evaluation of earlier runs of the same targets (their free parameters "
                        "among these); gd fits its first Jacobian to their evaluations (none counts in --budget)")
    r.add_argument("--refresh-after", type=number("--refresh-after", int, 0, strict=False), default=2,
                   help="gd: re-difference the Jacobian after this many rejected steps in a row (0: never, "
                        "Broyden updates only)")
    r.add_argument("--max-step", type=positive_float("--max-step"), default=1.0,
                   help="gd: largest step in any coordinate u (ln p for log parameters; default 1)")
    r.add_argument("--difference-step", type=positive_float("--difference-step"), default=0.03, metavar="H",
                   help="gd, adam: forward-difference step in u (default 0.03); larger where one sample's noise "
                        "hides the slope")
    r.add_argument("--difference", nargs="+", default=[], metavar="PARAM",
                   help="gd with --warm-start: forward-difference these free parameters' columns at the start "
                        "instead of taking their slopes from the earlier runs (one evaluation each)")
    r.add_argument("--out", default="results/calibration", help="folder: history.h5 (resumed), params.toml, "
                                                               "report.json")
    r.add_argument("--measurements", default="results/measurements", metavar="DIR",
                   help="folder of stored per-sample measurements, reused by any run at the same parameters, seed "
                        "and tests (default results/measurements; 'none': neither read nor write)")
    r.add_argument("--json", action="store_true", help="print one JSON object")
    return p


def main(argv=None) -> int:
    args = parse_strict(parser(), argv)
    from jaxdem.failures import cli_call

    resume = (f"the evaluations so far are in {args.out}/history.h5; run the same command again to resume"
              if args.out else "nothing was saved (no --out)")
    return cli_call("calibrate", lambda: _main(args), interrupted=resume)


def _main(args) -> int:
    from calibrate import api
    try:
        if args.out:
            writable_folder(args.out)
        problem = api.load_problem(args.targets)
        if args.method in ("nelder-mead", "cmaes", "bo"):
            from calibrate.optimise import _baseline_import
            _baseline_import(args.method)
        test_kw = {} if args.rate is None else {"strain_rate": args.rate}
        gd_kw = ({"refresh_after": args.refresh_after, "max_step": args.max_step, "difference": tuple(args.difference)}
                 if args.method == "gd" else {})
        if args.method in ("gd", "adam"):
            gd_kw["h"] = args.difference_step
        cal = api.calibrate(problem, args.method, args.particles, tuple(args.seeds), args.budget, args.seed,
                            args.out, test_kw=test_kw, progress=True,
                            validate_seeds=tuple(args.validate_seeds), tensile=args.tensile,
                            warm_start=args.warm_start, **gd_kw,
                            joint_d_min_m=None if args.joint_dmin is None else args.joint_dmin / 1000,
                            joint_kw=None if args.joint_rate is None else {"strain_rate": args.joint_rate},
                            measurements=None if args.measurements.lower() == "none" else args.measurements)
    except ValueError as e:
        print(f"calibrate: error: {e}", file=sys.stderr)
        return 2
    rep = cal.report
    if args.json:
        print(dumps({"properties": {n: {k: p[k] for k in ("target", "achieved", "error_pct", "paper_PFC3D", "met")}
                                         for n, p in rep["properties"].items()},
                          "evaluations": rep["evaluations"], "simulated_tests": rep["simulated_tests"],
                          "wall_s": rep["wall_s"], "params_file": rep["params_file"], "stopped": rep["stopped"],
                          "method": rep["method"], "validation": rep.get("validation")}))
    else:
        print(api.format_report(rep))
    return 0
