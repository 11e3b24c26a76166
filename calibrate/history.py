"""The HDF5 history of a calibration: every evaluation, written as it happens, from which a
killed calibration resumes.

Layout: root attributes ``problem`` (JSON: targets, space, resolution, seeds, method:
what must match to resume) and ``format``; datasets ``u`` (k, n) coordinates,
``values_SI`` (k, n) free parameters, ``properties`` (k, m) achieved (seed means, in
target order), ``per_seed`` (k, m, s), ``residuals`` (k, m), ``simulated_tests`` (k,)
cumulative, ``wall_s`` (k,) of the evaluation, ``elapsed_s`` (k,) since the start,
``elastic`` (k,) bool (no bond broke in any uniaxial run), ``kind`` (k,) what asked
for it (``point``, ``jacobian``...).

Each append writes the whole file to ``<path>.tmp`` and renames it over ``path``
(``os.replace`` is atomic on POSIX): after a kill at any moment the file on disk is the
complete history up to the last finished evaluation (a few kB per evaluation; the
rewrite is negligible next to one simulated test).
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

FORMAT = "jaxdem-calibration-history-1"
# What a measure may differ in and still warm-start another run: they move the level of
# every property (another sample, another resolution), not what the tests are.
MEASURE_LEVEL = ("seeds", "particles")


@dataclass
class Evaluation:
    """One evaluation of the objective (properties are seed means)."""

    u: np.ndarray
    values_SI: np.ndarray
    properties: np.ndarray
    per_seed: np.ndarray
    residuals: np.ndarray
    simulated_tests: int  # cumulative, this one included
    wall_s: float
    elapsed_s: float
    elastic: bool
    kind: str = "point"
    replayed: bool = field(default=False, compare=False)
    # Which earlier run measured it (a warm start's points; not stored): points of one
    # source share a level, and ``SecantJacobian.regress`` fits one intercept per source.
    source: str = field(default="", compare=False)

    @property
    def cost(self) -> float:
        """0.5 sum r^2 (inf if any property is not finite)."""
        r = self.residuals
        return float(0.5 * r @ r) if np.all(np.isfinite(r)) else float("inf")


class History:
    """Evaluations in memory and on disk (``path`` None: memory only)."""

    def __init__(self, path, problem: dict, resume: bool = True):
        self.path = None if path is None else Path(path)
        self.problem = json.loads(json.dumps(problem))
        self.evaluations: list[Evaluation] = []
        if self.path is not None and self.path.exists():
            if not resume:
                raise ValueError(f"{self.path}: history exists; resume it or choose another --out")
            self._load()

    def _load(self):
        try:
            with h5py.File(self.path, "r") as f:
                if f.attrs.get("format") != FORMAT:
                    raise ValueError(f"{self.path}: not a calibration history (format {f.attrs.get('format')!r})")
                old = json.loads(f.attrs["problem"])
                if old != self.problem:
                    diff = sorted(k for k in set(old) | set(self.problem) if old.get(k) != self.problem.get(k))
                    raise ValueError(f"{self.path}: history of a different calibration (differs in {', '.join(diff)}); "
                                     "use another --out to start afresh")
                k = f["u"].shape[0]
                kinds = [x.decode() if isinstance(x, bytes) else str(x) for x in f["kind"][:]]
                for i in range(k):
                    self.evaluations.append(Evaluation(
                        f["u"][i], f["values_SI"][i], f["properties"][i], f["per_seed"][i], f["residuals"][i],
                        int(f["simulated_tests"][i]), float(f["wall_s"][i]), float(f["elapsed_s"][i]),
                        bool(f["elastic"][i]), kinds[i]))
        except OSError as e:
            raise ValueError(f"{self.path}: unreadable history ({e})") from None

    def append(self, ev: Evaluation) -> None:
        self.evaluations.append(ev)
        if self.path is not None:
            self._write()

    def _write(self):
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(self.path.name + ".tmp")
        evs = self.evaluations
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = FORMAT
            f.attrs["problem"] = json.dumps(self.problem)
            for name in ("u", "values_SI", "properties", "per_seed", "residuals"):
                f[name] = np.stack([getattr(e, name) for e in evs])
            f["simulated_tests"] = np.array([e.simulated_tests for e in evs], np.int64)
            f["wall_s"] = np.array([e.wall_s for e in evs])
            f["elapsed_s"] = np.array([e.elapsed_s for e in evs])
            f["elastic"] = np.array([e.elastic for e in evs], bool)
            f["kind"] = np.array([e.kind for e in evs], dtype=h5py.string_dtype())
        os.replace(tmp, self.path)

    @classmethod
    def prior(cls, path, problem: dict) -> tuple[dict, list[Evaluation]]:
        """(its record, its evaluations) of an earlier calibration of the same targets and
        the same lab tests (a warm start). The method, the free parameters, the start
        (``calibrate.api.warm_start_evaluations`` maps them), the sample seeds and the
        resolution may differ: then its evaluations are only fitted, never reused as points."""
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"warm start {path}: no such history file")
        try:
            with h5py.File(path, "r") as f:
                old = json.loads(f.attrs["problem"]) if f.attrs.get("format") == FORMAT else None
        except (OSError, KeyError, ValueError) as e:
            raise ValueError(f"warm start {path}: unreadable history ({e})") from None
        if old is None:
            raise ValueError(f"warm start {path}: not a calibration history")
        new = json.loads(json.dumps(problem))
        diff = ["targets"] if old.get("targets") != new.get("targets") else []
        tests = [{k: v for k, v in d.get("measure", {}).items() if k not in MEASURE_LEVEL} for d in (old, new)]
        diff += [f"measure.{k}" for k in sorted(set(tests[0]) | set(tests[1])) if tests[0].get(k) != tests[1].get(k)]
        if diff:
            raise ValueError(f"warm start {path}: a history of a different calibration (differs in "
                             f"{', '.join(diff)})")
        return old, cls(path, old).evaluations

    def find(self, u: np.ndarray) -> Evaluation | None:
        """The recorded evaluation at exactly these coordinates (replay after a resume)."""
        for e in self.evaluations:
            if e.u.shape == u.shape and np.array_equal(e.u, u):
                return e
        return None
