"""Gradient quality through long runs: agreement with central differences and spread
across samples, against the number of steps differentiated and against the bond
softening eps. Writes docs/figures/grad_steps.png, grad_softening.png, grad_memory.png and
prints the numbers (JSON with --json PATH).

    /tmp/venv/bin/python benchmarks/gradient_quality.py [--quick] [--json results/grad_quality.json]

Scene: FCC lattice samples (``jaxdem.grad.lattice_sample``, 2 cells: 63 spheres, 240
bonds; seeds 0..S-1 jitter radii and centres), z platens closing at a constant speed,
lateral faces free, local damping 0.7 smoothed with kappa = 1 (``jaxdem.grad``).

Derivatives: forward mode (``jax.jacfwd``) through ``simulate`` gives d sigma_k / d ln p
for the axial stress sigma_k of every record k in one run, i.e. the derivative through
k * record_every steps for every k at once; reverse mode (``micro_gradient``) computes
the same numbers (tests/test_gradients.py checks it against differences). Central
differences in ln p at two steps h (1e-4 and 1e-6) are the reference; where the two
disagree with each other the objective is no longer smooth on that scale (chaos).
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxdem  # noqa: F401  (float64)
from jaxdem import genesis, grad, neighbours
from jaxdem import walls as walls_mod
from jaxdem.bench import uniaxial_platens
from jaxdem.params import MicroParams
from jaxdem.run import simulate
from jaxdem.timestep import critical_timestep

ROOT = Path(__file__).resolve().parents[1]
NAMES = grad.DEFAULT_NAMES + ("bond_strength_mean",)
PRELOAD_STEPS = 6000  # seating at 2 x 0.01 m/s takes about 3,000 steps
FD_NAMES = ("E_c", "Ebar_c", "radius_multiplier")  # the elastic differences (4 long runs each)
STIFF = ("E_c", "Ebar_c", "k_ratio", "k_ratio_bar", "friction", "radius_multiplier")


def states(seeds, strength_mean, platen_speed):
    """(params, [state per seed], dt) with identical array shapes (one compilation)."""
    p = MicroParams(bond_strength_mean=strength_mean, bond_strength_std=0.25 * strength_mean, friction=0.5)
    sts = [uniaxial_platens(genesis.to_state(grad.lattice_sample(2, seed=s, radius_spread=0.02, jitter=0.01), p),
                            platen_speed) for s in seeds]
    pair_cap = max(st.nlist.capacity for st in sts)
    cand_cap = max(st.nlist.candidate_capacity for st in sts)
    wall_cap = max(st.walls.capacity for st in sts)
    excl_width = max(st.nlist.exclude.shape[1] for st in sts)
    out = []
    for st in sts:
        pp, w = st.particles, st.walls
        table = np.pad(np.asarray(st.nlist.exclude), ((0, 0), (0, excl_width - st.nlist.exclude.shape[1])),
                       constant_values=-1)
        nl = neighbours.allocate(pp.pos, pp.radius, float(st.nlist.skin), w.position[0::2], w.position[1::2],
                                 pair_capacity=pair_cap, candidate_capacity=cand_cap, exclude=table)
        out.append(st.replace(nlist=nl, contacts=jax.tree_util.tree_map(
            lambda a: jnp.zeros((pair_cap,) + a.shape[1:], a.dtype), st.contacts),
            walls=walls_mod.with_capacity(w, wall_cap)))
    dt = 0.5 * min(critical_timestep(st, p.model(1.0)) for st in out)
    return p, out, dt


def preload(p, sts, dt, steps):
    """States after ``steps`` forward steps of the same loading (seated on both platens,
    stress building up): differentiation then starts from a loaded sample."""
    model = grad.make_model(p, dt)
    run = jax.jit(simulate, static_argnums=(2, 3))
    return [run(st, model, 1, steps)[0] for st in sts]


def history_fn(n_records, record_every):
    """jit'd (x, state, model, scores, base) -> (sigma (K,), d sigma / d ln x (K, n)): forward mode."""
    def sigma(logx, state, model, scores, base):
        s, m = grad.apply_params(jnp.exp(logx), NAMES, state, model, scores, base)
        _, rec = simulate(s, m, n_records, record_every)
        return jnp.mean(rec.wall_stress[:, 4:6], axis=1)

    val = jax.jit(sigma)
    jac = jax.jit(jax.jacfwd(sigma))
    return val, jac


def study(p, st, dt, softening, val, jac, fd_steps, which):
    """sigma history, forward-mode log-derivatives (K, n) and central differences {h: (K, n)}."""
    _, model, scores, base, x0 = grad.prepare(st, p, NAMES, 1, 1, dt, softening, 1.0)
    lx = jnp.log(jnp.asarray(x0))
    s0 = np.asarray(val(lx, st, model, scores, base))
    d = np.asarray(jac(lx, st, model, scores, base))
    fds = {}
    for h in fd_steps:
        cols = np.full_like(d, np.nan)
        for k in which:
            e = np.zeros(len(NAMES))
            e[k] = h
            cols[:, k] = (np.asarray(val(lx + e, st, model, scores, base))
                          - np.asarray(val(lx - e, st, model, scores, base))) / (2 * h)
        fds[h] = cols
    return s0, d, fds


def rel_err(a, b):
    return np.abs(a - b) / np.maximum(np.abs(b), 1e-300)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="short runs, 2 seeds (a smoke test, ~3 min)")
    ap.add_argument("--json", type=Path, default=None, help="write the numbers here")
    ap.add_argument("--sections", default="elastic,softening,memory",
                    help="comma-separated subset of elastic, softening, memory (default: all)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "figures")
    a = ap.parse_args(argv)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    a.out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    seeds = list(range(2 if a.quick else 4))
    fd_steps = (1e-4, 1e-6)
    result = {"machine": f"{platform.machine()} {platform.processor()} ({jax.devices()[0].platform}, "
                         f"{jax.device_count()} device), python {sys.version.split()[0]}, jax {jax.__version__}"}

    sections = set(a.sections.split(","))
    if not sections <= {"elastic", "softening", "memory"}:
        print(f"gradient_quality: unknown --sections {a.sections!r}", file=sys.stderr)
        return 2
    if "elastic" in sections:
        _elastic(a, plt, seeds, fd_steps, result, t_start)
    if "softening" in sections:
        _softening(a, plt, seeds, fd_steps, result, t_start)
    if "memory" in sections:
        result["memory"] = memory(a.out, plt)
        print(f"memory: {time.perf_counter() - t_start:.0f} s", flush=True)
    result["runtime_s"] = time.perf_counter() - t_start
    print(json.dumps({k: v for k, v in result.items() if k in ("machine", "runtime_s")}))
    _summary(result)
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(result, indent=1))
    return 0


def _elastic(a, plt, seeds, fd_steps, result, t_start):
    """1. elastic loading (unbreakable bonds), derivative vs steps differentiated."""
    n_rec, every = (40, 50) if a.quick else (100, 200)  # 2,000 / 20,000 steps
    p, sts, dt = states(seeds, 1e12, 0.01)
    sts = preload(p, sts, dt, PRELOAD_STEPS)
    val, jac = history_fn(n_rec, every)
    steps = every * np.arange(1, n_rec + 1)
    per_seed = []
    for i, st in enumerate(sts):
        which = [NAMES.index(n) for n in FD_NAMES] if i == 0 else []
        per_seed.append(study(p, st, dt, 0.0, val, jac, fd_steps if i == 0 else (), which))
        print(f"elastic seed {seeds[i]}: {time.perf_counter() - t_start:.0f} s", flush=True)
    s0, d0, fd0 = per_seed[0]
    sens = np.stack([np.abs(d) / np.maximum(np.abs(s), 1e-300)[:, None] for s, d, _ in per_seed])  # |d ln sigma / d ln p|
    logd = np.stack([d for _, d, _ in per_seed])
    spread = np.std(logd, axis=0) / np.maximum(np.abs(np.mean(logd, axis=0)), 1e-300)  # (K, n)
    elastic = {"steps": steps.tolist(), "dt_s": dt, "platen_speed_m_s": 0.01, "preload_steps": PRELOAD_STEPS,
               "sigma_Pa": s0.tolist(), "rel_err_vs_fd": {}, "fd_self_disagreement": {},
               "max_sensitivity_over_seeds": {}, "seed_spread": {}}
    for n in STIFF:
        k = NAMES.index(n)
        if n in FD_NAMES:
            elastic["rel_err_vs_fd"][n] = rel_err(d0[:, k], fd0[1e-6][:, k]).tolist()
            elastic["fd_self_disagreement"][n] = rel_err(fd0[1e-4][:, k], fd0[1e-6][:, k]).tolist()
        elastic["max_sensitivity_over_seeds"][n] = sens[:, :, k].max(axis=0).tolist()
        elastic["seed_spread"][n] = spread[:, k].tolist()
    result["elastic"] = elastic

    fig, ax = plt.subplots(1, 3, figsize=(15, 4.2))
    for n in STIFF:
        k = NAMES.index(n)
        if n in FD_NAMES:
            ax[0].loglog(steps, np.maximum(elastic["rel_err_vs_fd"][n], 1e-12), color=f"C{k}", label=n)
        ax[1].loglog(steps, np.maximum(sens[:, :, k].max(0), 1e-12), color=f"C{k}", label=n)
        ax[2].loglog(steps, np.maximum(spread[:, k], 1e-12), color=f"C{k}", label=n)
    ax[0].loglog(steps, np.maximum(elastic["fd_self_disagreement"]["E_c"], 1e-12), "k:", label="FD h=1e-4 vs 1e-6 (E_c)")
    ax[0].set(xlabel="steps differentiated", ylabel="|AD - FD| / |FD|  (FD h = 1e-6 in ln p)",
              title=f"seed {seeds[0]}: AD vs central differences")
    ax[1].axhline(1e3, color="k", ls="--", lw=0.8)
    ax[1].text(steps[0], 1.3e3, "GradientReport max_sensitivity", fontsize=8)
    ax[1].set(xlabel="steps differentiated", ylabel="max over seeds |d ln sigma / d ln p|", title="gradient magnitude")
    ax[2].set(xlabel="steps differentiated", ylabel="std / |mean| of d sigma / d ln p",
              title=f"spread over {len(seeds)} samples")
    for x in ax:
        x.grid(True, which="both", alpha=0.3)
    ax[0].legend(fontsize=7)
    ax[1].legend(fontsize=7)
    fig.suptitle(f"Elastic uniaxial loading after {PRELOAD_STEPS} steps of seating, 63 bonded spheres, "
                 f"dt = {dt:.3g} s, platens 2 x 0.01 m/s, local damping 0.7 (kappa = 1)", fontsize=10)
    fig.tight_layout()
    a.out.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.out / "grad_steps.png", dpi=110)
    plt.close(fig)



def _softening(a, plt, seeds, fd_steps, result, t_start):
    """2. loading through failure, d peak / d (strength, Ebar_c) against eps. 600 steps:
    the peak comes before the chaos sets in (a run of 1,500 steps peaks after it, where
    no eps gives usable gradients; see docs/differentiability.md)."""
    n_rec, every = 12, 50
    eps_list = [1.0, 0.3, 0.1, 0.03, 0.01, 0.003, 0.001, 0.0]
    p, sts, dt = states(seeds, 0.3e6, 0.05)
    val, jac = history_fn(n_rec, every)
    which = [NAMES.index("bond_strength_mean"), NAMES.index("Ebar_c")]
    peak_steps = (1e-2,) + fd_steps  # 1e-2: the slope of the peak on a macroscopic scale
    soft = {"eps": eps_list, "peak_Pa": [], "grad": [], "fd": {str(h): [] for h in peak_steps}, "argmax_record": []}
    for eps in eps_list:
        peaks, gs, ks = [], [], []
        for st in sts:
            sig, d, _ = study(p, st, dt, eps, val, jac, (), [])
            k = int(np.argmax(sig))  # the max itself: its derivative is the peak record's
            peaks.append(float(sig[k]))
            ks.append(k)
            gs.append(d[k, which].tolist())
        soft["peak_Pa"].append(peaks)
        soft["grad"].append(gs)
        soft["argmax_record"].append(ks)
        for h in peak_steps:
            soft["fd"][str(h)].append(_peak_fd(val, p, sts[0], dt, eps, h, which))
        print(f"softening eps {eps:g}: {time.perf_counter() - t_start:.0f} s", flush=True)
    result["softening"] = soft
    result["softening"].update({"steps": n_rec * every, "dt_s": dt, "platen_speed_m_s": 0.05,
                                "strength_mean_Pa": 0.3e6, "strength_std_Pa": 0.075e6})

    x = np.array(eps_list[:-1])
    peaks = np.array(soft["peak_Pa"])  # (E, S)
    g = np.array(soft["grad"])  # (E, S, 2)
    fd6 = np.array(soft["fd"]["1e-06"])  # (E, 2)
    fd2 = np.array(soft["fd"]["0.01"])
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.2))
    rel_gap = np.abs(peaks[:-1] - peaks[-1]) / peaks[-1]
    ax[0].loglog(x, np.where(rel_gap > 0, rel_gap, np.nan), "o-", alpha=0.7)
    ax[0].set(xlabel="softening eps", ylabel="|peak(eps) - peak(brittle)| / peak(brittle)",
              title="convergence to the brittle peak (one line per sample;\nmissing points: equal to brittle)")
    for j, (n, c) in enumerate(zip(("bond_strength_mean", "Ebar_c"), ("C0", "C1"))):
        ax[1].loglog(x, np.maximum(rel_err(g[:-1, 0, j], fd6[:-1, j]), 1e-12), "o-", color=c, label=f"{n}: AD vs FD h=1e-6")
        ax[1].loglog(x, np.maximum(rel_err(g[:-1, 0, j], fd2[:-1, j]), 1e-12), "s--", color=c, label=f"{n}: AD vs FD h=1e-2")
    sens_peak = g[:-1, :, 0] / peaks[:-1]  # d ln peak / d ln strength, (E, S)
    for si in range(sens_peak.shape[1]):
        ax[2].semilogx(x, sens_peak[:, si], "o-", color="C0", alpha=0.6, label="AD, one line per sample" if si == 0 else None)
    ax[2].semilogx(x, fd2[:-1, 0] / peaks[:-1, 0], "ks--", label=f"FD h=1e-2, sample {seeds[0]}")
    ax[2].axhline(0, color="k", lw=0.5)
    ax[1].set(xlabel="softening eps", ylabel="relative error", title=f"d peak / d ln p, seed {seeds[0]}")
    ax[2].set(xlabel="softening eps", ylabel="d ln peak / d ln strength", title=f"spread over {len(seeds)} samples")
    for axx in ax:
        axx.grid(True, which="both", alpha=0.3)
    ax[1].legend(fontsize=7)
    ax[2].legend(fontsize=7)
    fig.suptitle(f"Loading through failure: bond strength N(0.3, 0.075^2) MPa, {n_rec * every} steps, "
                 f"platens 2 x 0.05 m/s; brittle d peak / d strength = "
                 f"{g[-1, 0, 0]:.3g} (AD), {fd6[-1, 0]:.3g} (FD 1e-6), {fd2[-1, 0]:.3g} (FD 1e-2) Pa", fontsize=10)
    fig.tight_layout()
    fig.savefig(a.out / "grad_softening.png", dpi=110)
    plt.close(fig)



def memory(out, plt, steps=(1000, 10000, 50000), record_every=100):
    """XLA's temp buffer size of the compiled reverse-mode gradient (all 6 stiffness and
    friction names) of the final axial stress, against the number of steps."""
    p = MicroParams()
    st = uniaxial_platens(genesis.to_state(grad.lattice_sample(2, seed=0), p), 0.05)
    dt = 0.5 * critical_timestep(st, p.model(1.0))
    names, model, scores, base, x0 = grad.prepare(st, p, grad.DEFAULT_NAMES, 1, 1, dt, 0.0, 1.0)
    state_bytes = sum(x.nbytes for x in jax.tree_util.tree_leaves(st))
    temp = []
    for n in steps:
        c = grad.value_and_grad_jit.lower(jnp.asarray(x0), st, model, scores, base, names=names,
                                           objective=grad.axial_stress, n_records=n // record_every,
                                           record_every=record_every).compile()
        temp.append(int(c.memory_analysis().temp_size_in_bytes))
    n_rec = np.array(steps) // record_every
    model_states = record_every + 2 * np.ceil(np.sqrt(n_rec))
    fig, ax = plt.subplots(figsize=(5.5, 4))
    ax.semilogx(steps, np.array(temp) / 1e6, "o-", label="compiled temp memory (XLA)")
    ax.semilogx(steps, model_states * state_bytes / 1e6, "k--", label="(record_every + 2 sqrt(n_records)) states")
    ax.set(xlabel="steps differentiated (record_every = 100)", ylabel="MB", ylim=(0, None),
           title=f"reverse-mode memory, 63 spheres (state {state_bytes / 1e3:.0f} kB)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "grad_memory.png", dpi=110)
    plt.close(fig)
    return {"steps": list(steps), "record_every": record_every, "temp_bytes": temp, "state_bytes": state_bytes}


def _peak_fd(val, p, st, dt, eps, h, which):
    """Central difference (in ln p, step h) of max_k sigma_k for the parameters ``which``."""
    _, model, scores, base, x0 = grad.prepare(st, p, NAMES, 1, 1, dt, eps, 1.0)
    lx = jnp.log(jnp.asarray(x0))
    out = []
    for k in which:
        e = np.zeros(len(NAMES))
        e[k] = h
        up = float(np.max(np.asarray(val(lx + e, st, model, scores, base))))
        dn = float(np.max(np.asarray(val(lx - e, st, model, scores, base))))
        out.append((up - dn) / (2 * h))
    return out


def _summary(r):
    if "memory" in r:
        m = r["memory"]
        print("memory: " + ", ".join(f"{n} steps {t / 1e6:.2f} MB" for n, t in zip(m["steps"], m["temp_bytes"]))
              + f" (state {m['state_bytes']} B)")
    if "elastic" not in r:
        e = None
    else:
        e = r["elastic"]
        steps = np.array(e["steps"])
    if e is not None:
        print("elastic: steps, |AD-FD|/|FD| (E_c, Ebar_c), FD self-disagreement (E_c), max sensitivity (E_c)")
    for i in [] if e is None else np.unique(np.clip(np.searchsorted(steps, [100, 300, 1000, 3000, 10000, 20000]), 0, len(steps) - 1)):
        print(f"  {steps[i]:6d}  {e['rel_err_vs_fd']['E_c'][i]:.2e} {e['rel_err_vs_fd']['Ebar_c'][i]:.2e}  "
              f"{e['fd_self_disagreement']['E_c'][i]:.2e}  {e['max_sensitivity_over_seeds']['E_c'][i]:.3g}")
    if "softening" not in r:
        return
    s = r["softening"]
    print("softening: eps, peak gap to brittle (seed 0), d peak/d ln strength AD, FD(1e-6), FD(1e-2); "
          "d peak/d ln Ebar_c AD, FD(1e-6), FD(1e-2); spread over samples of d peak/d ln strength")
    for i, eps in enumerate(s["eps"]):
        gap = (s["peak_Pa"][i][0] - s["peak_Pa"][-1][0]) / s["peak_Pa"][-1][0]
        g = np.array(s["grad"][i])
        cv = np.std(g[:, 0]) / max(abs(np.mean(g[:, 0])), 1e-300)
        print(f"  {eps:6g}  {gap: .3e}  {g[0, 0]: .4g} {s['fd']['1e-06'][i][0]: .4g} {s['fd']['0.01'][i][0]: .4g}   "
              f"{g[0, 1]: .4g} {s['fd']['1e-06'][i][1]: .4g} {s['fd']['0.01'][i][1]: .4g}   {cv:.3g}")


if __name__ == "__main__":
    sys.exit(main())
