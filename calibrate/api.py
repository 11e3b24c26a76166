"""Python API: one call from targets to calibrated parameters, history and report.

    from calibrate import api
    problem = api.load_problem("targets.toml")          # targets + free parameters
    result = api.calibrate(problem, method="gd", particles=2000, budget=100, out="results/calib")
    result.params                                      # MicroParams (write with jaxdem.params.dump_toml)
    result.report                                      # {"properties": {name: {target, achieved, error_pct, ...}}, ...}

``calibrate(..., measure=f)`` takes any ``f(params, k) -> objective.Measurement`` in
place of the lab tests (cheap studies of the optimisers; the test suite does so).
"""
from __future__ import annotations

import dataclasses
import json
import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from calibrate.history import History
from calibrate.jacobian import difference_columns
from calibrate.objective import LabMeasure, Objective
from calibrate.optimise import METHODS, RUNNERS, Result
from calibrate.space import Space, parse_space
from calibrate.targets import PROPERTIES, Target, default_targets, parse_targets, read_toml
from jaxdem.params import MicroParams, dump_toml
from jaxdem.provenance import dumps, write_text_atomic


@dataclass(frozen=True)
class Problem:
    targets: tuple[Target, ...]
    space: Space
    source: str = "defaults"


def load_problem(path=None) -> Problem:
    """Targets (``[targets]``) and free parameters (``[parameters]``) from a calibration
    TOML file; None: the six intact lab means and the default parameters."""
    if path is None:
        targets = default_targets()
        return Problem(targets, parse_space(None, "defaults", [t.name for t in targets]))
    data = read_toml(path)
    unknown = set(data) - {"targets", "parameters"}
    if unknown:
        raise ValueError(f"{path}: unknown section [{sorted(unknown)[0]}]; expected [targets] and [parameters]")
    targets = parse_targets(data["targets"], str(path)) if "targets" in data else default_targets()
    space = parse_space(data.get("parameters"), str(path), [t.name for t in targets], Path(path).parent)
    return Problem(targets, space, str(path))


@dataclass
class Calibration:
    result: Result
    params: MicroParams
    report: dict
    params_file: Path | None
    history_file: Path | None


def problem_record(problem: Problem, measure_desc: dict, method: str, seed: int) -> dict:
    """What must be the same to resume from a history."""
    return {"targets": [[t.name, t.value, t.weight, t.tolerance_pct] for t in problem.targets],
            "space": problem.space.describe(), "start": problem.space.start.settings_repr(), "measure": measure_desc,
            "method": method, "seed": int(seed)}


def _record_start(record: dict) -> dict:
    """{field: value} of a history record's start (``MicroParams.settings_repr``)."""
    return {k: float(v) for k, v in re.findall(r"(\w+)=([-+0-9.eE]+|inf|nan)", record.get("start", ""))}


def warm_start_source(record: dict, seeds: bool = True) -> str:
    """The level a run's points share: its measure (with or without the sample seeds) and start."""
    m = dict(record.get("measure", {}))
    if not seeds:
        m.pop("seeds", None)
    return json.dumps({"measure": m, "start": record.get("start")}, sort_keys=True)


def warm_start_evaluations(path, record: dict, space: Space) -> tuple:
    """The evaluations of the history at ``path`` in the coordinates of ``space``, each
    tagged with its run's ``warm_start_source``. Its free parameters must be among this
    space's, with the same ties and density rule; the ones it did not free were at its
    start's values, and are placed there."""
    old, evs = History.prior(path, record)
    old_space = old["space"]
    missing = sorted(set(old_space["free"]) - set(space.names))
    if missing:
        raise ValueError(f"warm start {path}: its free parameters {missing} are not free here")
    for k in ("ties", "scale_density"):
        if old_space.get(k) != json.loads(json.dumps(space.describe()))[k]:
            raise ValueError(f"warm start {path}: a history of a different calibration (differs in space.{k})")
    out = []
    lo, hi = space.u_bounds
    bounds = json.loads(json.dumps(space.describe()))["bounds_SI"]
    old_start = _record_start(old)
    source = warm_start_source(old)
    # A coordinate with the same bounds is the same coordinate: copied, not recomputed.
    same = [(j, old_space["free"].index(n)) for j, n in enumerate(space.names)
            if n in old_space["free"] and old_space["bounds_SI"][n] == bounds[n]]
    for e in evs:
        given = dict(zip(old_space["free"], e.values_SI))
        v = np.array([given.get(n, old_start.get(n, float(getattr(space.start, n)))) for n in space.names])
        u = space.to_u(v)
        for j, k in same:
            u[j], v[j] = e.u[k], e.values_SI[k]
        if np.any(u < lo - 1e-12) or np.any(u > hi + 1e-12):
            continue  # outside this space's bounds: not a point of this problem
        out.append(dataclasses.replace(e, u=u, values_SI=v, source=source))
    return tuple(out)


def print_progress(ev, obj) -> None:
    errs = obj.errors_pct(ev)
    txt = ", ".join(f"{n} {v:.4g} ({errs[n]:+.1f} %)" for n, v in zip(obj.names, ev.properties))
    prior = any(ev is e for e in obj.prior)
    tag = " (warm start: the earlier run's)" if prior else " (from history)" if ev.replayed else ""
    print(f"[{len(obj.evaluations):3d}] {ev.kind:8s} tests {obj.simulated_tests:4d}  {ev.wall_s:6.1f} s  {txt}{tag}",
          file=sys.stderr, flush=True)


def calibrate(problem: Problem, method: str = "gd", particles: int = 2000, seeds=(0,), budget: int | None = None,
              seed: int = 0, out=None, measure=None, samples=None, test_kw: dict | None = None,
              progress: bool | callable = False, resume: bool = True, validate_seeds=(), tensile: str = "centre",
              warm_start=None, joint_d_min_m: float | None = None, joint_kw: dict | None = None,
              measurements=None, **method_kw) -> Calibration:
    """Calibrate the free parameters of ``problem`` to its targets (see module docstring).

    seeds: the sample seeds averaged in every evaluation; seed: the optimiser's (random
    baselines). budget: simulated tests. out: folder for ``history.h5``, ``params.toml``
    and ``report.json`` (a history there is resumed). test_kw: options of every lab test.
    validate_seeds: sample seeds the calibration did not use, on which the result is run
    again (``validate``; its tests are not counted in the budget), reported under "validation".
    tensile: the tensile strength's definition (``objective.TENSILE``: "centre" or "isrm").
    warm_start: the ``history.h5`` (or a list of them) of earlier runs of the same targets,
    start and measure, whose free parameters are among this problem's: the run starts at
    their best evaluation, and ``gd`` fits its first Jacobian to their evaluations (none of
    them counts in the budget; docs/calibration.md "Warm start").
    joint_d_min_m: the smallest particle diameter of the joint tests' cylinders (default
    ``jaxdem.lab.samples.DEFAULT_D_MIN_M``); joint_kw: options of the joint tests (e.g.
    ``{"strain_rate": 1.0}`` for the joint normal test). measurements: a folder of
    stored per-sample measurements (``LabMeasure(store=)``), reused by any run at the same
    parameters, seed and tests, validation included.
    """
    overlap = set(int(s) for s in validate_seeds) & set(int(s) for s in seeds)
    if overlap:
        raise ValueError(f"validation seeds {sorted(overlap)} are also calibration seeds; use unseen seeds")
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    if method_kw.get("difference"):  # checked before any sample is made
        difference_columns(problem.space, [t.name for t in problem.targets], method_kw["difference"])
    custom = measure
    if measure is None:
        measure = LabMeasure([t.name for t in problem.targets], particles, seeds, samples, test_kw,
                             joint_d_min_m=joint_d_min_m, tensile=tensile,
                             **({"joint_kw": joint_kw} if joint_kw else {}),
                             **({"store": measurements} if measurements else {}))
        desc, n_samples = measure.describe(), len(measure.seeds)
    else:
        desc, n_samples = {"custom": getattr(measure, "__name__", type(measure).__name__),
                           "seeds": list(seeds)}, len(seeds)
    out = None if out is None else Path(out)
    hist_path = None if out is None else out / "history.h5"
    record = problem_record(problem, desc, method, seed)
    prior, u0, reusable = (), problem.space.u0(), True
    if warm_start is not None:
        files = [warm_start] if isinstance(warm_start, (str, Path)) else list(warm_start)
        prior = sum((warm_start_evaluations(f, record, problem.space) for f in files), ())
        if not prior:
            raise ValueError(f"warm start {', '.join(map(str, files))}: no evaluation in these bounds")
        # Start at the best point of runs at this resolution and start (any seeds); runs at
        # another resolution or start give the Jacobian's slopes only, and the start is this one's.
        level = warm_start_source(record, seeds=False)
        near = [e for e in prior if warm_start_source(json.loads(e.source), seeds=False) == level]
        if near:
            u0 = min(near, key=lambda e: e.cost).u
        # Points measured on other sample seeds or resolutions are fitted, not reused: the start is measured again.
        reusable = all(e.source == warm_start_source(record) for e in prior)
        record["warm_start"] = {"files": [str(f) for f in files], "evaluations": len(prior)}
    history = History(hist_path, record, resume=resume)
    prog = print_progress if progress is True else (progress or None)
    obj = Objective(problem.targets, problem.space, measure, n_samples, budget, history, prog, prior, reusable)
    t0 = time.perf_counter()
    runner = RUNNERS[method]
    kw = dict(method_kw)
    if method in ("cmaes", "bo"):
        kw["seed"] = seed
    result = runner(obj, u0, **kw)
    params = problem.space.params(result.best.u)
    report = make_report(problem, obj, result, params, time.perf_counter() - t0)
    if validate_seeds:
        if samples is not None:
            raise ValueError("validate_seeds needs the cached samples of --particles, not explicit samples")
        # A custom measure is asked for sample indices after the calibration's.
        vm = None if custom is None else (lambda p, k: custom(p, n_samples + k))
        report["validation"] = validate(problem, params, particles, validate_seeds, test_kw, vm, tensile,
                                        joint_d_min_m, joint_kw, measurements)
        add_all_seeds(problem, report, seeds)
    params_file = None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        params_file = out / "params.toml"
        write_text_atomic(params_file, params_header(report, desc) + dump_toml(params))
        report["params_file"] = str(params_file)
        report["history_file"] = str(hist_path)
        write_text_atomic(out / "report.json", dumps(report, indent=1) + "\n")
    return Calibration(result, params, report, params_file, hist_path)


def params_header(report: dict, desc: dict) -> str:
    """Comment lines of a calibrated parameter file: how it was made (method, resolution,
    seeds, tests, time, why it stopped) and, per target, achieved, error and tolerance."""
    from jaxdem.lab.samples import DEFAULT_D_MIN_M
    lines = [f"calibrated by python -m calibrate: {report['method']}, {report['evaluations']} evaluations, "
             f"{report['simulated_tests']} simulated tests, {report['wall_s']:.0f} s, stopped: {report['stopped']}",
             f"resolution: {desc.get('particles', 'custom')} particles, sample seeds {desc.get('seeds')}"
             + (f", tensile strength: {desc['tensile']}" if "tensile" in desc else "")
             + (f", test options {desc['test_kw']}" if desc.get("test_kw") else "")
             + (f", joint tests at D_min {1e3 * (desc.get('joint_d_min_m') or DEFAULT_D_MIN_M):g} mm"
                if set(desc.get("groups", ())) & {"joint_normal", "direct_shear"} else ""),
             "property: target, achieved (error %, tolerance %)" + ("" if report["met"] else
                                                                   "  -- NOT all within tolerance")]
    for n, p in report["properties"].items():
        se = "" if p.get("std_error_pct") is None else f", s.e. {p['std_error_pct']:.1f} %"
        lines.append(f"  {n}: {p['target']:g}, {p['achieved']:.4g} ({p['error_pct']:+.2f} %, "
                     f"{p['tolerance_pct']:g} %{se})" + ("" if p["met"] else " outside"))
    for n, v in (report.get("validation") or {}).get("properties", {}).items():
        lines.append(f"  unseen seeds {v['seeds']}: {n} mean {v['mean']:.4g} ({v['error_pct']:+.2f} %), "
                     f"range {v['min']:.4g}-{v['max']:.4g}")
        a = v.get("all_seeds")
        if a:
            se = "" if a["std_error_pct"] is None else f", s.e. {a['std_error_pct']:.1f} %"
            lines.append(f"  all {len(a['seeds'])} seeds: {n} mean {a['mean']:.4g} ({a['error_pct']:+.2f} %{se})")
    return "".join(f"# {x}\n" for x in lines)


def properties_and_derivatives(problem: Problem, params: MicroParams | None = None, particles: int = 2000,
                               seeds=(0,), measure=None, samples=None, test_kw: dict | None = None,
                               h: float = 0.03, tensile: str = "centre", joint_d_min_m: float | None = None,
                               joint_kw: dict | None = None) -> dict:
    """The targeted properties at ``params`` (default: the problem's start; seed means)
    and their derivatives {property: {parameter: d y / d u}} (u = ln p for log
    parameters), as the calibration computes them (``calibrate.jacobian``: exact
    directions, forward differences over ``h``). Returns properties, derivatives,
    simulated_tests, exact (the basis directions and which properties they are exact for)."""
    from calibrate.jacobian import SecantJacobian
    space = problem.space
    if params is not None:
        space = Space(space.names, params, {n: space.bounds[n] for n in space.names}, space.ties,
                      space.scale_density)
    if measure is None:
        measure = LabMeasure([t.name for t in problem.targets], particles, seeds, samples, test_kw,
                             joint_d_min_m=joint_d_min_m, tensile=tensile,
                             **({"joint_kw": joint_kw} if joint_kw else {}))
    obj = Objective(problem.targets, space, measure, len(tuple(seeds)))
    ev = obj(space.u0())
    jac = SecantJacobian(obj, h)
    jac.estimate(ev)
    exact = {label: [t.name for i, t in enumerate(problem.targets) if jac.exact[i, k]]
             for k, label in enumerate(jac.labels)}
    return {"properties": dict(zip(obj.names, ev.properties.tolist())), "derivatives": jac.property_derivatives(ev),
            "simulated_tests": obj.simulated_tests, "exact": exact}


def validate(problem: Problem, params: MicroParams, particles: int, seeds, test_kw: dict | None = None,
             measure=None, tensile: str = "centre", joint_d_min_m: float | None = None,
             joint_kw: dict | None = None, measurements=None) -> dict:
    """The calibrated ``params`` on sample seeds the calibration did not use: per target
    the mean, min and max over ``seeds`` and the mean's error (%)."""
    seeds = tuple(int(s) for s in seeds)
    if measure is None:
        measure = LabMeasure([t.name for t in problem.targets], particles, seeds, test_kw=test_kw, tensile=tensile,
                             joint_d_min_m=joint_d_min_m, **({"joint_kw": joint_kw} if joint_kw else {}),
                             **({"store": measurements} if measurements else {}))
    per = [measure(params, k) for k in range(len(seeds))]
    out = {}
    for t in problem.targets:
        v = np.array([m.properties.get(t.name, np.nan) for m in per], float)
        out[t.name] = {"seeds": list(seeds), "values": v.tolist(), "mean": float(v.mean()), "min": float(v.min()),
                       "max": float(v.max()), "error_pct": t.error_pct(float(v.mean()))}
    return {"properties": out, "simulated_tests": int(sum(m.simulated_tests for m in per))}


def std_error_pct(values) -> float | None:
    """The seeds' standard error of the mean, % of the mean (None with fewer than 2 seeds)."""
    v = np.asarray(values, float)
    if v.size < 2 or not np.all(np.isfinite(v)) or v.mean() == 0:
        return None
    return float(100 * v.std(ddof=1) / np.sqrt(v.size) / abs(v.mean()))


def add_all_seeds(problem: Problem, report: dict, seeds) -> None:
    """Per target, the best estimate of the population mean: the calibration's seeds and the
    validation's unseen ones together (``report["validation"]...["all_seeds"]``)."""
    for t in problem.targets:
        p, v = report["properties"][t.name], report["validation"]["properties"][t.name]
        both = np.r_[p["per_seed"], v["values"]]
        v["all_seeds"] = {"seeds": [int(x) for x in seeds] + v["seeds"], "mean": float(both.mean()),
                          "error_pct": t.error_pct(float(both.mean())), "std_error_pct": std_error_pct(both)}


def evaluation_properties(problem: Problem, ev) -> dict:
    """Per target at evaluation ``ev``: target, achieved (the seed mean), error, tolerance,
    met, the paper's PFC3D value, the per-seed values and their standard error."""
    props = {}
    for i, t in enumerate(problem.targets):
        v = float(ev.properties[i])
        props[t.name] = {"target": t.value, "achieved": v, "error_pct": t.error_pct(v), "tolerance_pct": t.tolerance_pct,
                         "met": t.met(v), "paper_PFC3D": PROPERTIES[t.name].paper,
                         "per_seed": [float(x) for x in ev.per_seed[i]],
                         "std_error_pct": std_error_pct(ev.per_seed[i])}
    return props


def make_report(problem: Problem, obj: Objective, result: Result, params: MicroParams, wall_s: float) -> dict:
    ev = result.best
    props = evaluation_properties(problem, ev)
    unc = result.uncertainty or {}
    pars = {n: {"value_SI": float(getattr(params, n)), "at_bound": n in problem.space.at_bound(ev.u),
                "std_error_u": unc.get(n)} for n in problem.space.names}
    return {"method": result.method, "properties": props, "parameters": pars,
            "ties": dict(problem.space.ties), "evaluations": len(obj.evaluations),
            "simulated_tests": obj.simulated_tests, "wall_s": wall_s, "stopped": result.stopped,
            "met": result.met, "derivatives": result.derivatives, "notes": result.notes,
            "replayed_evaluations": sum(e.replayed for e in obj.evaluations),
            "warm_start_evaluations": len(obj.prior), "params_file": None}


def format_report(report: dict) -> str:
    lines = [f"{'property':32s} {'target':>9s} {'achieved':>9s} {'error %':>8s} {'PFC3D':>7s}"]
    for n, p in report["properties"].items():
        paper = "" if p["paper_PFC3D"] is None else f"{p['paper_PFC3D']:g}"
        lines.append(f"{n:32s} {p['target']:9.4g} {p['achieved']:9.4g} {p['error_pct']:+8.2f} {paper:>7s}"
                     + ("" if p["met"] else "  (outside tolerance)"))
    lines.append("parameters: " + ", ".join(f"{n} = {v['value_SI']:.4g}" + (" (at bound)" if v["at_bound"] else "")
                                            for n, v in report["parameters"].items()))
    for n, v in (report.get("validation") or {}).get("properties", {}).items():
        lines.append(f"unseen seeds {v['seeds']}: {n} mean {v['mean']:.4g} ({v['error_pct']:+.2f} %), "
                     f"range {v['min']:.4g}-{v['max']:.4g}"
                     + (f"; all {len(v['all_seeds']['seeds'])} seeds {v['all_seeds']['mean']:.4g} "
                        f"({v['all_seeds']['error_pct']:+.2f} %)" if v.get("all_seeds") else ""))
    lines.append(f"{report['method']}: {report['evaluations']} evaluations, {report['simulated_tests']} simulated "
                 f"tests, {report['wall_s']:.1f} s, stopped: {report['stopped']}"
                 + (f" -> {report['params_file']}" if report.get("params_file") else ""))
    return "\n".join(lines)
