"""The campaign on dask.distributed: every test of the plan a Dask task, the plan's
dependencies as task dependencies.

    UCS test (intact uniaxial)
      -> for each block and sigma_3 = f x UCS: the biaxial test (its strength sigma_b)
           -> for k = 0 .. max_sigma2_steps - 1: the test at sigma_2 = sigma_3 + k step UCS,
              run only while sigma_2 < sigma_b (``criteria.plan.sigma2_values``)
      -> the table (``table.build``), once every test has ended: sigma_I needs the intact tests

Each task runs its test, or reads its finished result file (``manifest.read_result``)
instead: a rerun skips what has ended and reruns what a kill cut short. A test that
raises is run once more; if it fails again its result says so, with the cause, and its
row stays in the table as failed. The client writes the manifest as tests end and shows
a progress bar (tests done / tests planned so far; the total grows as the biaxial
tests decide the plan).

The biaxial tests go first (Dask priority 10 against 0): on a scheduler whose
``distributed.scheduler.worker-saturation`` is finite (Dask's default, 1.1) they would not,
because their task group counts as root-ish (many tasks on one dependency) and waits in
the scheduler's queue while the gated tests, sent to the workers as soon as their gate
ends, keep every worker busy. ``local_cluster`` turns that queue off; on another scheduler
``run_campaign`` says so. The priority orders each worker's own ready tasks: with several
workers, one whose biaxial tests have ended runs gated tests while another still holds
biaxial tests (benchmarks/campaign_order.py); no worker idles while a test is ready.
"""
from __future__ import annotations

import dataclasses
import sys
import time
import uuid
from pathlib import Path

import numpy as np

from criteria.plan import sigma2_values
from jaxdem import __version__
from jaxdem.campaign import manifest
from jaxdem.campaign.manifest import BIAXIAL, TestSpec
from jaxdem.campaign.plan import INTACT, Plan
from jaxdem.params import MicroParams
from jaxdem.provenance import canonical, environment, environment_id, same_environment

UCS_INDEX = -1  # TestSpec.sigma3_index of the UCS test when 0 is not among the plan's fractions


class InjectedFailure(RuntimeError):
    pass


@dataclasses.dataclass
class FailOn:
    """Test hook: make the test whose label starts with ``label`` raise, ``times`` times per task."""

    label: str
    times: int = 2

    def __call__(self, spec: TestSpec, attempt: int) -> None:
        if spec.label.startswith(self.label) and attempt <= self.times:
            raise InjectedFailure(f"injected failure of {spec.label} (attempt {attempt})")


def worker_dtype() -> str:
    """The default float dtype of the process this runs in (run on every worker: importing
    this module imports jaxdem, which turns on float64)."""
    import jax.numpy as jnp

    return str(jnp.asarray(1.0).dtype)


QUEUE_OFF = {"distributed.scheduler.worker-saturation": "inf"}


def local_cluster(**kw):
    """A dask LocalCluster whose scheduler does not hold back root-ish tasks (``QUEUE_OFF``),
    so that the tasks' priorities decide their order."""
    import dask
    from dask.distributed import LocalCluster

    with dask.config.set(QUEUE_OFF):
        return LocalCluster(**kw)


def scheduler_queues(client) -> bool:
    """Whether the client's scheduler holds root-ish tasks back (a finite worker-saturation)."""
    import math

    return not math.isinf(client.run_on_scheduler(lambda dask_scheduler: dask_scheduler.WORKER_SATURATION))


def check_workers(client) -> dict:
    """{worker: dtype}; raises RuntimeError unless every worker computes in float64."""
    dtypes = client.run(worker_dtype)
    bad = {w: d for w, d in dtypes.items() if d != "float64"}
    if bad:
        raise RuntimeError(f"Dask workers without float64: {bad} (they must import jaxdem before computing)")
    return dtypes


def kind_of(sigma3_MPa: float, step: int) -> str:
    if step == BIAXIAL:
        return "biaxial"
    if step == 0:
        return "uniaxial" if sigma3_MPa == 0 else "triaxial"
    return "polyaxial"


def ucs_spec(plan: Plan) -> TestSpec:
    i = plan.sigma3_fractions.index(0.0) if 0.0 in plan.sigma3_fractions else UCS_INDEX
    return TestSpec(INTACT, "uniaxial", 0.0, 0.0, i, 0)


def resolve(block: str, sigma3_index: int, step: int, plan: Plan, ucs: dict | None, gate: dict | None):
    """The TestSpec of a slot of the plan, or None if the biaxial gate leaves it out."""
    if ucs is None:
        return ucs_spec(plan)
    sigma_c = ucs["summary"]["peak_MPa"]
    s3 = plan.sigma3_fractions[sigma3_index] * sigma_c
    if step == BIAXIAL:
        return TestSpec(block, "biaxial", s3, s3, sigma3_index, BIAXIAL)
    values = sigma2_values(s3, gate["summary"]["peak_MPa"], sigma_c, plan.sigma2_step_fraction)
    if step >= len(values):
        return None
    return TestSpec(block, kind_of(s3, step), s3, float(values[step]), sigma3_index, step)


def _history_dir(out, key: str) -> Path:
    return Path(out) / manifest.HISTORIES / key


def _run_one(spec: TestSpec, plan: Plan, params: MicroParams, out, key: str) -> dict:
    from jaxdem.lab.registry import run_test
    from jaxdem.lab.samples import cached_sample

    sample = cached_sample(plan.particles, plan.seed)
    r = run_test(spec.kind, sample, params, spec.sigma3_MPa, None if spec.kind == "biaxial" else spec.sigma2_MPa,
                 strain_rate=plan.strain_rate_per_s, strain_limit=plan.strain_limit,
                 equilibrium_tol=plan.equilibrium_tol, drop_to=manifest.DROP_TO, record_every=plan.record_every,
                 joint_sets=plan.joint_sets(spec.block), rate_schedule=plan.rate_schedule, out=_history_dir(out, key))
    return r.summary


def campaign_test(block: str, sigma3_index: int, step: int, plan: Plan, params: MicroParams, out: str,
                  ucs: dict | None = None, gate: dict | None = None, retry_failed: bool = False,
                  fail=None, run: bool = True) -> dict:
    """One slot of the plan (a Dask task): resolve its stresses from the UCS and gate results,
    then read its finished result or run it (twice at most). Never raises for a test's own
    failure: the result says ``status`` "done", "failed", "blocked" or "not planned".
    ``run=False``: read only; a test not ended yet (or one whose UCS or gate has not) is
    "pending"."""
    if any(dep is not None and dep["status"] == "pending" for dep in (ucs, gate)):
        return {"status": "pending", "block": block, "sigma3_index": sigma3_index, "step": step}
    for dep, what in ((ucs, "UCS test"), (gate, "biaxial test at this sigma_3")):
        if dep is not None and dep["status"] != "done":
            first = 1 if block == INTACT and sigma3_index == ucs_spec(plan).sigma3_index else 0  # k = 0: the UCS test
            if step > first:  # one row says it for the whole sigma_3 (its first step)
                return {"status": "not planned"}
            return {"status": "blocked", "block": block, "sigma3_index": sigma3_index, "step": step,
                    "cause": f"not run: the {what} ({dep.get('label', '?')}) did not end: {dep.get('cause')}"}
    spec = resolve(block, sigma3_index, step, plan, ucs, gate)
    if spec is None:
        return {"status": "not planned"}
    key = manifest.key(spec, plan, params)
    old = manifest.read_result(out, key)
    if old is not None and (old["status"] == "done" or not retry_failed):
        return {**old, "read_from_file": True}  # ended in an earlier run (the flag is not written)
    if not run:
        return {"status": "pending", "block": block, "sigma3_index": sigma3_index, "step": step,
                "label": spec.label}
    causes, t0 = [], time.perf_counter()
    for attempt in (1, 2):
        try:
            if fail is not None:
                fail(spec, attempt)
            summary = _run_one(spec, plan, params, out, key)
            break
        except Exception as e:  # any test's error: reported with its cause, retried once
            causes.append(f"{type(e).__name__}: {' '.join(str(e).split())}")
    else:
        summary = None
    result = {"key": key, "status": "done" if summary is not None else "failed", "label": spec.label,
              "spec": dataclasses.asdict(spec), "settings": manifest.settings(spec, plan, params),
              "summary": canonical(summary), "cause": causes[-1] if summary is None else None,
              "causes": causes, "attempts": len(causes) + (summary is not None), "code_version": __version__,
              "environment": environment(), "wall_s": time.perf_counter() - t0,
              "history_dir": str(_history_dir(out, key))}
    manifest.write_result(out, result)
    return result


def results_so_far(plan: Plan, params: MicroParams, out) -> list[dict]:
    """Every slot of ``plan`` as far as the result files in ``out`` decide it, nothing run
    (``campaign_test(run=False)`` in the plan's dependency order): the ended tests' results,
    "blocked" and "not planned" as the campaign would say, "pending" for a test not ended
    yet or one that waits on a test not ended (its stresses or whether it runs). The first
    is the UCS test."""
    out = str(Path(out))
    ucs = campaign_test(INTACT, ucs_spec(plan).sigma3_index, 0, plan, params, out, run=False)
    results = [ucs]
    for block in plan.blocks:
        for i in range(len(plan.sigma3_fractions)):
            gate = campaign_test(block, i, BIAXIAL, plan, params, out, ucs=ucs, run=False)
            results.append(gate)
            for k in range(plan.max_sigma2_steps):
                if block == INTACT and k == 0 and i == ucs_spec(plan).sigma3_index:
                    continue
                r = campaign_test(block, i, k, plan, params, out, ucs=ucs, gate=gate, run=False)
                results.append(r)
                if r["status"] == "pending" and gate["status"] == "pending":
                    break  # one pending row stands for the sigma_3's tests its gate will decide
    return [r for r in results if r["status"] != "not planned"]


@dataclasses.dataclass
class CampaignResult:
    table: Path
    manifest: Path
    rows: list[dict]
    counts: dict
    wall_s: float
    resumed: int = 0  # tests whose result an earlier run had written (read, not run)


def _planned_after(result: dict, plan: Plan) -> int:
    """How many gated tests a finished biaxial result adds to the plan."""
    s = result["spec"]
    if result["status"] != "done" or s["step"] != BIAXIAL:
        return 0
    sigma_c = result["ucs_MPa"]
    n = min(len(sigma2_values(s["sigma3_MPa"], result["summary"]["peak_MPa"], sigma_c, plan.sigma2_step_fraction)),
            plan.max_sigma2_steps)
    is_ucs_slot = s["block"] == INTACT and s["sigma3_MPa"] == 0.0
    return n - is_ucs_slot


def submit_plan(client, plan: Plan, task, common: dict | None = None):
    """Submit every slot of ``plan`` as a call of ``task(block, sigma3_index, step, ucs=...,
    gate=..., **common)``: the UCS test (priority 20), each block's biaxial tests on it (10),
    each gated test on its biaxial test (0). Returns (the UCS future, {future: slot})."""
    common = common or {}
    run = uuid.uuid4().hex[:8]  # task keys unique to this run on a shared cluster
    u = ucs_spec(plan)
    ucs = client.submit(task, INTACT, u.sigma3_index, 0, ucs=None, **common, priority=20, pure=False,
                        key=f"ucs-{run}")
    slots = {ucs: (INTACT, u.sigma3_index, 0)}
    for b, block in enumerate(plan.blocks):
        for i in range(len(plan.sigma3_fractions)):
            gate = client.submit(task, block, i, BIAXIAL, ucs=ucs, **common, priority=10, pure=False,
                                 key=f"biaxial-{b}-{i}-{run}")
            slots[gate] = (block, i, BIAXIAL)
            for k in range(plan.max_sigma2_steps):
                if block == INTACT and k == 0 and i == u.sigma3_index:
                    continue  # the UCS test itself
                f = client.submit(task, block, i, k, ucs=ucs, gate=gate, **common, priority=0, pure=False,
                                  key=f"test-{b}-{i}-{k}-{run}")
                slots[f] = (block, i, k)
    return ucs, slots


def run_campaign(plan: Plan, params: MicroParams, out, client, params_source: str = "defaults",
                 progress: bool = True, retry_failed: bool = False, fail=None,
                 mix_environments: bool = False) -> CampaignResult:
    """Run (or resume) ``plan`` on the dask.distributed ``client``; results in folder ``out``.
    Refuses a folder of other parameters, or (unless ``mix_environments``) one whose results
    were computed in another environment than the workers' (``manifest.check_environment``).
    Returns the table's path and rows and the counts of tests by status."""
    from dask.distributed import as_completed
    from tqdm import tqdm

    from jaxdem.campaign import table

    t0 = time.perf_counter()
    manifest.check_folder(out, params)
    if not client.scheduler_info().get("workers"):
        print("campaign: waiting for a Dask worker to join the scheduler", file=sys.stderr)
        client.wait_for_workers(1)
    check_workers(client)
    env = manifest.check_environment(out, client.run(environment), mix=mix_environments)
    # The manifest names the one environment the folder's results were computed in (None:
    # several, or none recorded yet): those recorded so far, plus those of the results this run computes.
    envs = {environment_id(e): e for e in manifest.recorded_environments(out)}  # none: null until a result
    warned = False
    if scheduler_queues(client):
        print("campaign: this scheduler queues root-ish tasks (distributed.scheduler.worker-saturation is finite): "
              "gated tests may run before the remaining biaxial tests; set it to inf on the scheduler to keep the "
              "plan's order (the results do not change)", file=sys.stderr)
    out = str(Path(out))
    Path(out, manifest.RESULTS).mkdir(parents=True, exist_ok=True)
    common = dict(plan=plan, params=params, out=out, retry_failed=retry_failed, fail=fail)
    ucs, slots = submit_plan(client, plan, campaign_test, common)
    futures = list(slots)
    results, entries, resumed = [], {}, 0
    ucs_MPa = None
    # smoothing 0: the rate is the mean over the tests run by this run (``initial`` counts
    # those read from an earlier run's files), so the time left is not that of a file read.
    bar = tqdm(total=1 + len(plan.blocks) * len(plan.sigma3_fractions), unit="test", disable=not progress,
               file=sys.stderr, desc="campaign", smoothing=0)
    for fut in as_completed(futures):
        if fut.status == "error":  # a task that died outside a test (e.g. its worker was lost)
            block, i, k = slots[fut]
            r = {"status": "blocked", "block": block, "sigma3_index": i, "step": k,
                 "cause": f"task error: {type(fut.exception()).__name__}: {fut.exception()}"}
        else:
            r = fut.result()
        if r["status"] == "not planned":
            continue
        if fut is ucs and r["status"] == "done":
            ucs_MPa = r["summary"]["peak_MPa"]
        results.append(r)
        if "key" in r:
            entries[r["key"]] = {"status": r["status"], "label": r["label"], "result": str(
                manifest.result_path(out, r["key"]).relative_to(out)), "cause": r["cause"], "spec": r["spec"]}
            if not r.get("read_from_file") and r.get("environment") is not None:
                if not same_environment(r["environment"], env) and not warned:  # a worker that joined later
                    print(f"campaign: {r['label']} was computed in another environment than the first workers' "
                          f"({environment_id(r['environment'])}, not {environment_id(env)}); its result records it",
                          file=sys.stderr)
                    warned = True
                envs.setdefault(environment_id(r["environment"]), r["environment"])
            manifest.write_manifest(out, plan, params_source, entries, params,
                                    next(iter(envs.values())) if len(envs) == 1 else None)
            if r.get("read_from_file"):
                resumed += 1
                if not bar.disable:  # a disabled bar has no counters
                    bar.initial += 1
            if ucs_MPa is not None:
                bar.total += _planned_after({**r, "ucs_MPa": ucs_MPa}, plan)
        bar.update(1)
        bar.set_postfix_str(f"{sum(e['status'] == 'failed' for e in entries.values())} failed", refresh=True)
    bar.close()
    rows = client.submit(table.build, results, plan, pure=False).result()
    path = table.write(Path(out) / table.TABLE, rows)
    counts = {s: sum(r["status"] == s for r in rows) for s in ("done", "failed", "blocked", "capped")}
    return CampaignResult(path, Path(out) / manifest.MANIFEST, rows, counts, time.perf_counter() - t0, resumed)
