"""In what order the campaign's tasks start on a LocalCluster of W workers (threads of this
process, one thread each, Dask queue off as the campaign's ``local_cluster``): the paper's
plan, 3 gated tests a gate, submitted by ``runner.submit_plan``; each task sleeps instead of
running a test. ``--resumed B``: the first B blocks' biaxial tests end at once (read from an
earlier run's files), as on a resume. Prints, per W, the median over the repeats of where
the last biaxial test starts and how many gated tests start before it.

    python benchmarks/campaign_order.py --workers 1 2 4 --repeats 5 [--resumed 3] [--json FILE]
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jaxdem  # noqa: E402,F401
from jaxdem.campaign.plan import load_plan  # noqa: E402
from jaxdem.campaign.runner import BIAXIAL, local_cluster, submit_plan  # noqa: E402


def order(workers: int, resumed_blocks: tuple, test_s: float) -> list[str]:
    from dask.distributed import Client, Event, wait

    def task(block, i, step, ucs=None, gate=None):
        if ucs is None:  # the UCS test waits until every task is submitted, as minutes-long tests do
            Event("submitted").wait(60)
        t = time.perf_counter()
        time.sleep(0.001 if step == BIAXIAL and block in resumed_blocks else test_s)
        return ("ucs" if ucs is None else "biaxial" if step == BIAXIAL else "gated"), t

    plan = dataclasses.replace(load_plan(None), max_sigma2_steps=3)
    with local_cluster(n_workers=workers, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        with Client(cluster) as c:
            _, slots = submit_plan(c, plan, task)
            Event("submitted").set()
            wait(list(slots))
            return [k for k, _ in sorted((f.result() for f in slots), key=lambda r: r[1])]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--resumed", type=int, default=0, help="blocks whose biaxial tests end at once")
    ap.add_argument("--test-s", type=float, default=0.05, help="seconds a test sleeps")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    blocks = tuple(load_plan(None).blocks[:a.resumed])
    out = {}
    for w in a.workers:
        last, before = [], []
        for _ in range(a.repeats):
            started = order(w, blocks, a.test_s)
            b = [n for n, k in enumerate(started) if k == "biaxial"]
            last.append(max(b) + 1)
            before.append(sum(1 for n, k in enumerate(started) if k == "gated" and n < max(b)))
        out[w] = {"tasks": len(started), "last_biaxial_starts": last, "gated_before_it": before}
        print(f"{w} worker(s): the last biaxial test starts at {statistics.median(last):g} of {len(started)} "
              f"(runs {last}); gated tests before it: median {statistics.median(before):g} (runs {before})", flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps({"resumed_blocks": list(blocks), "test_s": a.test_s, "workers": out}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
