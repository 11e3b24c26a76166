"""What decides a campaign test's result, its key, its result file and the manifest.

A test is a ``TestSpec`` (block, kind, stresses); with the plan's loading, the
micro-parameters (all fields), the resolution and seed it makes the ``settings`` whose
``jaxdem.provenance.run_key`` (which adds the code version) names the test. Its result,
``results/<key>.json`` in the campaign folder, is written atomically once the test has
ended (its summary, or the cause of its failure); the lab test's HDF5 history goes to
``histories/<key>/``. A rerun reads a finished result file instead of running the test
again; a test without one (killed, or never started) runs again from its start.

``manifest.json``: {key: the test's settings and status}, rewritten atomically by the
campaign's client as tests end: the index of the result files, written by one process.
It also records what else computed the results: the micro-parameters' fingerprint and
the workers' ``environment`` (jax, jaxlib, XLA_FLAGS: another XLA code generator gives
the same settings numbers different at round-off). A rerun in a folder of other
parameters is refused; one whose workers have another environment is refused unless
asked to mix them (``check_environment``).
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from jaxdem import __version__
from jaxdem.campaign.plan import INTACT, Plan
from jaxdem.params import JOINT_FIELDS, MicroParams
from jaxdem.provenance import environment_id, run_key, same_environment, shown_path, write_json_atomic

RESULTS = "results"
HISTORIES = "histories"
MANIFEST = "manifest.json"
DROP_TO = 0.8  # the compression tests' default end of test (compression.run's drop_to)
BIAXIAL = -1   # TestSpec.step of a biaxial test


@dataclasses.dataclass(frozen=True)
class TestSpec:
    """One test: ``block`` (INTACT or a joint system), ``kind`` (uniaxial, triaxial,
    polyaxial, biaxial), stresses in MPa (a biaxial test's sigma_2 follows its sigma_1: given
    as sigma_3), and where it sits in the plan: ``sigma3_index`` into the plan's fractions
    (-1: the UCS test) and ``step`` (k of sigma_2 = sigma_3 + k step UCS; -1: biaxial)."""

    block: str
    kind: str
    sigma3_MPa: float
    sigma2_MPa: float
    sigma3_index: int
    step: int

    @property
    def label(self) -> str:
        block = self.block or "intact"
        s2 = "sigma_2 = sigma_1" if self.kind == "biaxial" else f"sigma_2 {self.sigma2_MPa:.4g}"
        return f"{block} {self.kind} sigma_3 {self.sigma3_MPa:.4g} {s2} MPa"


def settings(spec: TestSpec, plan: Plan, params: MicroParams) -> dict:
    """Everything that decides the test's result (the code version is added by run_key).
    An intact test's key leaves out the joint's micro-parameters: they cannot change it, and
    a campaign that changes its joint keeps its intact block."""
    micro = params.as_settings()
    if spec.block == INTACT:
        micro = {k: v for k, v in micro.items() if k not in JOINT_FIELDS}
    out = {
        "test": spec.kind, "sigma3_MPa": spec.sigma3_MPa, "sigma2_MPa": spec.sigma2_MPa,
        "joints": spec.block, "joint_spacing_m": plan.joint_spacing_m if spec.block != INTACT else None,
        "joints_per_set": plan.joints_per_set if spec.block != INTACT else None,
        "params": micro, "particles": plan.particles, "seed": plan.seed,
        "strain_rate_per_s": plan.strain_rate_per_s, "strain_limit": plan.strain_limit,
        "equilibrium_tol": plan.equilibrium_tol, "record_every": plan.record_every, "drop_to": DROP_TO,
        "dtype": "float64",
    }
    if plan.rate_schedule_fast != 1:  # only then: the keys of constant-rate tests stay as they were
        out["rate_schedule_fast"] = plan.rate_schedule_fast
    return out


def key(spec: TestSpec, plan: Plan, params: MicroParams) -> str:
    return run_key(settings(spec, plan, params))


def result_path(out, key_: str) -> Path:
    return Path(out) / RESULTS / f"{key_}.json"


def read_result(out, key_: str) -> dict | None:
    """The finished result of test ``key_`` in campaign folder ``out`` (status "done" or
    "failed"), or None if there is none (never run, or killed before it ended)."""
    try:
        r = json.loads(result_path(out, key_).read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None
    return r if r.get("key") == key_ and r.get("status") in ("done", "failed") else None


def write_result(out, result: dict) -> Path:
    path = result_path(out, result["key"])
    write_json_atomic(path, result)
    return path


def params_fingerprint(params: MicroParams) -> str:
    """The micro-parameters' hash (``run_key`` of every field a result's key holds)."""
    return run_key({"params": params.as_settings()}, version="")  # the same parameters under any code version


def _read_manifest(out) -> dict:
    try:
        return json.loads((Path(out) / MANIFEST).read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return {}


def check_folder(out, params: MicroParams) -> None:
    """Refuse (ValueError, one line) a campaign folder whose manifest records other
    micro-parameters: its results and the new ones would share one table and one manifest.
    A manifest without a fingerprint (written before there was one) is not checked."""
    recorded = _read_manifest(out).get("params_fingerprint")
    if recorded is not None and recorded != params_fingerprint(params):
        raise ValueError(f"--out {out}: its manifest.json records other micro-parameters (fingerprint {recorded}, "
                         f"these {params_fingerprint(params)}): give that campaign's --params, or another --out")


def recorded_environments(out) -> list[dict]:
    """The environments the results in folder ``out`` were computed with, each once (as
    ``same_environment`` compares them): the manifest's, else (a manifest written before it
    recorded one) those its result files record; [] when nothing records one."""
    env = _read_manifest(out).get("environment")
    if env is not None:
        return [env]
    found = {}
    for path in (Path(out) / RESULTS).glob("*.json"):  # atomic writes: a file is whole or absent
        try:
            env = json.loads(path.read_text()).get("environment")
        except json.JSONDecodeError:
            continue
        if env is not None:
            found.setdefault(environment_id(env), env)
    return [found[k] for k in sorted(found)]


def check_environment(out, workers: dict, mix: bool = False) -> dict:
    """The one environment of the ``workers`` ({worker: ``provenance.environment()``}).
    Refuses (ValueError, one line) workers that differ among themselves, and, unless
    ``mix``, a folder ``out`` whose results were computed in another environment
    (``recorded_environments``), or in several: its results and the new ones would differ
    at round-off in one table."""
    if not workers:
        raise ValueError("no Dask workers to run the campaign")
    envs = {environment_id(e): e for e in workers.values()}
    if len(envs) != 1:
        raise ValueError(f"the Dask workers run in {len(envs)} different environments (jax, jaxlib, XLA_FLAGS): "
                         f"{'; '.join(sorted(envs))}: start them alike")
    env = next(iter(envs.values()))
    recorded = recorded_environments(out)
    if mix or not recorded or (len(recorded) == 1 and same_environment(recorded[0], env)):
        return env
    if len(recorded) > 1:
        raise ValueError(f"--out {out}: its results were computed in {len(recorded)} environments "
                         f"({'; '.join(environment_id(e) for e in recorded)}): give --mix-environments to add to them")
    there = recorded[0]
    diff = ", ".join(f"{k} {there.get(k)!r} there, {env.get(k)!r} here"
                     for k in sorted(set(there) | set(env)) if there.get(k) != env.get(k))
    raise ValueError(f"--out {out}: its results were computed in another environment ({diff}): "
                     f"start the workers with that one, or give --mix-environments")


def write_manifest(out, plan: Plan, params_source: str, entries: dict, params: MicroParams | None,
                   environment: dict | None) -> Path:
    """``manifest.json``: the plan's source, the parameters' source (both as ``shown_path``)
    and fingerprint, the code version, the environment the folder's results were computed
    in (None: several) and {key: entry} for every test decided so far."""
    path = Path(out) / MANIFEST
    write_json_atomic(path, {"plan": shown_path(plan.source), "params": shown_path(params_source),
                             "params_fingerprint": None if params is None else params_fingerprint(params),
                             "code_version": __version__, "environment": environment,
                             "tests": dict(sorted(entries.items()))})
    return path
