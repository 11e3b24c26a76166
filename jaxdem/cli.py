"""Command line: ``python -m jaxdem bench|test|macro|demo|campaign ...``. Bad input exits with status 2 and one line;
a run-time failure is one line with its own status (``jaxdem.failures``; README, "Exit status").

``test`` runs one lab test; its kinds and options come from the lab registry
(``jaxdem.lab.registry``). Joint tests (docs/joints.md): ``test direct-shear --normal MPa
[MPa ...]``, ``test joint-normal``; jointed blocks: ``test triaxial|polyaxial|biaxial ...
--joints 030/15,075/45 [--spacing mm] [--count n]``.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from criteria.cli import main as criteria_main
from jaxdem.bench import bench
from jaxdem.failures import cli_call
from jaxdem.campaign import cli as campaign_cli
from jaxdem.lab import plots, registry
from jaxdem.lab.compression import DEFAULT_STRAIN_RATE, cli_sample
from jaxdem.lab.macro import CONFINEMENT_RULES, confinements_MPa, macro_properties
from jaxdem.lab.options import (RATE, TEST_OPTIONS, check_particles, parse_strict, positive_float, positive_int,
                                writable_folder)
from jaxdem.params import MicroParams, load_toml
from jaxdem.provenance import dumps, write_text_atomic


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, status 2, no usage dump
        print(f"jaxdem: error: {message}", file=sys.stderr)
        sys.exit(2)


def _confinements(text: str):
    """argparse type of --confinements: a rule name or MPa values separated by commas."""
    if text in CONFINEMENT_RULES:
        return text
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not lab, ucs-ratio or MPa values separated by commas "
                                         "(e.g. 0.5,1,1.5)") from None
    try:
        return confinements_MPa(values)[0]
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


# A stress of this fraction of the contact moduli strains the sample by ~10 %: beyond any lab
# test, and the engine blows up (issue 15: --s3 1e9, --normal 1e6 MPa).
STRESS_LIMIT_OF_MODULUS = 0.1


def check_stresses(args, params: MicroParams) -> None:
    """Refuse stress options above ``STRESS_LIMIT_OF_MODULUS`` x the smaller contact modulus."""
    limit = STRESS_LIMIT_OF_MODULUS * min(params.E_c, params.Ebar_c) / 1e6
    for flag in ("s3", "s2", "normal", "max_stress"):
        for v in np.atleast_1d(getattr(args, flag, None) if getattr(args, flag, None) is not None else []):
            if v > limit:
                raise ValueError(f"--{flag.replace('_', '-')} {v:g} MPa is above {STRESS_LIMIT_OF_MODULUS:g} x the "
                                 f"contact modulus min(E_c_GPa, Ebar_c_GPa) = {limit:g} MPa (strains past 10 %): "
                                 f"lower it, or give stiffer rock in --params")


def _lab(args) -> int:
    # Every argument is checked before the (possibly minutes-long) sample genesis.
    if args.cmd == "test":
        registry.check_options(args.kind, args)
    if args.particles is not None:
        check_particles(args.particles)
    writable_folder(args.out)
    params = load_toml(args.params) if args.params else MicroParams()
    check_stresses(args, params)
    dtype = {"float64": jnp.float64, "float32": jnp.float32}[args.dtype]
    out = Path(args.out)
    if args.cmd == "test":
        return registry.TESTS[args.kind].cli(args, params, dtype, out)
    quiet = args.json
    sample = cli_sample(args)
    kw = {"strain_rate": args.rate or DEFAULT_STRAIN_RATE, "dtype": dtype, "progress": not quiet}
    props, results = macro_properties(sample, params, out=out, confinements=args.confinements, **kw)
    plots.mohr_coulomb(props, out / "mohr_coulomb.png")
    for r in results:
        plots.plot(r, out / f"{Path(r.path).stem}.png")
    if args.cmd == "macro":
        print(dumps(props) if quiet else "\n".join(f"{k}: {v}" for k, v in props.items()))
        return 0
    # demo: the macro properties plus a polyaxial test at (sigma_2, sigma_3) = (0.4, 0.2) UCS.
    ucs = props["UCS_MPa"]
    poly = registry.run_test("polyaxial", sample, params, 0.2 * ucs, 0.4 * ucs, out=out, **kw)
    plots.plot(poly, out / f"{Path(poly.path).stem}.png")
    criteria_main(["demo", "--out", str(out / "criteria_demo")])
    summary = {"macro": props, "polyaxial": poly.summary, "out": str(out)}
    write_text_atomic(out / "demo_summary.json", dumps(summary, indent=1) + "\n")
    if quiet:
        print(dumps(summary))
    else:
        print("\nmacro properties of the sample (lab mean in brackets, docs/model.md §10):")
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
    b.add_argument("--particles", type=positive_int("--particles"), default=8000)
    b.add_argument("--steps", type=positive_int("--steps"), default=1000)
    b.add_argument("--dtype", choices=["float64", "float32"], default="float64")
    b.add_argument("--packing", help=".npz with pos (N,3) m and radius (N,) m (instead of genesis)")
    b.add_argument("--dt", type=positive_float("--dt"), help="timestep in s (default 0.8 x critical)")
    b.add_argument("--platen-velocity", type=positive_float("--platen-velocity"), default=0.05, help="m/s per platen")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--json", action="store_true")

    def sample_args(p, default_n):
        p.add_argument("--particles", type=positive_int("--particles"), default=None,
                       help=f"sample size (default {default_n}; direct-shear / joint-normal: particles of the "
                            f"box the cylinder is cut from, default by --dmin); samples are cached in results/samples")
        p.set_defaults(default_particles=default_n)
        p.add_argument("--params", help="micro-parameter TOML file (default: the paper's calibration)")
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--out", default="results", help="folder for result files and plots")
        p.add_argument("--dtype", choices=["float64", "float32"], default="float64")
        p.add_argument(RATE.flag, **RATE.kwargs)
        p.add_argument("--json", action="store_true", help="print one JSON object, no progress bar")

    t = sub.add_parser("test", help="run a lab test (" + ", ".join(registry.names()) + ")",
                       description=registry.describe(), formatter_class=argparse.RawDescriptionHelpFormatter)
    t.add_argument("kind", choices=registry.names())
    for opt in TEST_OPTIONS.values():
        if opt is not RATE:  # --rate: with the sample arguments (every lab command)
            t.add_argument(opt.flag, **opt.kwargs)
    sample_args(t, 1000)
    m = sub.add_parser("macro", help="UCS, tensile strength, E, nu, cohesion, friction angle (Table 1)")
    sample_args(m, 1000)
    d = sub.add_parser("demo", help="end-to-end demo on built-in defaults (a small sample)")
    sample_args(d, 300)
    for p in (m, d):
        p.add_argument("--confinements", type=_confinements, default="lab",
                       help="triaxial sigma_3 of the cohesion / friction fit: lab (default: "
                            + CONFINEMENT_RULES["lab"] + "), ucs-ratio (" + CONFINEMENT_RULES["ucs-ratio"]
                            + ") or MPa values separated by commas, e.g. 0.5,1,1.5")
    campaign_cli.add_parser(sub)
    args = parse_strict(ap, argv)
    return cli_call("jaxdem", lambda: _command(args))


def _command(args) -> int:
    if args.cmd == "bench":
        check_particles(args.particles)
        r = bench(args.particles, args.steps, args.dtype, args.packing, args.dt, args.platen_velocity, args.seed)
        if args.json:
            print(dumps(r))
        else:
            print(f"{r['particles']} particles, {r['bonds']} bonds, {r['contacts']} contact slots used, "
                  f"{r['steps']} steps ({r['dtype']}, {r['device']}): compile+warm-up {r['compile_s']:.2f} s, "
                  f"run {r['run_s']:.2f} s, {r['particle_steps_per_s']:.3g} particle-steps/s")
        return 0
    if args.cmd == "campaign":
        return campaign_cli.run(args)
    return _lab(args)
