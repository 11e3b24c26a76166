"""HDF5 and VTK output. Every file is readable with plain h5py / ParaView.

HDF5 layout of a sample file (``save_sample``; attribute ``format = "jaxdem-sample"``):

    /particles/pos      (N, 3) float64 m
    /particles/radius   (N,)   float64 m
    /box/lo, /box/hi    (3,)   float64 m     wall positions after genesis
    /bonds/i, /bonds/j  (B,)   int32         bonded pairs, i < j
    /bonds/score        (B,)   float64       standard-normal bond strength scores
    attrs: format, version, seed, report (JSON text)

A state (``save_state``) is written as nested groups mirroring the SimState pytree
(``/state/particles/pos`` ...), a history (``append_history``) as one dataset per Record
field under ``/history`` (leading axis = records), grown in place at each call so an
interrupted run leaves a valid partial file; ``load_history`` reads it back.
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import h5py
import numpy as np

from jaxdem import __version__
from jaxdem.provenance import atomic_path
from jaxdem.sample import Sample

SAMPLE_FORMAT = "jaxdem-sample"


def save_sample(path, sample: Sample) -> Path:
    path = Path(path)
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:  # a crash never leaves a half-written sample
        f.attrs["format"] = SAMPLE_FORMAT
        f.attrs["version"] = __version__
        f.attrs["seed"] = int(sample.seed)
        f.attrs["report"] = json.dumps(sample.report)
        f["particles/pos"] = np.asarray(sample.pos, np.float64)
        f["particles/radius"] = np.asarray(sample.radius, np.float64)
        f["box/lo"] = np.asarray(sample.box_lo, np.float64)
        f["box/hi"] = np.asarray(sample.box_hi, np.float64)
        f["bonds/i"] = np.asarray(sample.bond_i, np.int32)
        f["bonds/j"] = np.asarray(sample.bond_j, np.int32)
        f["bonds/score"] = np.asarray(sample.bond_score, np.float64)
        f["bonds/score_cohesion"] = np.asarray(sample.bond_score_cohesion, np.float64)
    return path


def load_sample(path) -> Sample:
    """Load and validate a sample file; errors name the file and what is wrong."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: sample file not found")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise ValueError(f"{path}: not an HDF5 file ({e})") from None
    with f:
        if f.attrs.get("format") != SAMPLE_FORMAT:
            raise ValueError(f"{path}: not a jaxdem sample (attribute format={f.attrs.get('format')!r})")
        try:
            pos = f["particles/pos"][()]
            radius = f["particles/radius"][()]
            s = Sample(
                pos=pos, radius=radius, box_lo=f["box/lo"][()], box_hi=f["box/hi"][()],
                bond_i=f["bonds/i"][()], bond_j=f["bonds/j"][()], bond_score=f["bonds/score"][()],
                seed=int(f.attrs["seed"]), report=json.loads(f.attrs["report"]),
                # Files written before the independent cohesion scores: the seed's (Sample).
                bond_score_cohesion=f["bonds/score_cohesion"][()] if "bonds/score_cohesion" in f else None,
            )
        except KeyError as e:
            raise ValueError(f"{path}: missing dataset or attribute {e}") from None
    n = s.pos.shape[0]
    if s.pos.ndim != 2 or s.pos.shape[1] != 3 or s.radius.shape != (n,):
        raise ValueError(f"{path}: particles/pos must be (N, 3) and particles/radius (N,), got {s.pos.shape}, {s.radius.shape}")
    if not (np.all(np.isfinite(s.pos)) and np.all(s.radius > 0)):
        raise ValueError(f"{path}: particle positions must be finite and radii positive")
    b = s.bond_i.shape
    if s.bond_j.shape != b or s.bond_score.shape != b or (b[0] and (s.bond_i.min() < 0 or s.bond_j.max() >= n)):
        raise ValueError(f"{path}: bonds/i, bonds/j, bonds/score must have equal length and index particles 0..{n - 1}")
    return s


def _write_tree(g: h5py.Group, obj) -> None:
    for fld in dataclasses.fields(obj):
        v = getattr(obj, fld.name)
        if v is None:  # an optional part the run does not have (no joints, no grips)
            continue
        if dataclasses.is_dataclass(v):
            _write_tree(g.create_group(fld.name), v)
        elif fld.metadata.get("static", False):
            g.attrs[fld.name] = json.dumps(v if isinstance(v, (int, float, str, list, tuple)) else repr(v))
        else:
            g[fld.name] = np.asarray(v)


def save_state(path, state, group: str = "state") -> Path:
    """Write a SimState (or any pytree dataclass) as nested HDF5 groups."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "a") as f:
        if group in f:
            del f[group]
        _write_tree(f.create_group(group), state)
    return path


def append_history(path, history, group: str = "history") -> Path:
    """Append the rows of a History to resizable datasets (creating them on first call)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "a") as f:
        g = f.require_group(group)
        for k, v in history.data.items():
            v = np.asarray(v)
            if k not in g:
                g.create_dataset(k, data=v, maxshape=(None,) + v.shape[1:], chunks=True)
            else:
                d = g[k]
                old = d.shape[0]
                d.resize(old + v.shape[0], axis=0)
                d[old:] = v
        f.flush()
    return path


def load_history(path, group: str = "history") -> dict[str, np.ndarray]:
    with h5py.File(path, "r") as f:
        return {k: f[group][k][()] for k in f[group]}
