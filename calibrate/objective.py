"""The calibration objective: run the lab tests the targets need at a chosen resolution,
return each property (mean over sample seeds) and the weighted relative residuals,
counting the simulated tests and writing every evaluation to the history.

Which tests (``LabMeasure``), by property (``calibrate.targets.PROPERTIES[...].group``):

* UCS_MPa, E_GPa, nu only: one uniaxial test (``jaxdem.lab.registry.run_test``; UCS is
  its peak, as in ``jaxdem.lab.macro``);
* tensile_MPa, cohesion_MPa, friction_deg: the Table-1 set of
  ``jaxdem.lab.macro.macro_properties`` (uniaxial, Brazilian, triaxials), read by name;
  the tensile strength as ``tensile`` says (``TENSILE``): "centre" (default), Hondros'
  centre stress of the disc between 60 deg jaws, which splits at its centre; "isrm",
  2 P / (pi D t) with the ISRM jaws (at <= 8,000 particles a lower bound set by crushing
  under the narrow jaws, docs/lab_tests.md "Brazilian test: the ISRM disc");
* B_per_mm: the joint normal test on the 50 x 100 mm cylinder (NaN, unmeasured, when the
  jointed run stops at the test's strain limit before the top stress);
* joint_friction_deg, joint_shear_stiffness_GPa_per_m: direct shear of the 50 x 50 mm
  cylinder at ``shear_normal_MPa`` (Coulomb fit; stiffness = mean secant stiffness).
  Default 0.1, 0.2, 0.3 MPa, the normal stresses of docs/joints.md (phi = 26.8 deg there
  for mu_J = 0.5); at 0.5, 1.0, 1.5 MPa the fit gave 10.9 deg on the same sample.

Each seed is another sample of the same resolution (``cached_sample(particles, seed)``);
the properties are the seed means (the macro response is smooth in expectation, one
sample is chaotic: docs/differentiability.md).
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from calibrate.history import Evaluation, History
from calibrate.space import Space
from calibrate.targets import PROPERTIES, Target
from jaxdem.params import MicroParams


class BudgetExhausted(RuntimeError):
    """The next evaluation would exceed the budget of simulated tests."""


@dataclass
class Measurement:
    """What one sample gave: properties {name: value}, the number of simulated tests, and
    whether the uniaxial run (if any) ended with no broken bond (elastic throughout)."""

    properties: dict
    simulated_tests: int
    elastic: bool = False


# tensile definition -> (options of the Brazilian test, the macro_properties key read)
TENSILE = {
    "centre": ({"jaw_arc_deg": 60.0}, "tensile_hondros_centre_MPa"),
    "isrm": ({}, "tensile_MPa"),
}


# The lab's B = 0.59 /mm closes a joint by millimetres over the test's stresses (on the
# log-linear branch 2.3 mm from 0.3 to 1.2 MPa, more below sigma* = k_n,min / B): the
# joint normal test's own 2 % of the 100 mm cylinder cuts such a run short
# (docs/calibration.md, "Joint").
JOINT_NORMAL_STRAIN_LIMIT = 0.1


class LabMeasure:
    """The lab tests behind ``names`` on the cube of ``particles`` (joint tests: the
    cylinders at ``joint_d_min_m``) for each seed. ``test_kw``: keyword arguments of every
    cube test (``run_test`` / ``macro_properties``: rate, dt, strain_limit...);
    ``samples``: explicit cube samples instead of ``cached_sample(particles, seed)``;
    ``tensile``: which tensile strength (``TENSILE``: "centre", default, or "isrm");
    ``cylinders``: explicit joint-test cylinders, {"joint_normal" or "direct_shear": one
    per seed}, instead of the cached ones (a small box in tests);
    ``joint_normal_strain_limit``: where the joint normal test's runs stop
    (``JOINT_NORMAL_STRAIN_LIMIT``); ``store``: a folder of measurements, one JSON file per
    (measure, seed, micro-parameters, code version), written atomically: a sample already
    measured at exactly these parameters (another run's seed, a validation, a resume) is
    read back instead of simulated, and counts no simulated test. Explicit samples or
    cylinders have no seed to key by and are never stored."""

    def __init__(self, names: Sequence[str], particles: int = 2000, seeds: Sequence[int] = (0,),
                 samples=None, test_kw: dict | None = None, joint_d_min_m: float | None = None,
                 shear_normal_MPa: Sequence[float] = (0.1, 0.2, 0.3), joint_kw: dict | None = None,
                 tensile: str = "centre", cylinders: dict | None = None,
                 joint_normal_strain_limit: float = JOINT_NORMAL_STRAIN_LIMIT, store=None):
        self.names = tuple(names)
        self.store = None if store is None else Path(store)
        self.joint_normal_strain_limit = float(joint_normal_strain_limit)
        if tensile not in TENSILE:
            raise ValueError(f"unknown tensile definition {tensile!r}; choose {' or '.join(TENSILE)}")
        self.tensile = tensile
        self.groups = {PROPERTIES[n].group for n in self.names}
        if int(particles) != particles or particles < 1:
            raise ValueError(f"particles must be a positive integer, got {particles!r}")
        self.particles = int(particles)
        self.seeds = tuple(int(s) for s in seeds)
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise ValueError(f"seeds must be distinct and at least one, got {list(seeds)}")
        self._samples = None if samples is None else list(samples)
        if self._samples is not None and len(self._samples) != len(self.seeds):
            raise ValueError(f"{len(self._samples)} samples for {len(self.seeds)} seeds")
        self.test_kw = dict(test_kw or {})
        self.joint_kw = dict(joint_kw or {})
        self.joint_d_min_m = joint_d_min_m
        self.shear_normal_MPa = tuple(float(s) for s in shear_normal_MPa)
        self._cylinders = {g: list(c) for g, c in (cylinders or {}).items()}
        for g, c in self._cylinders.items():
            if g not in ("joint_normal", "direct_shear") or len(c) != len(self.seeds):
                raise ValueError(f"cylinders: {g!r} needs one cylinder per seed ({len(self.seeds)}), "
                                 f"for joint_normal or direct_shear")

    def describe(self) -> dict:
        d = {"particles": self.particles if self._samples is None else [s.n_particles for s in self._samples],
             "seeds": list(self.seeds), "test_kw": {k: repr(v) for k, v in sorted(self.test_kw.items())},
             "joint_d_min_m": self.joint_d_min_m, "shear_normal_MPa": list(self.shear_normal_MPa),
             "groups": sorted(self.groups), "tensile": self.tensile}
        if self.joint_kw:  # only then: the records of runs before the option stay as they were
            d["joint_kw"] = {k: repr(v) for k, v in sorted(self.joint_kw.items())}
        if "joint_normal" in self.groups:
            d["joint_normal_strain_limit"] = self.joint_normal_strain_limit
        if self._cylinders:
            d["cylinders"] = {g: [c.n_particles for c in cs] for g, cs in sorted(self._cylinders.items())}
        return d

    def sample(self, k: int):
        if self._samples is not None:
            return self._samples[k]
        from jaxdem.lab.samples import cached_sample
        return cached_sample(self.particles, self.seeds[k])

    def _cylinder(self, group: str, k: int, size_m, d_min: float, seed: int):
        if group in self._cylinders:
            return self._cylinders[group][k]
        from jaxdem.lab.samples import cached_cylinder
        return cached_cylinder(size_m, d_min, seed)

    def stored_path(self, params: MicroParams, k: int) -> Path | None:
        """The file of sample ``k``'s measurement at ``params`` in ``store`` (None: not stored)."""
        if self.store is None or self._samples is not None or self._cylinders:
            return None
        from jaxdem.provenance import run_key
        what = {k_: v for k_, v in self.describe().items() if k_ != "seeds"}
        return self.store / f"{run_key({'measure': what, 'seed': self.seeds[k], 'params': params.as_settings()})}.json"

    def __call__(self, params: MicroParams, k: int) -> Measurement:
        path = self.stored_path(params, k)
        if path is not None and path.is_file():
            try:
                d = json.loads(path.read_text())
                props = {n: _stored_value(v) for n, v in d["properties"].items()}
                return Measurement(props, 0, bool(d["elastic"]))
            except (ValueError, KeyError, TypeError) as e:
                raise ValueError(f"stored measurement {path}: unreadable ({e}); delete it to measure again") from None
        m = self._measure(params, k)
        if path is not None:
            from jaxdem.provenance import dumps, write_text_atomic
            write_text_atomic(path, dumps({"measure": self.describe(), "seed": self.seeds[k],
                                           "params": params.as_settings(), "properties": m.properties,
                                           "simulated_tests": m.simulated_tests, "elastic": m.elastic}, 1) + "\n")
        return m

    def _measure(self, params: MicroParams, k: int) -> Measurement:
        from jaxdem.lab import macro
        from jaxdem.lab.registry import run_test
        props, tests, elastic = {}, 0, False
        if self.groups & {"uniaxial", "macro"}:
            cube = self.sample(k)
            if "macro" in self.groups:
                brazilian, key = TENSILE[self.tensile]
                mp, results = macro.macro_properties(cube, params, brazilian=brazilian, **self.test_kw)
                props.update(mp)
                props["tensile_MPa"] = mp[key]
                tests += len(results)
                uni = results[0]
            else:
                uni = run_test("uniaxial", cube, params, **self.test_kw)
                props.update({"UCS_MPa": uni.summary["peak_MPa"], "E_GPa": uni.summary["E_GPa"],
                              "nu": uni.summary["nu"]})
                tests += 1
            elastic = uni.summary["cracks_tensile"] + uni.summary["cracks_shear"] == 0
        if self.groups & {"joint_normal", "direct_shear"}:
            from jaxdem.lab import measure
            from jaxdem.lab.samples import DEFAULT_D_MIN_M, NORMAL_SIZE_M, SHEAR_SIZE_M
            d_min = self.joint_d_min_m or DEFAULT_D_MIN_M
            seed = self.seeds[k]
            if "joint_normal" in self.groups:
                from jaxdem.lab.joint_normal import joint_normal
                cyl = self._cylinder("joint_normal", k, NORMAL_SIZE_M, d_min, seed)
                r = joint_normal(cyl, params, strain_limit=self.joint_normal_strain_limit, **self.joint_kw).summary
                # A jointed run stopped by the test's strain limit before the intact run's
                # top stress has a closure window capped by the cylinder's height: its B is
                # a floor of the test (1.7-1.8 /mm on the 50 mm cylinder whatever B^J,
                # k_n,min^J; docs/calibration.md), not the joint's: unmeasured (NaN).
                props["B_per_mm"] = r["B_per_mm"] if r["jointed_ended_by"] == "max_stress" else math.nan
                tests += 1
            if "direct_shear" in self.groups:
                from jaxdem.lab.direct_shear import direct_shear
                cyl = self._cylinder("direct_shear", k, SHEAR_SIZE_M, d_min, seed)
                runs = [direct_shear(cyl, params, sn, **self.joint_kw).summary for sn in self.shear_normal_MPa]
                fit = measure.fit_friction([r["normal_MPa"] for r in runs], [r["peak_shear_MPa"] for r in runs])
                props["joint_friction_deg"] = fit["friction_deg"]
                props["joint_shear_stiffness_GPa_per_m"] = float(np.mean([r["shear_stiffness_GPa_per_m"]
                                                                          for r in runs]))
                tests += len(runs)
        return Measurement(props, tests, bool(elastic))


def _stored_value(v):
    """A property read back from the store: numbers as floats (ints too; None, JSON's null,
    as NaN), lists (the triaxial points) element by element, text as text."""
    if isinstance(v, list):
        return [_stored_value(x) for x in v]
    if isinstance(v, str):
        return v
    return math.nan if v is None else float(v)


@dataclass
class Objective:
    """``objective(u)`` -> Evaluation at coordinates ``u`` of ``space``.

    measure(params, k) -> Measurement: what sample ``k`` of ``n_samples`` gives (a
    ``LabMeasure``, or any function with that signature: tests use a cheap closed form).
    budget: at most this many simulated tests in all (None: no limit); an evaluation that
    would pass it (at the cost of the one before) raises BudgetExhausted; the first always runs. history: the ``History`` every evaluation is
    appended to; an evaluation it already holds (same coordinates, after a resume) is
    replayed from it without simulating. progress(evaluation, objective): called after each.
    prior: evaluations of earlier runs this one warm-starts from: a point among them is
    free (no simulated test, not in the budget) and they are what
    ``SecantJacobian.regress`` fits; prior_reusable False (earlier runs on other sample
    seeds): they are only fitted, every point is measured.
    """

    targets: tuple[Target, ...]
    space: Space
    measure: Callable
    n_samples: int = 1
    budget: int | None = None
    history: History | None = None
    progress: Callable | None = None
    prior: tuple = ()
    prior_reusable: bool = True
    simulated_tests: int = 0
    evaluations: list = field(default_factory=list)
    _t0: float = field(default_factory=time.perf_counter)
    _elapsed0: float = 0.0
    _per_eval: int | None = None

    def __post_init__(self):
        self.targets = tuple(self.targets)
        names = [t.name for t in self.targets]
        if not names or len(set(names)) != len(names):
            raise ValueError(f"targets must be distinct and at least one, got {names}")
        if self.budget is not None and (int(self.budget) != self.budget or self.budget < 1):
            raise ValueError(f"budget must be a positive integer of simulated tests, got {self.budget!r}")
        if self.history is None:
            self.history = History(None, {})

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(t.name for t in self.targets)

    def residuals(self, properties: np.ndarray) -> np.ndarray:
        return np.array([t.residual(float(v)) for t, v in zip(self.targets, properties)])

    def __call__(self, u, kind: str = "point") -> Evaluation:
        u = np.asarray(self.space.clip(np.asarray(u, float)), float)
        for e in self.evaluations:  # the same point again (a simplex revisiting it): free
            if np.array_equal(e.u, u):
                return e
        for e in self.prior:  # measured by the earlier run this one starts from (on these seeds)
            if self.prior_reusable and np.array_equal(e.u, u):
                self.evaluations.append(e)
                if self.progress:
                    self.progress(e, self)
                return e
        old = self.history.find(u)
        if old is not None:  # resume: replay what the killed run computed
            if old.simulated_tests > self.simulated_tests:
                self._per_eval = old.simulated_tests - self.simulated_tests
                self.simulated_tests = old.simulated_tests
            self._elapsed0 = max(self._elapsed0, old.elapsed_s)
            self._t0 = time.perf_counter()
            old.replayed = True
            self.evaluations.append(old)
            if self.progress:
                self.progress(old, self)
            return old
        if self.budget is not None and self._per_eval and self.simulated_tests + self._per_eval > self.budget:
            raise BudgetExhausted(f"budget of {self.budget} simulated tests reached ({self.simulated_tests} used)")
        params = self.space.params(u)
        t = time.perf_counter()
        per_seed = np.full((len(self.targets), self.n_samples), np.nan)
        tests, elastic = 0, True
        for k in range(self.n_samples):
            m = self.measure(params, k)
            tests += m.simulated_tests
            elastic &= m.elastic
            for i, n in enumerate(self.names):
                v = m.properties.get(n, math.nan)
                per_seed[i, k] = v if v is not None and math.isfinite(v) else math.nan
        wall = time.perf_counter() - t
        self.simulated_tests += tests
        self._per_eval = tests
        props = per_seed.mean(axis=1)  # NaN where a seed failed to give the property
        ev = Evaluation(u=u, values_SI=self.space.from_u(u), properties=props, per_seed=per_seed,
                        residuals=self.residuals(props), simulated_tests=self.simulated_tests, wall_s=wall,
                        elapsed_s=self._elapsed0 + time.perf_counter() - self._t0, elastic=bool(elastic), kind=kind)
        self.history.append(ev)
        self.evaluations.append(ev)
        if self.progress:
            self.progress(ev, self)
        return ev

    def best(self) -> Evaluation:
        if not self.evaluations:
            raise RuntimeError("no evaluation yet")
        return min(self.evaluations, key=lambda e: e.cost)

    def met(self, ev: Evaluation) -> bool:
        return all(t.met(float(v)) for t, v in zip(self.targets, ev.properties))

    def errors_pct(self, ev: Evaluation) -> dict:
        return {t.name: t.error_pct(float(v)) for t, v in zip(self.targets, ev.properties)}
