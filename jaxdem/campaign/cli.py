"""``python -m jaxdem campaign [PLAN.toml] ...``: the database campaign from the command line.

A LocalCluster by default (``--workers`` processes of ``--threads-per-worker`` threads;
``--in-process``: threads of this process, which share its compiled programs), or the
existing cluster at ``--scheduler ADDRESS``. Compiled programs go to JAX's persistent
compilation cache, ``<out>/xla_cache`` unless JAX_COMPILATION_CACHE_DIR is set, so that
each worker process and each rerun loads what another one compiled. Exit status 0 when every test ended, 1 when
some failed or could not run (the table lists them with their causes), 2 on bad input.
"""
from __future__ import annotations

import dataclasses
import logging
import os
import sys
from pathlib import Path

from jaxdem.lab.options import positive_int
from jaxdem.provenance import dumps

# Measured on this project's shared 2-core machine (docs/database.md, "Workers and threads").
DEFAULT_WORKERS = 2
DEFAULT_THREADS = 1


def add_parser(sub) -> None:
    c = sub.add_parser("campaign", help="the strength database: the plan's tests on dask.distributed, resumable")
    c.add_argument("plan", nargs="?", default=None, metavar="PLAN.toml",
                   help="campaign plan (default: the paper's plan, jaxdem/campaign/paper.toml)")
    c.add_argument("--particles", type=positive_int("--particles"), default=None,
                   help="cube size (default: the plan's loading.particles)")
    c.add_argument("--params", help="micro-parameter TOML file or shipped name (default: the paper's calibration)")
    c.add_argument("--workers", type=positive_int("--workers"), default=DEFAULT_WORKERS,
                   help=f"LocalCluster workers (default {DEFAULT_WORKERS})")
    c.add_argument("--threads-per-worker", type=positive_int("--threads-per-worker"), default=DEFAULT_THREADS,
                   help=f"threads per LocalCluster worker (default {DEFAULT_THREADS})")
    c.add_argument("--in-process", action="store_true", help="LocalCluster workers as threads of this process")
    c.add_argument("--scheduler", metavar="ADDRESS", help="run on the existing Dask cluster at ADDRESS "
                   "(e.g. tcp://10.0.0.1:8786) instead of a LocalCluster")
    c.add_argument("--retry-failed", action="store_true", help="run the tests whose result says failed again")
    c.add_argument("--mix-environments", action="store_true",
                   help="resume a folder whose results were computed with another jax, jaxlib or XLA_FLAGS than "
                        "the workers have (the new results differ at round-off; each records its own)")
    c.add_argument("--out", default="results/campaign", help="campaign folder: table, manifest, results, histories")
    c.add_argument("--table-so-far", action="store_true",
                   help="run nothing: write the table of the tests ended so far in --out "
                        "(<out>/database_so_far.csv) and count those still to run")
    c.add_argument("--json", action="store_true", help="print one JSON object, no progress bar")


def xla_cache(out) -> str:
    """Turn on JAX's persistent compilation cache here and in the worker processes started
    after (they read the environment): JAX_COMPILATION_CACHE_DIR if set, else <out>/xla_cache."""
    import jax

    d = os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str((Path(out) / "xla_cache").resolve()))
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    jax.config.update("jax_compilation_cache_dir", d)
    jax.config.update("jax_persistent_cache_min_compile_time_secs",
                      float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))
    return d


def run(args) -> int:
    from dask.distributed import Client

    from jaxdem.campaign.plan import load_plan
    from jaxdem.campaign.runner import local_cluster, run_campaign
    from jaxdem.lab.samples import cached_sample
    from jaxdem.params import MicroParams, load_toml, params_path

    plan = load_plan(args.plan)
    if args.particles is not None:
        plan = dataclasses.replace(plan, particles=args.particles)
    params = load_toml(args.params) if args.params else MicroParams()
    params_source = str(params_path(args.params)) if args.params else "defaults (the paper's micro-parameters)"
    if args.table_so_far:
        return table_so_far(plan, params, args.out, args.json)
    from jaxdem.campaign import manifest

    manifest.check_folder(args.out, params)  # before any cluster starts
    if not args.scheduler:  # a LocalCluster's workers have this process's environment
        from jaxdem.provenance import environment

        manifest.check_environment(args.out, {"this process": environment()}, mix=args.mix_environments)
    xla_cache(args.out)
    if args.scheduler:
        try:
            cluster, client = None, Client(args.scheduler, timeout="20s")
        except (OSError, TimeoutError, ValueError) as e:
            raise ValueError(f"--scheduler {args.scheduler}: cannot connect ({' '.join(str(e).split())})") from None
    else:
        cached_sample(plan.particles, plan.seed)  # genesis once here, not in every worker at once
        cluster = local_cluster(n_workers=args.workers, threads_per_worker=args.threads_per_worker,
                               processes=not args.in_process, dashboard_address=":0", silence_logs=logging.ERROR)
        client = Client(cluster)
    try:
        print(f"campaign: {plan.source}, {len(plan.blocks)} blocks, {plan.particles} particles; "
              f"Dask dashboard {client.dashboard_link}", file=sys.stderr)
        r = run_campaign(plan, params, args.out, client, params_source, progress=not args.json,
                         retry_failed=args.retry_failed, mix_environments=args.mix_environments)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    bad = [w for w in r.rows if w["status"] in ("failed", "blocked")]
    capped = [w for w in r.rows if w["status"] == "capped"]
    if args.json:
        print(dumps({"table": str(r.table), "manifest": str(r.manifest), "counts": r.counts,
                          "resumed": r.resumed, "wall_s": r.wall_s, "dashboard": client.dashboard_link,
                          "not_done": [{"system": w["system"], "test": w["test"], "sigma3_MPa": w["sigma3_MPa"],
                                        "sigma2_MPa": w["sigma2_MPa"], "status": w["status"], "cause": w["cause"]}
                                       for w in bad + capped]}))
    else:
        print(f"{r.counts['done']} tests done, {r.counts['failed']} failed, {r.counts['blocked']} blocked "
              f"in {r.wall_s:.0f} s ({r.resumed} read from an earlier run) -> {r.table} (manifest {r.manifest})")
        for w in bad + capped:
            print(f"  {w['status']}: {w['system'] or 'intact'} {w['test']} sigma_3 {w['sigma3_MPa']} MPa: {w['cause']}")
    return 1 if bad else 0


def table_so_far(plan, params, out, as_json: bool) -> int:
    """``--table-so-far``: the table of the tests ended in ``out``, nothing run: the rows
    the finished campaign will have for them, except sigma_I where it comes from Modified
    Lade (fitted to the intact tests ended so far; "waiting" with fewer than 4)."""
    from jaxdem.campaign import manifest, table
    from jaxdem.campaign.manifest import BIAXIAL
    from jaxdem.campaign.runner import results_so_far

    if not (Path(out) / manifest.RESULTS).is_dir():
        raise ValueError(f"--out {out}: no campaign results there (run the campaign first)")
    manifest.check_folder(out, params)
    results = results_so_far(plan, params, out)
    if results[0]["status"] == "pending" and any((Path(out) / manifest.RESULTS).glob("*.json")):
        raise ValueError(f"--out {out}: none of its results is this plan's UCS test at these parameters and "
                         f"{plan.particles} particles (give the campaign's plan, --particles and --params)")
    rows = table.build(results, plan, so_far=True)
    path = table.write(Path(out) / table.TABLE_SO_FAR, rows)
    counts = {s: sum(w["status"] == s for w in rows) for s in ("done", "failed", "blocked", "capped", "waiting")}
    counts["pending"] = sum(r["status"] == "pending" for r in results)
    gates_pending = any(r["status"] == "pending" and r.get("step") == BIAXIAL for r in results)
    if as_json:
        print(dumps({"table": str(path), "counts": counts}))
    else:
        more = " (more once their biaxial tests end)" if gates_pending else ""
        print(f"{counts['done']} tests done, {counts['failed']} failed, {counts['blocked']} blocked, "
              f"{counts['waiting']} ended waiting for sigma_I, {counts['pending']} pending{more} -> {path}")
    return 0
