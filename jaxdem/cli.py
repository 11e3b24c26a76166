"""Command line: ``python -m jaxdem bench ...``. Bad input exits with status 2 and one line."""
from __future__ import annotations

import argparse
import json
import sys


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, status 2, no usage dump
        print(f"jaxdem: error: {message}", file=sys.stderr)
        sys.exit(2)


def _positive_int(name):
    def f(s):
        try:
            v = int(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {s!r}") from None
        if v < 1:
            raise argparse.ArgumentTypeError(f"{name} must be >= 1, got {v}")
        return v
    return f


def _positive_float(name):
    def f(s):
        try:
            v = float(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {s!r}") from None
        if not v > 0 or v != v or v == float("inf"):
            raise argparse.ArgumentTypeError(f"{name} must be a positive finite number, got {s}")
        return v
    return f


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
    except (ValueError, FileNotFoundError, KeyError) as e:
        print(f"jaxdem: error: {e}", file=sys.stderr)
        return 2
    return 0
