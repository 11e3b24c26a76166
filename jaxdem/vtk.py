"""Binary XML VTK output for ParaView: particles and bonds as ``.vtu`` files, a ``.pvd`` time series.

Written with pyevtk (unstructured grids, raw appended binary data, UInt64 block headers,
native byte order), so a frame of 100,000 particles takes a fraction of a second and about
a third of the bytes of the legacy ASCII files.

``prefix_particles.vtu``: one vertex cell per particle; point data ``radius`` (m),
``velocity`` (m/s), ``angular_velocity`` (rad/s) and any extra per-particle ``fields``
((N,) or (N, 3) arrays).

``prefix_bonds.vtu``: the same points, one line cell per bond (particles i, j); cell data
``intact`` (1 intact, 0 broken, in between damaged), ``break_mode`` (0 none, 1 tensile,
2 shear), ``normal_force`` (N, compression positive) and ``shear_force`` (N) where the
bonds' history has them. A state without bonds gives a file with no cells.

``Series`` appends one frame per call to a ``.pvd`` collection (each frame's two files in
a folder beside it) and rewrites the ``.pvd`` atomically after each frame, so ParaView can
open it at any moment of a run, and a crash leaves every frame written before it listed.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np
from pyevtk.hl import unstructuredGridToVTK
from pyevtk.vtk import VtkLine, VtkVertex

__all__ = ["write_particles", "write_bonds", "write_frame", "Series"]


def _float(a) -> np.ndarray:
    a = np.asarray(a)
    return np.ascontiguousarray(a if a.dtype in (np.float32, np.float64) else a.astype(np.float64))


def _columns(a) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    a = _float(a)
    return tuple(np.ascontiguousarray(a[:, k]) for k in range(3))


def _field(name: str, a, n: int):
    """An (n,) array or an (n, 3) array as pyevtk's tuple of three columns."""
    a = np.asarray(a)
    if a.dtype == np.bool_:
        a = a.astype(np.uint8)
    elif not np.issubdtype(a.dtype, np.floating) and not np.issubdtype(a.dtype, np.integer):
        raise ValueError(f"field {name!r}: dtype {a.dtype} is neither a number nor a bool")
    if a.shape == (n,):
        return np.ascontiguousarray(a)
    if a.shape == (n, 3):
        return tuple(np.ascontiguousarray(a[:, k]) for k in range(3))
    raise ValueError(f"field {name!r} must have shape ({n},) or ({n}, 3), got {a.shape}")


def _write_atomic(path: Path, write) -> Path:
    """write(stem) writes ``stem + '.vtu'``; done under a temporary name then renamed onto ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", dir=path.parent)
    os.close(fd)
    os.unlink(tmp)
    try:
        write(tmp)
        os.replace(tmp + ".vtu", path)
    finally:
        if os.path.exists(tmp + ".vtu"):
            os.unlink(tmp + ".vtu")
    return path


def _vtu_path(path) -> Path:
    path = Path(path)
    return path if path.suffix == ".vtu" else path.with_name(path.name + ".vtu")


def write_particles(path, state, fields: dict | None = None) -> Path:
    """The particles of ``state`` as vertices with radius, velocity, angular velocity and ``fields``.

    path: the file (``.vtu`` appended if missing). Returns its Path.
    """
    p = state.particles
    x, y, z = _columns(p.pos)
    n = x.size
    data = {"radius": _float(p.radius), "velocity": _columns(p.vel), "angular_velocity": _columns(p.omega)}
    for k, v in (fields or {}).items():
        if k in data:
            raise ValueError(f"field {k!r} would replace the particles' own {k!r}")
        data[k] = _field(k, v, n)
    conn = np.arange(n, dtype=np.int32)
    offsets = np.arange(1, n + 1, dtype=np.int32)
    types = np.full(n, VtkVertex.tid, dtype=np.uint8)
    return _write_atomic(_vtu_path(path), lambda stem: unstructuredGridToVTK(
        stem, x, y, z, conn, offsets, types, pointData=data))


def write_bonds(path, state) -> Path:
    """The bonds of ``state`` as lines between the particle centres, with their history's
    ``intact``, ``break_mode``, ``normal_force`` and ``shear_force`` as cell data."""
    x, y, z = _columns(state.particles.pos)
    b = getattr(state, "bonds", None)
    if b is None:
        bi = bj = np.zeros(0, np.int32)
        hist = None
    else:
        bi, bj = np.asarray(b.i, np.int32), np.asarray(b.j, np.int32)
        hist = b.history
    nb = bi.size
    conn = np.ascontiguousarray(np.stack([bi, bj], axis=1).reshape(-1))
    offsets = np.arange(2, 2 * nb + 1, 2, dtype=np.int32)
    types = np.full(nb, VtkLine.tid, dtype=np.uint8)
    cells = {}
    if hist is None:
        cells["intact"] = np.zeros(0, np.float64)
        cells["break_mode"] = np.zeros(0, np.int32)
    else:
        cells["intact"] = _float(hist.intact)
        cells["break_mode"] = np.asarray(hist.break_mode, np.int32)
        for k in ("normal_force", "shear_force"):
            v = getattr(hist, k, None)
            if v is not None:
                cells[k] = _field(k, _float(v), nb)

    def write(stem):
        unstructuredGridToVTK(stem, x, y, z, conn, offsets, types, cellData=cells)
        if nb == 0:
            _zero_cells_fix(stem + ".vtu")

    return _write_atomic(_vtu_path(path), write)


_POLYDATA_COUNTS = b'NumberOfVerts="0" NumberOfLines="0" NumberOfStrips="0" NumberOfPolys="0"'


def _zero_cells_fix(path: str) -> None:
    """pyevtk 1.7 takes ``ncells=0`` for "not given" and writes a PolyData piece header
    (NumberOfVerts/Lines/...) instead of ``NumberOfCells="0"``; put the unstructured-grid
    attribute back. Only the XML header changes: appended offsets count from the data block."""
    with open(path, "rb") as f:
        raw = f.read()
    head, sep, rest = raw.partition(b"<AppendedData")
    if _POLYDATA_COUNTS in head:
        with open(path, "wb") as f:
            f.write(head.replace(_POLYDATA_COUNTS, b'NumberOfCells="0"', 1) + sep + rest)


def write_frame(prefix, state, fields: dict | None = None) -> tuple[Path, Path]:
    """``prefix_particles.vtu`` and ``prefix_bonds.vtu`` (the binary successor of ``io.write_vtk``)."""
    return (write_particles(f"{prefix}_particles.vtu", state, fields),
            write_bonds(f"{prefix}_bonds.vtu", state))


class Series:
    """A ParaView time series: ``Series(path).write(state, time)`` once per frame.

    path: the ``.pvd`` file; frame k's files are ``<stem>/frame_<k>_particles.vtu`` and
    ``..._bonds.vtu`` beside it (listed as parts ``particles`` and ``bonds``, paths relative
    to the ``.pvd``). The ``.pvd`` is rewritten through a temporary file and an atomic
    rename after every frame. Times must increase. A new Series on an existing path starts
    a new series (the old ``.pvd`` is replaced at the first frame).
    """

    def __init__(self, path):
        path = Path(path)
        self.path = path if path.suffix == ".pvd" else path.with_name(path.name + ".pvd")
        self.folder = self.path.with_suffix("")
        self.frames: list[tuple[float, Path, Path]] = []

    def write(self, state, time: float, fields: dict | None = None) -> tuple[Path, Path]:
        time = float(time)
        if not np.isfinite(time):
            raise ValueError(f"Series.write: time {time!r} is not finite")
        if self.frames and not time > self.frames[-1][0]:
            raise ValueError(f"Series.write: time {time!r} must be later than the last frame's {self.frames[-1][0]!r}")
        fp, fb = write_frame(self.folder / f"frame_{len(self.frames):06d}", state, fields)
        self.frames.append((time, fp, fb))
        self._write_pvd()
        return fp, fb

    def _write_pvd(self) -> None:
        base = self.path.parent
        rows = []
        for t, fp, fb in self.frames:
            for part, (name, f) in enumerate((("particles", fp), ("bonds", fb))):
                rel = os.path.relpath(f, base).replace(os.sep, "/")
                rows.append(f'    <DataSet timestep="{t!r}" group="" part="{part}" name="{name}" file={quoteattr(rel)}/>\n')
        text = ('<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1">\n  <Collection>\n'
                + "".join(rows) + "  </Collection>\n</VTKFile>\n")
        base.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", dir=base)
        try:
            with os.fdopen(fd, "w") as f:
                f.write(text)
            os.replace(tmp, self.path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise
