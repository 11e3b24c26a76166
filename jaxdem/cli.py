"""Command line: ``python -m jaxdem bench ...``. Bad input exits with status 2 and one line."""
from __future__ import annotations

import argparse
import json
import sys


def _number(name: str, kind=float, minimum: float = 0.0, strict: bool = True):
    """argparse type: a finite number of ``kind`` above (strict) or at least ``minimum``."""
    def parse(text):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be {'an integer' if kind is int else 'a number'}, got {text!r}") from None
        ok = (v > minimum if strict else v >= minimum) and v == v and abs(v) != float("inf")
        if not ok:
            bound = f"> {minimum:g}" if strict else f">= {minimum:g}"
            what = "" if kind is int else "a finite number "
            raise argparse.ArgumentTypeError(f"{name} must be {what}{bound}, got {text}")
        return v
    return parse


def _positive_int(name):
    return _number(name, int, 1, strict=False)


def _positive_float(name):
    return _number(name, float, 0.0, strict=True)


def _nonneg_float(name):
    return _number(name, float, 0.0, strict=False)


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, status 2, no usage dump
        print(f"jaxdem: error: {message}", file=sys.stderr)
        sys.exit(2)








def _lab(args) -> int:
    from pathlib import Path

    import jax.numpy as jnp

    from jaxdem import io
    from jaxdem.lab import plots
    from jaxdem.lab.macro import macro_properties
    from jaxdem.lab.protocols import DEFAULT_STRAIN_RATE, run_test
    from jaxdem.params import MicroParams, load_toml

    # Every argument is checked before the (possibly minutes-long) sample genesis.
    if args.cmd == "test":
        if args.kind == "triaxial" and args.s2 is not None and args.s2 != args.s3:
            raise ValueError(f"triaxial needs --s2 = --s3 (or no --s2), got --s2 {args.s2} --s3 {args.s3}")
        if args.s2 is not None and args.s2 < args.s3:
            raise ValueError(f"--s2 ({args.s2} MPa) must be >= --s3 ({args.s3} MPa)")
        if args.kind in ("uniaxial", "brazilian") and (args.s3 or args.s2):
            raise ValueError(f"a {args.kind} test takes no --s3/--s2")
    params = load_toml(args.params) if args.params else MicroParams()
    dtype = {"float64": jnp.float64, "float32": jnp.float32}[args.dtype]
    out = Path(args.out)
    quiet = args.json
    if not quiet:
        print(f"sample: {args.particles} particles, seed {args.seed} (cached in {io.SAMPLE_CACHE})", file=sys.stderr)
    sample = io.cached_sample(args.particles, args.seed)
    kw = {"strain_rate": args.rate or DEFAULT_STRAIN_RATE, "dtype": dtype, "progress": not quiet}
    if args.cmd == "test":
        r = run_test(args.kind, sample, params, args.s3, args.s2, out=out, **kw)
        plots.stress_strain(r, out / f"{Path(r.path).stem}.png")
        if quiet:
            print(json.dumps(r.summary))
        else:
            s = r.summary
            print(f"{s['test']}: peak {s['peak_MPa']:.3f} MPa, E {s['E_GPa']} GPa, nu {s['nu']}, "
                  f"{s['steps']} steps in {s['wall_s']:.1f} s -> {s['result_file']}")
        return 0
    props, results = macro_properties(sample, params, out=out, **kw)
    plots.mohr_coulomb(props, out / "mohr_coulomb.png")
    for r in results:
        plots.stress_strain(r, out / f"{Path(r.path).stem}.png")
    if args.cmd == "macro":
        print(json.dumps(props) if quiet else "\n".join(f"{k}: {v}" for k, v in props.items()))
        return 0
    # demo: the macro properties plus a polyaxial test at (sigma_2, sigma_3) = (0.4, 0.2) UCS.
    ucs = props["UCS_MPa"]
    poly = run_test("polyaxial", sample, params, 0.2 * ucs, 0.4 * ucs, out=out, **kw)
    plots.stress_strain(poly, out / f"{Path(poly.path).stem}.png")
    from criteria.cli import main as criteria_main

    criteria_main(["demo", "--out", str(out / "criteria_demo")])
    summary = {"macro": props, "polyaxial": poly.summary, "out": str(out)}
    (out / "demo_summary.json").write_text(json.dumps(summary, indent=1))
    if quiet:
        print(json.dumps(summary))
    else:
        print("\nmacro properties of the sample (lab mean in brackets, SPEC section 2):")
        lab = {"UCS_MPa": 5.78, "tensile_MPa": 1.23, "E_GPa": 1.07, "nu": 0.20, "cohesion_MPa": 1.9, "friction_deg": 24}
        for k, v in lab.items():
            print(f"  {k:14s} {props[k]:8.3f}  [{v}]")
        print(f"polyaxial at sigma_2 = {0.4 * ucs:.2f}, sigma_3 = {0.2 * ucs:.2f} MPa: peak {poly.summary['peak_MPa']:.2f} MPa")
        print(f"results, plots and HDF5 files in {out}/")
    return 0


def main(argv=None) -> int:
    ap = _Parser(prog="python -m jaxdem", description="Differentiable bonded-particle DEM in JAX.")
    sub = ap.add_subparsers(dest="cmd", required=True, parser_class=_Parser)
    b = sub.add_parser("bench", help="time S steps of uniaxial loading of a bonded cube of N particles")
    b.add_argument("--particles", type=_positive_int("--particles"), default=8000)
    b.add_argument("--steps", type=_positive_int("--steps"), default=1000)
    b.add_argument("--dtype", choices=["float64", "float32"], default="float64")
    b.add_argument("--packing", help=".npz with pos (N,3) m and radius (N,) m (instead of genesis)")
    b.add_argument("--dt", type=_positive_float("--dt"), help="timestep in s (default 0.8 x critical)")
    b.add_argument("--platen-velocity", type=_positive_float("--platen-velocity"), default=0.05, help="m/s per platen")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--json", action="store_true")

    def sample_args(p, default_n):
        p.add_argument("--particles", type=_positive_int("--particles"), default=default_n,
                       help=f"sample size (default {default_n}); samples are cached in results/samples")
        p.add_argument("--params", help="micro-parameter TOML file (default: the paper's calibration)")
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--out", default="results", help="folder for result files and plots")
        p.add_argument("--dtype", choices=["float64", "float32"], default="float64")
        p.add_argument("--rate", type=_positive_float("--rate"), default=None, help="axial strain rate, 1/s")
        p.add_argument("--json", action="store_true", help="print one JSON object, no progress bar")

    t = sub.add_parser("test", help="run a lab test on a bonded cube")
    t.add_argument("kind", choices=["uniaxial", "brazilian", "triaxial", "polyaxial", "biaxial"])
    t.add_argument("--s3", type=_nonneg_float("--s3"), default=0.0, help="sigma_3, MPa")
    t.add_argument("--s2", type=_nonneg_float("--s2"), default=None, help="sigma_2, MPa (polyaxial)")
    sample_args(t, 1000)
    m = sub.add_parser("macro", help="UCS, tensile strength, E, nu, cohesion, friction angle (Table 1)")
    sample_args(m, 1000)
    d = sub.add_parser("demo", help="end-to-end demo on built-in defaults (small sample, < 5 min on 2 cores)")
    sample_args(d, 300)
    args = ap.parse_args(argv)
    try:
        if args.cmd == "bench":
            from jaxdem.bench import bench

            r = bench(args.particles, args.steps, args.dtype, args.packing, args.dt, args.platen_velocity, args.seed)
            if args.json:
                print(json.dumps(r))
            else:
                print(f"{r['particles']} particles, {r['bonds']} bonds, {r['contacts']} contact slots used, "
                      f"{r['steps']} steps ({r['dtype']}, {r['device']}): compile+warm-up {r['compile_s']:.2f} s, "
                      f"run {r['run_s']:.2f} s, {r['particle_steps_per_s']:.3g} particle-steps/s")
        elif args.cmd in ("test", "macro", "demo"):
            return _lab(args)
    except (ValueError, FileNotFoundError, KeyError) as e:
        print(f"jaxdem: error: {e}", file=sys.stderr)
        return 2
    return 0
