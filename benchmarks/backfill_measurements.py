"""Backfill a measurement store (calibrate --measurements) from calibration histories and their
reports' validations: one file per evaluated point and seed, marked "backfilled_from".

    python benchmarks/backfill_measurements.py STORE HISTORY.h5 ...
"""
import sys, json, h5py, numpy as np
from pathlib import Path
from calibrate import api
from calibrate.history import History
from calibrate.objective import LabMeasure
from calibrate.space import Space
from jaxdem.provenance import dumps, write_text_atomic
store = Path(sys.argv[1]); n_new = 0
for h in sys.argv[2:]:
    with h5py.File(h) as f:
        rec = json.loads(f.attrs["problem"])
    evs = History(h, rec).evaluations
    names = [t[0] for t in rec["targets"]]
    m = rec["measure"]
    start = api._record_start(rec)
    from jaxdem.params import MicroParams
    import dataclasses
    base = dataclasses.replace(MicroParams(), **{k: v for k, v in start.items()})
    sp = Space(tuple(rec["space"]["free"]), base, {n: tuple(b) for n, b in rec["space"]["bounds_SI"].items()},
               rec["space"]["ties"], rec["space"]["scale_density"])
    lm = LabMeasure(names, m["particles"], m["seeds"], tensile=m["tensile"], store=store)
    assert {k: v for k, v in lm.describe().items()} == m, (lm.describe(), m)
    pts = [(e.u, e.per_seed, e.elastic) for e in evs]
    rep = Path(h).parent / "report.json"
    if rep.is_file():
        r = json.loads(rep.read_text())
        if "validation" in r:
            vs = r["validation"]["properties"][names[0]]["seeds"]
            best = min(evs, key=lambda e: e.cost)
            lmv = LabMeasure(names, m["particles"], vs, tensile=m["tensile"], store=store)
            per = np.array([r["validation"]["properties"][n]["values"] for n in names])
            for k in range(len(vs)):
                p = sp.params(best.u); path = lmv.stored_path(p, k)
                if not path.exists():
                    write_text_atomic(path, dumps({"measure": lmv.describe(), "seed": vs[k], "params": p.as_settings(),
                        "properties": dict(zip(names, per[:, k])), "simulated_tests": None, "elastic": False,
                        "backfilled_from": str(rep)}, 1) + "\n"); n_new += 1
    for u, per, el in pts:
        p = sp.params(u)
        for k in range(per.shape[1]):
            path = lm.stored_path(p, k)
            if not path.exists():
                write_text_atomic(path, dumps({"measure": lm.describe(), "seed": m["seeds"][k], "params": p.as_settings(),
                    "properties": dict(zip(names, per[:, k])), "simulated_tests": None, "elastic": bool(el),
                    "backfilled_from": h}, 1) + "\n"); n_new += 1
print(n_new, "written")
