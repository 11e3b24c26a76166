"""Strength databases: the ``StrengthData`` container and CSV / HDF5 files with validation.

File columns (MPa; F columns dimensionless): sigma1_MPa (the strength sigma_J, or sigma_I
for intact tests), sigma2_MPa, sigma3_MPa, sigma_I_MPa, sigma_c_MPa, F11, F22, F33,
optional system (a label such as '030/15+075/45'), optional status and peak_reached
(CSV: rows whose status is not "done", e.g. a simulation campaign's failed tests, or whose
peak_reached is "false", a test ended before its peak, are left out, and
``StrengthData.left_out`` lists them). Inside the code stresses are Pa.
HDF5 files hold one 1-D dataset per column at the file root (system as strings).
"""
from __future__ import annotations

import csv
import dataclasses
import os
from typing import Sequence

import h5py
import jax
import jax.numpy as jnp
import numpy as np

from jaxdem.provenance import atomic_path

__all__ = ["StrengthData", "COLUMNS", "INTACT_COLUMNS", "make", "load", "save", "validate"]

COLUMNS = ("sigma1_MPa", "sigma2_MPa", "sigma3_MPa", "sigma_I_MPa", "sigma_c_MPa", "F11", "F22", "F33")
INTACT_COLUMNS = ("sigma1_MPa", "sigma2_MPa", "sigma3_MPa")
_FIELDS = ("sigma1", "sigma2", "sigma3", "sigma_I", "sigma_c", "F11", "F22", "F33")
_MPA = 1e6


@dataclasses.dataclass(frozen=True)
class StrengthData:
    """n strength tests. Stresses in Pa, fracture tensor components dimensionless; each shape (n,).

    sigma1 is the measured strength (sigma_J for jointed blocks, sigma_I for intact tests).
    system: one label per test ('' for intact); source: where the data came from (for messages).
    """

    sigma1: jax.Array
    sigma2: jax.Array
    sigma3: jax.Array
    sigma_I: jax.Array
    sigma_c: jax.Array
    F11: jax.Array
    F22: jax.Array
    F33: jax.Array
    system: tuple[str, ...] = ()
    source: str = "<memory>"
    left_out: tuple[int, ...] = ()  # file rows left out by their status column

    @property
    def n(self) -> int:
        return int(self.sigma1.shape[0])

    def replace(self, **changes) -> "StrengthData":
        return dataclasses.replace(self, **changes)

    def take(self, index) -> "StrengthData":
        """The tests at ``index`` (an integer array or boolean mask)."""
        idx = np.arange(self.n)[np.asarray(index)]
        arrays = {f: getattr(self, f)[idx] for f in _FIELDS}
        system = tuple(self.system[i] for i in idx) if self.system else ()
        return StrengthData(**arrays, system=system, source=self.source)


jax.tree_util.register_dataclass(StrengthData, data_fields=list(_FIELDS), meta_fields=["system", "source", "left_out"])


def make(sigma1, sigma2, sigma3, sigma_I=None, sigma_c=None, F11=0.0, F22=0.0, F33=0.0,
         system: Sequence[str] = (), source: str = "<memory>") -> StrengthData:
    """Build validated data from arrays in Pa (sigma_I defaults to sigma1, sigma_c to 1 Pa: intact use)."""
    s1 = np.atleast_1d(np.asarray(sigma1, dtype=float))
    cols = {"sigma1": s1, "sigma2": sigma2, "sigma3": sigma3,
            "sigma_I": s1 if sigma_I is None else sigma_I, "sigma_c": 1.0 if sigma_c is None else sigma_c,
            "F11": F11, "F22": F22, "F33": F33}
    arrays = {k: np.broadcast_to(np.asarray(v, dtype=float), s1.shape).copy() for k, v in cols.items()}
    system = tuple(str(s) for s in system)
    if system and len(system) != s1.shape[0]:
        raise ValueError(f"{source}: {len(system)} system labels for {s1.shape[0]} tests")
    validate(arrays, source)
    return StrengthData(**{k: jnp.asarray(v) for k, v in arrays.items()}, system=system, source=source)


def validate(arrays: dict[str, np.ndarray], source: str, rows: Sequence[int] | None = None) -> None:
    """Check finite values, sigma_1 >= sigma_2 >= sigma_3 >= 0, sigma_I > 0, sigma_c > 0, F >= 0.

    Raises ValueError naming the source, the row (rows[i], default i + 1) and the column.
    """
    col = {"sigma1": "sigma1_MPa", "sigma2": "sigma2_MPa", "sigma3": "sigma3_MPa", "sigma_I": "sigma_I_MPa",
           "sigma_c": "sigma_c_MPa", "F11": "F11", "F22": "F22", "F33": "F33"}
    scale = {k: (_MPA if k.startswith("sigma") else 1.0) for k in col}

    def fail(field, i, what):
        v = arrays[field][i] / scale[field]
        raise ValueError(f"{source}: row {i + 1 if rows is None else rows[i]}, column {col[field]}: value {v:g} {what}")

    for f in _FIELDS:
        bad = np.flatnonzero(~np.isfinite(arrays[f]))
        if bad.size:
            fail(f, bad[0], "is not a finite number")
    checks = [("sigma2", arrays["sigma2"] > arrays["sigma1"], "exceeds sigma1_MPa (need sigma1 >= sigma2)"),
              ("sigma3", arrays["sigma3"] > arrays["sigma2"], "exceeds sigma2_MPa (need sigma2 >= sigma3)"),
              ("sigma3", arrays["sigma3"] < 0, "is negative (need sigma3 >= 0, compression positive)"),
              ("sigma_I", arrays["sigma_I"] <= 0, "must be > 0"),
              ("sigma_c", arrays["sigma_c"] <= 0, "must be > 0"),
              ("F11", arrays["F11"] < 0, "must be >= 0 (a fracture tensor diagonal)"),
              ("F22", arrays["F22"] < 0, "must be >= 0 (a fracture tensor diagonal)"),
              ("F33", arrays["F33"] < 0, "must be >= 0 (a fracture tensor diagonal)")]
    for f, mask, what in checks:
        bad = np.flatnonzero(mask)
        if bad.size:
            fail(f, bad[0], what)


MAX_STRESS_MPA = 1e5  # 100 GPa: no rock strength; squared residuals of such values overflow a fit


def fit_usable(arrays: dict[str, np.ndarray], source: str, rows: Sequence[int] | None = None) -> None:
    """Refuse data a fit cannot use (R^2 would be nan): stresses beyond ``MAX_STRESS_MPA``
    and fewer than two distinct sigma1_MPa values (no spread: R^2 = 1 - SS_res / SS_tot
    is undefined)."""
    for f, name in (("sigma1", "sigma1_MPa"), ("sigma2", "sigma2_MPa"), ("sigma3", "sigma3_MPa"),
                    ("sigma_I", "sigma_I_MPa"), ("sigma_c", "sigma_c_MPa")):
        bad = np.flatnonzero(np.abs(arrays[f]) > MAX_STRESS_MPA * _MPA)
        if bad.size:
            i = bad[0]
            raise ValueError(f"{source}: row {i + 1 if rows is None else rows[i]}, column {name}: value "
                             f"{arrays[f][i] / _MPA:g} is above {MAX_STRESS_MPA:g} MPa (no rock strength; a fit "
                             f"would overflow)")
    s1 = arrays["sigma1"] / _MPA
    if np.unique(s1).size < 2:
        raise ValueError(f"{source}: sigma1_MPa has no spread ({s1.size} row(s), all {s1[0]:g} MPa): R^2 is "
                         f"undefined; a fit needs at least two different strengths")


def _from_columns(columns: dict[str, list], system: list[str] | None, path: str, rows=None):
    n = len(next(iter(columns.values()))) if columns else 0
    if n == 0:
        raise ValueError(f"{path}: no data rows")
    arrays = {}
    for field, name in zip(_FIELDS, COLUMNS):
        if name in columns:
            arrays[field] = np.asarray(columns[name], dtype=float) * (_MPA if field.startswith("sigma") else 1.0)
    if "sigma_I" not in arrays:
        arrays["sigma_I"] = arrays["sigma1"].copy()
    if "sigma_c" not in arrays:
        arrays["sigma_c"] = np.ones(n)
    for f in ("F11", "F22", "F33"):
        arrays.setdefault(f, np.zeros(n))
    validate(arrays, path, rows)
    fit_usable(arrays, path, rows)
    return StrengthData(**{k: jnp.asarray(arrays[k]) for k in _FIELDS},
                        system=tuple(system) if system else (), source=path)


def _load_csv(path: str, required) -> StrengthData:
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not UTF-8 text (byte {e.start}: {e.reason}); a CSV of numbers is") from None
    except csv.Error as e:
        raise ValueError(f"{path}: not a CSV file ({e})") from None
    except OSError as e:
        raise ValueError(f"{path}: cannot read ({e.strerror})") from None
    if not rows:
        raise ValueError(f"{path}: empty file (need a header row with {', '.join(required)})")
    header = [h.strip() for h in rows[0]]
    for name in required:
        if name not in header:
            raise ValueError(f"{path}: missing column {name} (header has {', '.join(header) or 'nothing'})")
    index = {h: i for i, h in enumerate(header)}
    numeric = [c for c in COLUMNS if c in index]
    columns: dict[str, list] = {c: [] for c in numeric}
    system = [] if "system" in index else None
    body = [(i, r) for i, r in enumerate(rows[1:], start=1) if any(cell.strip() for cell in r)]
    left_out = ()
    if "status" in index or "peak_reached" in index:
        # A campaign row that is not done, or whose test ended before its peak (its sigma_1 is
        # not a strength), is left out.
        def out(r):
            return not is_strength(r[index["status"]] if "status" in index else None,
                                   r[index["peak_reached"]] if "peak_reached" in index else None)
        left_out = tuple(i for i, r in body if len(r) == len(header) and out(r))
        body = [(i, r) for i, r in body if i not in left_out]
    for i, r in body:
        if len(r) != len(header):
            raise ValueError(f"{path}: row {i}: has {len(r)} fields, the header has {len(header)}")
        for c in numeric:
            text = r[index[c]].strip()
            try:
                columns[c].append(float(text))
            except ValueError:
                raise ValueError(f"{path}: row {i}, column {c}: {text!r} is not a number") from None
        if system is not None:
            system.append(r[index["system"]].strip())
    if not body:
        raise ValueError(f"{path}: no data rows" + (f" with status done ({len(left_out)} left out)" if left_out else ""))
    return _from_columns(columns, system, path, [i for i, _ in body]).replace(left_out=left_out)


def _load_hdf5(path: str, required) -> StrengthData:
    try:
        fh = h5py.File(path, "r")
    except OSError as e:
        raise ValueError(f"{path}: not a readable HDF5 file ({e})") from None
    with fh:
        for name in required:
            if name not in fh:
                raise ValueError(f"{path}: missing dataset {name} (file has {', '.join(sorted(fh)) or 'nothing'})")
        columns = {}
        n = None
        for c in COLUMNS:
            if c in fh:
                a = np.asarray(fh[c][()])
                if a.ndim != 1 or (n is not None and a.shape[0] != n):
                    raise ValueError(f"{path}: column {c}: shape {a.shape}, expected ({n if n else 'n'},)")
                n = a.shape[0]
                if not np.issubdtype(a.dtype, np.number):
                    raise ValueError(f"{path}: column {c}: dtype {a.dtype} is not numeric")
                columns[c] = a.astype(float).tolist()
        system = None
        if "system" in fh:
            system = [s.decode() if isinstance(s, bytes) else str(s) for s in fh["system"][()]]
            if len(system) != n:
                raise ValueError(f"{path}: column system: {len(system)} labels for {n} rows")
    return _from_columns(columns, system, path)


def is_strength(status: str | None, peak_reached: str | None) -> bool:
    """Whether a table row's sigma_1 is a strength to fit: its ``status`` (None: no such
    column) is "done" and its ``peak_reached`` (None: no such column) is not "false"."""
    return ((status is None or status.strip() == "done")
            and (peak_reached is None or peak_reached.strip().lower() != "false"))


def load(path: str | os.PathLike, intact: bool = False) -> StrengthData:
    """Load and validate strength data from a .csv or .h5/.hdf5 file.

    intact=True needs only sigma1_MPa, sigma2_MPa, sigma3_MPa (the rest default:
    sigma_I = sigma1, sigma_c = 1 Pa, F = 0). Errors name the file, row and column.
    """
    path = os.fspath(path)
    required = INTACT_COLUMNS if intact else COLUMNS
    if os.path.isdir(path):
        raise ValueError(f"{path}: is a folder, not a data file")
    if not os.path.isfile(path):
        raise ValueError(f"{path}: no such file")
    ext = os.path.splitext(path)[1].lower()
    if ext == ".csv":
        return _load_csv(path, required)
    if ext in (".h5", ".hdf5"):
        return _load_hdf5(path, required)
    raise ValueError(f"{path}: unknown extension {ext!r} (use .csv, .h5 or .hdf5)")


def save(data: StrengthData, path: str | os.PathLike) -> None:
    """Write data to .csv or .h5/.hdf5 in the file columns (MPa)."""
    path = os.fspath(path)
    cols = {name: np.asarray(getattr(data, f)) / (_MPA if f.startswith("sigma") else 1.0)
            for f, name in zip(_FIELDS, COLUMNS)}
    ext = os.path.splitext(path)[1].lower()
    if ext not in (".csv", ".h5", ".hdf5"):
        raise ValueError(f"{path}: unknown extension {ext!r} (use .csv, .h5 or .hdf5)")
    with atomic_path(path) as tmp:  # a reader sees the old file or the new one
        _write(cols, data, tmp, ext)


def _write(cols, data, path, ext) -> None:
    if ext == ".csv":
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(list(COLUMNS) + (["system"] if data.system else []))
            for i in range(data.n):
                row = [repr(float(cols[c][i])) for c in COLUMNS]
                w.writerow(row + ([data.system[i]] if data.system else []))
    elif ext in (".h5", ".hdf5"):
        with h5py.File(path, "w") as fh:
            for c in COLUMNS:
                fh[c] = cols[c]
            if data.system:
                fh["system"] = np.array(data.system, dtype=h5py.string_dtype())
