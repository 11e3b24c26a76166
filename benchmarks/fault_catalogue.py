"""The catalogue of bad inputs and faults tried against the command lines (issue 15),
written as the table of docs/faults.md.

    nice -n 10 python benchmarks/fault_catalogue.py            # all (about 15 min on 2 cores)
    nice -n 10 python benchmarks/fault_catalogue.py --quick    # bad input only (in process, ~1 min)

Bad input runs in process through each CLI's ``main`` (what ``python -m ...`` calls), with
stdout and stderr captured; faults (concurrent runs, a reader holding a partial file,
SIGINT / SIGTERM / SIGKILL and resume, runs that cannot give a result) run
``python -m jaxdem`` as subprocesses on the cached 300-particle cube. Every row is checked:
no traceback, stdout strict JSON where --json was given (no NaN / Infinity), exit status as
the README's table says; a row that breaks one is marked FAIL and the script exits 1.
"""
from __future__ import annotations

import argparse
import contextlib
import glob
import io
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path

import h5py
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from calibrate import cli as calibrate_cli  # noqa: E402
from criteria import cli as criteria_cli  # noqa: E402
from jaxdem import cli as jaxdem_cli  # noqa: E402

MAINS = {"jaxdem": jaxdem_cli.main, "criteria": criteria_cli.main, "calibrate": calibrate_cli.main}
COLUMNS = "sigma1_MPa,sigma2_MPa,sigma3_MPa,sigma_I_MPa,sigma_c_MPa,F11,F22,F33"


def files(d: Path) -> dict:
    """The bad files the catalogue points at, made in ``d``."""
    def w(name, data):
        p = d / name
        (p.write_bytes if isinstance(data, bytes) else p.write_text)(data)
        return str(p)

    (d / "folder.csv").mkdir()
    (d / "folder.toml").mkdir()
    (d / "folder.npz").mkdir()
    with h5py.File(d / "missing_col.h5", "w") as f:
        f["sigma1_MPa"] = np.array([5.0, 6.0])
    with h5py.File(d / "strings.h5", "w") as f:
        for c in COLUMNS.split(","):
            f[c] = np.array([b"a", b"b"])
    np.savez(d / "no_radius.npz", pos=np.zeros((3, 3)))
    return {
        "binary": w("binary.bin", bytes(range(256)) * 4), "latin1_toml": w("latin1.toml", "[rock]\nfriction = 0.5 # \xe9\n".encode("latin-1")),
        "bad_toml": w("bad.toml", "[rock\n"), "unknown_key": w("unknown.toml", "[rock]\nE_modulus = 1\n"),
        "beta": w("beta.toml", "[rock]\nbeta = 1.5\n"), "string_value": w("str.toml", '[rock]\nE_c_GPa = "x"\n'),
        "nan_value": w("nan.toml", "[rock]\nE_c_GPa = nan\n"), "huge_E": w("huge.toml", "[rock]\nE_c_GPa = 1e200\nEbar_c_GPa = 1e200\n"),
        "stiff": w("stiff.toml", "[rock]\nE_c_GPa = 1250\nEbar_c_GPa = 1250\n"),
        "no_damping": w("nodamp.toml", "[rock]\ndamping = 0\n"), "friction0": w("f0.toml", "[rock]\nfriction = 0\n"),
        "section": w("sec.toml", "[stone]\nfriction = 0.5\n"), "neg_density": w("dens.toml", "[rock]\ndensity_kg_m3 = -1\n"),
        "latin1_csv": w("latin1.csv", (COLUMNS + "\n5,1,0.5,5,5,0,0,0 \xe9\n").encode("latin-1")),
        "binary_csv": w("binary.csv", bytes(range(256))), "empty_csv": w("empty.csv", ""),
        "header_csv": w("header.csv", COLUMNS + "\n"), "missing_col_csv": w("mc.csv", "sigma1_MPa,sigma2_MPa\n5,1\n"),
        "word_csv": w("word.csv", COLUMNS + "\n5,one,0.5,5,5,0,0,0\n"), "nan_csv": w("nan.csv", COLUMNS + "\nnan,1,0.5,5,5,0,0,0\n"),
        "order_csv": w("order.csv", COLUMNS + "\n5,1,2,5,5,0,0,0\n"), "short_row_csv": w("short.csv", COLUMNS + "\n5,1\n"),
        "flat_csv": w("flat.csv", COLUMNS + "\n5,1,0.5,5,5,0,0,0\n5,2,1,5,5,0,0,0\n"),
        "huge_csv": w("huge.csv", COLUMNS + "\n5,1,0.5,5,5,0,0,0\n1e300,2,1,5,5,0,0,0\n"),
        "neg_F_csv": w("negF.csv", COLUMNS + "\n5,1,0.5,5,5,-1,0,0\n6,1,0.5,5,5,0,0,0\n"),
        "text_h5": w("text.h5", "not hdf5"), "missing_col_h5": str(d / "missing_col.h5"), "strings_h5": str(d / "strings.h5"),
        "txt": w("data.txt", COLUMNS + "\n"), "text_npz": w("text.npz", "not a zip"), "no_radius_npz": str(d / "no_radius.npz"),
        "file_out": w("plain_file", "x"), "cal_bad": w("cal.toml", "[targets]\nUCS = 5\n"),
    }


def bad_inputs(f: dict, out: str) -> list[tuple[str, list[str], int]]:
    """(what, argv, expected status) of every bad input."""
    t = ["jaxdem", "test"]
    o = ["--out", out]
    return [
        ("sample size 0", t + ["uniaxial", "--particles", "0"] + o, 2),
        ("negative sample size", t + ["uniaxial", "--particles", "-5"] + o, 2),
        ("sample size not a number", t + ["uniaxial", "--particles", "abc"] + o, 2),
        ("sample too large for memory", t + ["uniaxial", "--particles", "100000000"] + o, 2),
        ("strain rate 0", t + ["uniaxial", "--rate", "0"] + o, 2),
        ("strain rate NaN", t + ["uniaxial", "--rate", "nan"] + o, 2),
        ("strain rate infinite", t + ["uniaxial", "--rate", "inf"] + o, 2),
        ("negative strain rate", t + ["uniaxial", "--rate", "-1"] + o, 2),
        ("negative sigma_3", t + ["triaxial", "--s3", "-1"] + o, 2),
        ("sigma_3 NaN", t + ["triaxial", "--s3", "nan"] + o, 2),
        ("sigma_3 of 1e9 MPa", t + ["triaxial", "--s3", "1e9"] + o, 2),
        ("sigma_2 below sigma_3", t + ["polyaxial", "--s3", "2", "--s2", "1"] + o, 2),
        ("triaxial with sigma_2 != sigma_3", t + ["triaxial", "--s3", "1", "--s2", "2"] + o, 2),
        ("option the test does not take", t + ["uniaxial", "--s3", "1"] + o, 2),
        ("unknown test", t + ["squash"] + o, 2),
        ("direct shear without --normal", t + ["direct-shear"] + o, 2),
        ("direct shear at 1e6 MPa", t + ["direct-shear", "--normal", "1e6"] + o, 2),
        ("direct shear at 0 MPa", t + ["direct-shear", "--normal", "0"] + o, 2),
        ("negative joint-normal stress", t + ["joint-normal", "--max-stress", "-1"] + o, 2),
        ("joint-normal stress 1e7 MPa", t + ["joint-normal", "--max-stress", "1e7"] + o, 2),
        ("joint without a dip", t + ["triaxial", "--s3", "1", "--joints", "030"] + o, 2),
        ("dip direction 400", t + ["triaxial", "--s3", "1", "--joints", "400/15"] + o, 2),
        ("dip 95", t + ["triaxial", "--s3", "1", "--joints", "030/95"] + o, 2),
        ("joint string of words", t + ["triaxial", "--s3", "1", "--joints", "abc"] + o, 2),
        ("empty joint string", t + ["triaxial", "--s3", "1", "--joints", ""] + o, 2),
        ("100,000 joints 1 um apart", t + ["uniaxial", "--joints", "030/15", "--count", "100000", "--spacing", "0.001"] + o, 2),
        ("joint spacing 0", t + ["uniaxial", "--joints", "030/15", "--spacing", "0"] + o, 2),
        ("joint count 0", t + ["uniaxial", "--joints", "030/15", "--count", "0"] + o, 2),
        ("--no-jsc without joints", t + ["uniaxial", "--no-jsc"] + o, 2),
        ("unknown dtype", t + ["uniaxial", "--dtype", "float16"] + o, 2),
        ("missing parameter file", t + ["uniaxial", "--params", "/nonexistent.toml"] + o, 2),
        ("parameter file is a folder", t + ["uniaxial", "--params", str(Path(out).parent / "folder.toml")] + o, 2),
        ("binary parameter file", t + ["uniaxial", "--params", f["binary"]] + o, 2),
        ("parameter file not UTF-8", t + ["uniaxial", "--params", f["latin1_toml"]] + o, 2),
        ("parameter file not TOML", t + ["uniaxial", "--params", f["bad_toml"]] + o, 2),
        ("unknown parameter", t + ["uniaxial", "--params", f["unknown_key"]] + o, 2),
        ("beta out of range", t + ["uniaxial", "--params", f["beta"]] + o, 2),
        ("parameter as a string", t + ["uniaxial", "--params", f["string_value"]] + o, 2),
        ("parameter NaN", t + ["uniaxial", "--params", f["nan_value"]] + o, 2),
        ("negative density", t + ["uniaxial", "--params", f["neg_density"]] + o, 2),
        ("unknown section", t + ["uniaxial", "--params", f["section"]] + o, 2),
        ("moduli of 1e200 GPa", t + ["uniaxial", "--particles", "300", "--params", f["huge_E"]] + o, 2),
        ("--out is a file", t + ["uniaxial", "--out", f["file_out"]], 2),
        ("--out cannot be made", t + ["uniaxial", "--out", "/proc/1/jaxdem"], 2),
        ("macro confinements not numbers", ["jaxdem", "macro", "--confinements", "abc"] + o, 2),
        ("macro negative confinement", ["jaxdem", "macro", "--confinements=-1,2"] + o, 2),
        ("demo confinement 0 only", ["jaxdem", "demo", "--confinements", "0"] + o, 2),
        ("bench 0 steps", ["jaxdem", "bench", "--steps", "0"], 2),
        ("bench timestep above critical", ["jaxdem", "bench", "--particles", "300", "--steps", "10", "--dt", "1e-3"], 2),
        ("bench negative timestep", ["jaxdem", "bench", "--dt", "-1"], 2),
        ("bench packing missing", ["jaxdem", "bench", "--packing", "/nonexistent.npz"], 2),
        ("bench packing is a folder", ["jaxdem", "bench", "--packing", str(Path(out).parent / "folder.npz")], 2),
        ("bench packing not npz", ["jaxdem", "bench", "--packing", f["text_npz"]], 2),
        ("bench packing without radius", ["jaxdem", "bench", "--packing", f["no_radius_npz"]], 2),
        ("bench sample too large", ["jaxdem", "bench", "--particles", "100000000"], 2),
        ("tensor dip direction 400", ["criteria", "tensor", "--set", "400/10"], 2),
        ("tensor with 10^8 joints", ["criteria", "tensor", "--set", "030/15", "--count", "100000000"], 2),
        ("tensor spacing 0", ["criteria", "tensor", "--set", "030/15", "--spacing", "0"], 2),
        ("tensor set of words", ["criteria", "tensor", "--set", "abc"], 2),
        ("fit: missing file", ["criteria", "fit", "/nonexistent.csv", "--criterion", "eq13"], 2),
        ("fit: data is a folder", ["criteria", "fit", str(Path(out).parent / "folder.csv"), "--criterion", "eq13"], 2),
        ("fit: binary CSV", ["criteria", "fit", f["binary_csv"], "--criterion", "eq13"], 2),
        ("fit: CSV not UTF-8", ["criteria", "fit", f["latin1_csv"], "--criterion", "eq13"], 2),
        ("fit: empty CSV", ["criteria", "fit", f["empty_csv"], "--criterion", "eq13"], 2),
        ("fit: header only", ["criteria", "fit", f["header_csv"], "--criterion", "eq13"], 2),
        ("fit: missing column", ["criteria", "fit", f["missing_col_csv"], "--criterion", "eq13"], 2),
        ("fit: a word in a cell", ["criteria", "fit", f["word_csv"], "--criterion", "eq13"], 2),
        ("fit: NaN cell", ["criteria", "fit", f["nan_csv"], "--criterion", "eq13"], 2),
        ("fit: sigma_3 > sigma_2", ["criteria", "fit", f["order_csv"], "--criterion", "eq13"], 2),
        ("fit: short row", ["criteria", "fit", f["short_row_csv"], "--criterion", "eq13"], 2),
        ("fit: no spread (R^2 undefined)", ["criteria", "fit", f["flat_csv"], "--criterion", "eq13"], 2),
        ("fit: a value of 1e300", ["criteria", "fit", f["huge_csv"], "--criterion", "eq13"], 2),
        ("fit: negative fracture tensor", ["criteria", "fit", f["neg_F_csv"], "--criterion", "eq13"], 2),
        ("fit: text in .h5", ["criteria", "fit", f["text_h5"], "--criterion", "eq13"], 2),
        ("fit: .h5 missing a dataset", ["criteria", "fit", f["missing_col_h5"], "--criterion", "eq13"], 2),
        ("fit: .h5 of strings", ["criteria", "fit", f["strings_h5"], "--criterion", "eq13"], 2),
        ("fit: unknown criterion", ["criteria", "fit", f["flat_csv"], "--criterion", "nope"], 2),
        ("fit: unknown extension", ["criteria", "fit", f["txt"], "--criterion", "eq13"], 2),
        ("criteria demo noise 2", ["criteria", "demo", "--noise", "2"], 2),
        ("calibration file missing", ["calibrate", "run", "/nonexistent.toml", "--out", out], 2),
        ("calibration target unknown", ["calibrate", "run", f["cal_bad"], "--out", out], 2),
        ("calibration --out is a file", ["calibrate", "run", "--out", f["file_out"]], 2),
        ("calibration budget 0", ["calibrate", "run", "--budget", "0", "--out", out], 2),
    ]


def in_process(argv: list[str]) -> tuple[int, str, str]:
    prog, rest = argv[0], argv[1:]
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = MAINS[prog](rest)
        except SystemExit as e:
            code = e.code
        except BaseException:  # noqa: BLE001  (a traceback is what the catalogue looks for)
            traceback.print_exc()
            code = "traceback"
    return code, out.getvalue(), err.getvalue()


def shell(argv: list[str]) -> str:
    return "python -m " + " ".join(a if a and " " not in a else repr(a) for a in argv)


def check(expected, code, out, err, json_out=False) -> str:
    """'' if the answer is as it should be, else what is wrong."""
    if "Traceback" in err or code == "traceback":
        return "traceback"
    if code != expected:
        return f"status {code}, expected {expected}"
    lines = [ln for ln in err.replace("\r", "\n").splitlines() if ln.strip()
             and not ln.startswith(("sample:", "warning:")) and "%|" not in ln]
    if expected != 0 and len(lines) != 1:
        return f"{len(lines)} lines on stderr"
    if json_out:
        try:
            json.loads(out, parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)))
        except ValueError as e:
            return f"--json output is not strict JSON ({e})"
    return ""


def last_line(err: str) -> str:
    lines = [ln.strip() for ln in err.replace("\r", "\n").splitlines()
             if ln.strip() and "%|" not in ln and not ln.startswith("sample:")]
    return lines[-1] if lines else ""


ENV = {**os.environ, "PYTHONPATH": str(ROOT)}


def start(argv, env=None):
    return subprocess.Popen([sys.executable, "-m", *argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env or ENV)


def finish_(p, timeout=900):
    out, err = p.communicate(timeout=timeout)
    return p.returncode, out, err


def wait_for(pattern: str, timeout=600) -> str:
    t0 = time.time()
    while time.time() - t0 < timeout:
        hits = glob.glob(pattern)
        if hits:
            return hits[0]
        time.sleep(0.5)
    raise TimeoutError(pattern)


def signal_and_resume(sig, d: Path, rows: list):
    """A run interrupted by ``sig`` once its first checkpoint exists, then the same command again."""
    argv = ["jaxdem", "test", "uniaxial", "--particles", "300", "--out", str(d)]
    p = start(argv, env={**ENV, "JAXDEM_CHECKPOINT_S": "2"})  # a checkpoint every 2 s: one is there to resume from
    wait_for(str(d / "*.checkpoint.pkl"))
    p.send_signal(sig)
    code, out, err = finish_(p)
    name = signal.Signals(sig).name
    expected = {signal.SIGINT: 130, signal.SIGTERM: 143, signal.SIGKILL: -9}[sig]
    left = sorted(x.name.split("_")[-1] for x in d.iterdir())
    verdict = check(expected, code, out, err) if sig != signal.SIGKILL else ("" if code == -9 else f"status {code}")
    rows.append((f"{name} during a run (files left: {', '.join(left)})",
                 f"JAXDEM_CHECKPOINT_S=2 {shell(argv)}, then kill -{name[3:]}",
                 code, last_line(err) or "(killed: no message)", verdict))
    code, out, err = finish_(start(argv))
    done = [x.name for x in d.iterdir()]
    ok = check(0, code, out, err) or ("" if len(done) >= 1 and not any("partial" in x or "checkpoint" in x for x in done)
                                      else f"left {done}")
    rows.append((f"the same command after {name}", shell(argv), code, last_line(out + err), ok))


def faults(tmp: Path, rows: list) -> None:
    # 1. Two runs into the same --out at once: the second is refused, the first completes.
    d = tmp / "concurrent"
    argv = ["jaxdem", "test", "uniaxial", "--particles", "300", "--out", str(d)]
    a = start(argv)
    wait_for(str(d / ".*.lock"))
    code, out, err = finish_(start(argv))
    rows.append(("a second run into the same --out while one runs", shell(argv) + " (twice at once)", code,
                 last_line(err), check(7, code, out, err)))
    code, out, err = finish_(a)
    (h5,) = [x for x in d.glob("*.h5")]
    with h5py.File(h5) as f:
        steps = f["stages/axial/step"][()]
        intact = bool(f.attrs["complete"]) and np.all(np.diff(steps) > 0)
    rows.append(("... the first run of the two", shell(argv), code, last_line(out), check(0, code, out, err)
                 or ("" if intact else "file corrupted")))
    # 2. A reader holding the partial file open while the run goes on.
    d = tmp / "reader"
    argv = ["jaxdem", "test", "uniaxial", "--particles", "300", "--out", str(d)]
    p = start(argv)
    part = wait_for(str(d / "*.partial.h5"))
    time.sleep(5)
    reader = subprocess.Popen([sys.executable, "-c", f"import h5py, time; f = h5py.File({part!r}, 'r'); time.sleep(600)"])
    code, out, err = finish_(p)
    reader.kill()
    rows.append(("a reader holds the partial file open (h5py, default locking) during the run", shell(argv), code,
                 last_line(out), check(0, code, out, err)))
    # 3. Ctrl-C, SIGTERM, SIGKILL, each then the same command again.
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        signal_and_resume(sig, tmp / f"sig{int(sig)}", rows)
    # 4. Runs that cannot give a result.
    f = files_dir = tmp / "files"
    for what, argv, expected, json_out in (
        ("2 particles, --json (nu undefined: null + reason)", ["jaxdem", "test", "uniaxial", "--particles", "2", "--json"],
         0, True),
        ("moduli 1,000 x (E_c = Ebar_c = 1250 GPa): step limit without a peak",
         ["jaxdem", "test", "uniaxial", "--particles", "300", "--params", str(files_dir / "stiff.toml"), "--json"], 6, True),
        ("no damping: the confinement never reaches equilibrium",
         ["jaxdem", "test", "triaxial", "--s3", "1", "--particles", "300", "--params", str(files_dir / "nodamp.toml")], 4, False),
        ("bench --dt 1e-3 (an exploded sample is not a speed)",
         ["jaxdem", "bench", "--particles", "300", "--steps", "100", "--dt", "1e-3"], 2, False),
    ):
        o = tmp / f"run{len(rows)}"
        full = argv + (["--out", str(o)] if argv[1] == "test" else [])
        code, out, err = finish_(start(full))
        rows.append((what, shell(full), code, last_line(err) or last_line(out)[:160], check(expected, code, out, err, json_out)))
    del f
    # 5. An intact run with other parameters is never read as a jointed run's intact peak.
    d = tmp / "intact"
    intact = ["jaxdem", "test", "uniaxial", "--particles", "300", "--params", str(files_dir / "f0.toml"),
              "--out", str(d), "--json"]
    code_i, out_i, err_i = finish_(start(intact))
    first = check(0, code_i, out_i, err_i, True)
    jointed = ["jaxdem", "test", "uniaxial", "--particles", "300", "--joints", "030/15", "--out", str(d), "--json"]
    code, out, err = finish_(start(jointed))
    ok = first and f"intact run: {first}" or check(0, code, out, err, True)
    peak = json.loads(out).get("intact_peak_MPa", "missing") if not ok else None
    rows.append(("a jointed run after an intact run with friction 0 (other parameters)",
                 shell(intact) + "; " + shell(jointed), code, f"intact_peak_MPa: {peak}; files: {len(list(d.glob('*.h5')))}",
                 ok or ("" if peak is None and len(list(d.glob("*.h5"))) == 2 else f"read another run's peak {peak}")))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="bad input only (in process)")
    ap.add_argument("--out", default=str(ROOT / "docs" / "faults.md"))
    a = ap.parse_args(argv)
    # A handler, not "ignored": started in the background (nohup, &) this process has SIGINT
    # ignored, which its children would inherit (and Python then installs no Ctrl-C handler);
    # a handled signal is reset to its default in a child.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    rows = []
    with tempfile.TemporaryDirectory() as t:
        tmp = Path(t)
        (tmp / "files").mkdir()
        f = files(tmp / "files")
        for what, argv_, expected in bad_inputs(f, str(tmp / "files" / "out")):
            code, out, err = in_process(argv_)
            rows.append((what, shell(argv_), code, last_line(err), check(expected, code, out, err)))
        os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(tmp / "xla"))  # the subprocesses share compiled code
        ENV.update(JAX_COMPILATION_CACHE_DIR=os.environ["JAX_COMPILATION_CACHE_DIR"])
        if not a.quick:
            faults(tmp, rows)
        tmpname = str(tmp)
    fails = [r for r in rows if r[4]]
    lines = [
        "# Bad inputs and faults tried",
        "",
        "Generated by `nice -n 10 python benchmarks/fault_catalogue.py` (edit that script, not this",
        "page). Each row: what was tried, the command, its exit status and its answer (the last",
        "line of stderr, or of stdout for a success). Exit statuses: see README, \"Exit status\".",
        f"Checked in every row: no traceback, one line on stderr for a failure, strict JSON on",
        f"stdout with `--json`; {len(rows)} rows, {len(fails)} failing. Temporary paths shown as `TMP`.",
        "",
        "| # | tried | command | status | answer | check |",
        "|---|---|---|---|---|---|",
    ]
    for k, (what, cmd, code, answer, bad) in enumerate(rows, 1):
        cell = lambda s: str(s).replace(tmpname, "TMP").replace("|", "\\|")  # noqa: E731
        lines.append(f"| {k} | {cell(what)} | `{cell(cmd)}` | {code} | {cell(answer)} | {'FAIL: ' + bad if bad else 'ok'} |")
    Path(a.out).write_text("\n".join(lines) + "\n")
    print(f"{len(rows)} rows, {len(fails)} failing -> {a.out}")
    for r in fails:
        print("FAIL:", r)
    return 1 if fails else 0


if __name__ == "__main__":
    sys.exit(main())
