"""Command line: ``python -m jaxdem bench|test|macro|demo ...``. Bad input exits with status 2 and one line.

Joint tests (docs/joints.md): ``test direct-shear --normal MPa [MPa ...]``, ``test joint-normal``;
jointed blocks: ``test triaxial|polyaxial|biaxial ... --joints 030/15,075/45 [--spacing mm] [--count n]``.
"""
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


JOINT_TESTS = ("direct-shear", "joint-normal")


def _joint_sets(args):
    """The --joints system ('030/15,075/45' or '030/15+075/45') as JointSets, or ()."""
    if args.joints is None:
        return ()
    from criteria.joints import parse_system

    text = args.joints.replace(",", "+")
    try:
        return parse_system(text, args.spacing / 1e3, args.count)
    except ValueError as e:
        raise ValueError(f"--joints {args.joints!r}: {e}") from None


def _intact_peak(out, kind: str, s3: float, s2: float, n: int, seed: int):
    """Peak (MPa) of a complete intact result file of the same test in ``out``, else None."""
    import h5py
    from pathlib import Path

    path = Path(out) / f"{kind}_s3-{s3:g}_s2-{s2:g}_N{n}_seed{seed}.h5"
    try:
        with h5py.File(path, "r") as f:
            if not f.attrs.get("complete", False):
                return None
            return float(json.loads(f.attrs["summary"])["peak_MPa"])
    except (OSError, KeyError, ValueError, TypeError):
        return None


def _joint_lab(args, params, dtype, out) -> int:
    """direct-shear and joint-normal on jointed cylinders (``jaxdem.lab.joint_tests``)."""
    from jaxdem.lab import joint_tests as jt

    quiet = args.json
    size = jt.SHEAR_SIZE_M if args.kind == "direct-shear" else jt.NORMAL_SIZE_M
    d_min = None if args.particles is not None else (args.dmin / 1e3 if args.dmin else jt.DEFAULT_D_MIN_M)
    if not quiet:
        what = f"{args.particles} particles" if d_min is None else f"D_min {d_min * 1e3:g} mm"
        print(f"sample: {'x'.join(f'{1e3 * v:g}' for v in size)} mm box, {what}, seed {args.seed} "
              f"(cached in {jt.SAMPLE_CACHE})", file=sys.stderr)
    box = jt.cached_box(size, d_min, args.seed, n_particles=args.particles)
    cyl = jt.cylinder_sample(box, size[0])
    jsc = not args.no_jsc
    if args.kind == "direct-shear":
        runs = []
        for sn in args.normal:
            kw = {"joint_sides_checking": jsc, "dtype": dtype, "out": out, "progress": not quiet}
            if args.shear_rate:
                kw["shear_rate_m_per_s"] = args.shear_rate / 1e3
            if args.displacement:
                kw["shear_displacement_m"] = args.displacement / 1e3
            r = jt.direct_shear(cyl, params, sn, **kw)
            jt.plot_direct_shear(r, out / f"{r.path.stem}.png")
            runs.append(r.summary)
        fit = jt.fit_friction([r["normal_MPa"] for r in runs], [r["peak_shear_MPa"] for r in runs])
        res = {"test": "direct-shear", **fit, "normal_MPa": [r["normal_MPa"] for r in runs],
               "peak_shear_MPa": [r["peak_shear_MPa"] for r in runs],
               "residual_shear_MPa": [r["residual_shear_MPa"] for r in runs],
               "shear_stiffness_GPa_per_m": [r["shear_stiffness_GPa_per_m"] for r in runs],
               "dilation_mm": [r["dilation_mm"] for r in runs],
               "particles": cyl.n_particles, "d_min_mm": runs[0]["d_min_mm"], "joint_sides_checking": jsc,
               "area": runs[0]["area"], "wall_s": sum(r["wall_s"] for r in runs),
               "result_file": [r["result_file"] for r in runs]}
        if quiet:
            print(json.dumps(res))
        else:
            for r in runs:
                print(f"sigma_n {r['normal_MPa']:g} MPa: peak {r['peak_shear_MPa']:.4f} MPa, residual "
                      f"{r['residual_shear_MPa']:.4f} MPa, K_s {r['shear_stiffness_GPa_per_m']:.3g} GPa/m, "
                      f"dilation {r['dilation_mm']:.3f} mm -> {r['result_file']}")
            print(f"friction angle {fit['friction_deg']:.2f} deg ({fit['friction_method']})")
        return 0
    kw = {"joint_sides_checking": jsc, "dtype": dtype, "out": out, "progress": not quiet}
    if args.rate:
        kw["strain_rate"] = args.rate
    if args.max_stress:
        kw["max_stress_MPa"] = args.max_stress
    r = jt.joint_normal(cyl, params, **kw)
    jt.plot_joint_normal(r, out / f"{r.path.stem}.png")
    if quiet:
        print(json.dumps(r.summary))
    else:
        s = r.summary
        print(f"joint normal: B {s['B_per_mm']:.3g} 1/mm (R^2 {s['r2']:.4f} over {s['fit_range_MPa'][0]:.2f}-"
              f"{s['fit_range_MPa'][1]:.2f} MPa), closure {s['closure_at_top_mm']:.4f} mm at "
              f"{s['top_stress_MPa']:.2f} MPa -> {s['result_file']}")
    return 0


def _lab(args) -> int:
    from pathlib import Path

    import jax.numpy as jnp

    from jaxdem import io
    from jaxdem.lab import plots
    from jaxdem.lab.macro import macro_properties
    from jaxdem.lab.protocols import DEFAULT_STRAIN_RATE, run_test
    from jaxdem.params import MicroParams, load_toml

    # Every argument is checked before the (possibly minutes-long) sample genesis.
    joint_sets = ()
    if args.cmd == "test":
        joint_kinds = ("uniaxial", "triaxial", "polyaxial", "biaxial")
        if args.kind in JOINT_TESTS:
            if args.s3 or args.s2 is not None:
                raise ValueError(f"a {args.kind} test takes no --s3/--s2 (direct shear: --normal)")
            if args.joints is not None:
                raise ValueError(f"a {args.kind} test has its own joint (mid-height, horizontal); no --joints")
            if args.kind == "joint-normal" and (args.normal is not None or args.shear_rate or args.displacement):
                raise ValueError("--normal, --shear-rate, --displacement are for direct-shear, not joint-normal")
            if args.kind == "direct-shear" and (args.max_stress or args.rate):
                raise ValueError("--max-stress and --rate are for joint-normal (direct-shear: --shear-rate)")
        elif args.normal is not None:
            raise ValueError(f"--normal is for direct-shear, not {args.kind}")
        if args.kind == "direct-shear" and args.normal is None:
            raise ValueError("direct-shear needs --normal MPa [MPa ...] (normal stress on the joint)")
        if args.kind not in JOINT_TESTS and (args.dmin is not None or args.shear_rate
                                             or args.displacement or args.max_stress):
            raise ValueError(f"--dmin, --shear-rate, --displacement, --max-stress are for "
                             f"direct-shear / joint-normal, not {args.kind}")
        if args.no_jsc and args.kind not in JOINT_TESTS and args.joints is None:
            raise ValueError("--no-jsc needs joints (--joints, or direct-shear / joint-normal)")
        if args.particles is not None and args.dmin is not None:
            raise ValueError("give --particles or --dmin, not both")
        if args.joints is not None and args.kind not in joint_kinds:
            raise ValueError(f"--joints works with {', '.join(joint_kinds)}, not {args.kind}")
        joint_sets = _joint_sets(args)
        if args.kind == "triaxial" and args.s2 is not None and args.s2 != args.s3:
            raise ValueError(f"triaxial needs --s2 = --s3 (or no --s2), got --s2 {args.s2} --s3 {args.s3}")
        if args.s2 is not None and args.s2 < args.s3:
            raise ValueError(f"--s2 ({args.s2} MPa) must be >= --s3 ({args.s3} MPa)")
        if args.kind in ("uniaxial", "brazilian") and (args.s3 or args.s2):
            raise ValueError(f"a {args.kind} test takes no --s3/--s2")
    params = load_toml(args.params) if args.params else MicroParams()
    dtype = {"float64": jnp.float64, "float32": jnp.float32}[args.dtype]
    out = Path(args.out)
    if args.cmd == "test" and args.kind in JOINT_TESTS:
        return _joint_lab(args, params, dtype, out)
    if args.particles is None:
        args.particles = args.default_particles
    quiet = args.json
    if not quiet:
        print(f"sample: {args.particles} particles, seed {args.seed} (cached in {io.SAMPLE_CACHE})", file=sys.stderr)
    sample = io.cached_sample(args.particles, args.seed)
    kw = {"strain_rate": args.rate or DEFAULT_STRAIN_RATE, "dtype": dtype, "progress": not quiet}
    if args.cmd == "test":
        r = run_test(args.kind, sample, params, args.s3, args.s2, out=out, joint_sets=joint_sets,
                     joint_sides_checking=not args.no_jsc, **kw)
        plots.stress_strain(r, out / f"{Path(r.path).stem}.png")
        if joint_sets:
            s2 = args.s3 if args.s2 is None else args.s2
            r.summary["intact_peak_MPa"] = _intact_peak(out, args.kind, args.s3, s2, sample.n_particles, args.seed)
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
        p.add_argument("--particles", type=_positive_int("--particles"), default=None,
                       help=f"sample size (default {default_n}; direct-shear / joint-normal: particles of the "
                            f"box the cylinder is cut from, default by --dmin); samples are cached in results/samples")
        p.set_defaults(default_particles=default_n)
        p.add_argument("--params", help="micro-parameter TOML file (default: the paper's calibration)")
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--out", default="results", help="folder for result files and plots")
        p.add_argument("--dtype", choices=["float64", "float32"], default="float64")
        p.add_argument("--rate", type=_positive_float("--rate"), default=None, help="axial strain rate, 1/s")
        p.add_argument("--json", action="store_true", help="print one JSON object, no progress bar")

    t = sub.add_parser("test", help="run a lab test on a bonded cube")
    t.add_argument("kind", choices=["uniaxial", "brazilian", "triaxial", "polyaxial", "biaxial", *JOINT_TESTS])
    t.add_argument("--s3", type=_nonneg_float("--s3"), default=0.0, help="sigma_3, MPa")
    t.add_argument("--s2", type=_nonneg_float("--s2"), default=None, help="sigma_2, MPa (polyaxial)")
    t.add_argument("--joints", help="joint sets 'ddd/dd' (dip direction/dip, deg) separated by ',' or '+', "
                                    "e.g. 030/15,075/45 (triaxial, polyaxial, biaxial, uniaxial)")
    t.add_argument("--spacing", type=_positive_float("--spacing"), default=42.0, help="joint spacing, mm (default 42)")
    t.add_argument("--count", type=_positive_int("--count"), default=3, help="joints per set (default 3)")
    t.add_argument("--normal", type=_positive_float("--normal"), nargs="+", default=None,
                   help="direct-shear: normal stress(es) on the joint, MPa; several give a Coulomb fit")
    t.add_argument("--dmin", type=_positive_float("--dmin"), default=None,
                   help="direct-shear / joint-normal: D_min of the sample, mm (default 5.5; the paper: 2.7)")
    t.add_argument("--shear-rate", type=_positive_float("--shear-rate"), default=None,
                   help="direct-shear: shear velocity, mm/s (default 200)")
    t.add_argument("--displacement", type=_positive_float("--displacement"), default=None,
                   help="direct-shear: shear displacement, mm (default 3 D_min)")
    t.add_argument("--max-stress", type=_positive_float("--max-stress"), default=None,
                   help="joint-normal: top axial stress, MPa (default 3)")
    t.add_argument("--no-jsc", action="store_true",
                   help="no joint sides checking (shows interlocking): direct-shear, joint-normal, --joints")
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
