"""Binary XML VTK output for ParaView: particles and bonds as ``.vtu`` files, a ``.pvd`` time series.

Written with pyevtk's VtkFile (unstructured grids, raw appended binary data, UInt64 block
headers, native byte order). Positions keep the state's precision (float64: exact); the
floating fields are float32 by default (``field_dtype``), enough for display and half the
bytes (speed and size against the legacy ASCII writer: docs/engine.md, Files).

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
from pyevtk.vtk import VtkFile, VtkLine, VtkUnstructuredGrid, VtkVertex

__all__ = ["write_particles", "write_bonds", "write_frame", "Series"]


def _array(name: str, a, n: int, dtype=None) -> np.ndarray:
    """An (n,) or (n, 3) C-contiguous array of a VTK type (bool as UInt8; floats as ``dtype`` if given)."""
    a = np.asarray(a)
    if a.dtype == np.bool_:
        a = a.astype(np.uint8)
    elif np.issubdtype(a.dtype, np.floating):
        a = a.astype(dtype or (a.dtype if a.dtype in (np.float32, np.float64) else np.float64), copy=False)
    elif not np.issubdtype(a.dtype, np.integer):
        raise ValueError(f"field {name!r}: dtype {a.dtype} is neither a number nor a bool")
    if a.shape not in ((n,), (n, 3)):
        raise ValueError(f"field {name!r} must have shape ({n},) or ({n}, 3), got {a.shape}")
    return np.ascontiguousarray(a)


_POLYDATA_COUNTS = b'NumberOfVerts="0" NumberOfLines="0" NumberOfStrips="0" NumberOfPolys="0"'


def _write_vtu(path: Path, points, connectivity, offsets, types, point_data=None, cell_data=None) -> Path:
    """One unstructured grid, raw appended binary, written under a temporary name and renamed onto ``path``.

    The XML header is pyevtk's (``VtkFile.addHeader``); each appended block is pyevtk's
    block-size header followed by the array's bytes in one write (pyevtk's own
    ``appendData`` packs vectors element by element in Python, 20x slower at 10^5 points).
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, stem = tempfile.mkstemp(prefix=f".{path.stem}.", dir=path.parent)
    os.close(fd)
    os.unlink(stem)
    blocks = []
    try:
        w = VtkFile(stem, VtkUnstructuredGrid)

        def header(name, a):
            ncomp = 1 if a.ndim == 1 else a.shape[1]
            w.addHeader(name, a.dtype.name, a.shape[0], ncomp)
            blocks.append((a, ncomp))

        w.openGrid()
        w.openPiece(ncells=types.size, npoints=points.shape[0])
        w.openElement("Points")
        header("points", points)
        w.closeElement("Points")
        w.openElement("Cells")
        for name, a in (("connectivity", connectivity), ("offsets", offsets), ("types", types)):
            header(name, a)
        w.closeElement("Cells")
        for kind, data in (("Point", point_data), ("Cell", cell_data)):
            if data:
                w.openData(kind, scalars=next((k for k, a in data.items() if a.ndim == 1), None),
                           vectors=next((k for k, a in data.items() if a.ndim == 2), None))
                for k, a in data.items():
                    header(k, a)
                w.closeData(kind)
        w.closePiece()
        w.closeGrid()
        for a, ncomp in blocks:
            w.appendHeader(a.dtype.name, a.shape[0], ncomp)
            w.xml.stream.write(a.tobytes())  # native byte order, as pyevtk declares in byte_order
        w.save()
        if types.size == 0:
            _zero_cells_fix(stem + ".vtu")
        os.replace(stem + ".vtu", path)
    finally:
        if os.path.exists(stem + ".vtu"):
            os.unlink(stem + ".vtu")
    return path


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


def _vtu_path(path) -> Path:
    path = Path(path)
    return path if path.suffix == ".vtu" else path.with_name(path.name + ".vtu")


def _points(state) -> np.ndarray:
    pos = np.asarray(state.particles.pos)
    if pos.ndim != 2 or pos.shape[1] != 3 or pos.shape[0] == 0:
        raise ValueError(f"particles.pos must have shape (N, 3) with N >= 1, got {pos.shape}")
    return _array("pos", pos, pos.shape[0])


def write_particles(path, state, fields: dict | None = None, field_dtype=np.float32) -> Path:
    """The particles of ``state`` as vertices with radius, velocity, angular velocity and ``fields``.

    path: the file (``.vtu`` appended if missing). Positions keep the state's precision;
    floating fields are written as ``field_dtype`` (float32: half the bytes, ample for
    display; None keeps the state's). Returns the file's Path.
    """
    p = state.particles
    pts = _points(state)
    n = pts.shape[0]
    data = {"radius": _array("radius", p.radius, n, field_dtype), "velocity": _array("velocity", p.vel, n, field_dtype),
            "angular_velocity": _array("angular_velocity", p.omega, n, field_dtype)}
    for k, v in (fields or {}).items():
        if k in data:
            raise ValueError(f"field {k!r} would replace the particles' own {k!r}")
        data[k] = _array(k, v, n, field_dtype)
    return _write_vtu(_vtu_path(path), pts, np.arange(n, dtype=np.int32), np.arange(1, n + 1, dtype=np.int32),
                      np.full(n, VtkVertex.tid, dtype=np.uint8), point_data=data)


def write_bonds(path, state, field_dtype=np.float32) -> Path:
    """The bonds of ``state`` as lines between the particle centres, with their history's
    ``intact``, ``break_mode``, ``normal_force`` and ``shear_force`` as cell data
    (floating ones as ``field_dtype``, see ``write_particles``)."""
    pts = _points(state)
    b = getattr(state, "bonds", None)
    hist = None if b is None else b.history
    bi, bj = (np.zeros(0, np.int32),) * 2 if b is None else (np.asarray(b.i, np.int32), np.asarray(b.j, np.int32))
    nb = bi.size
    if nb and (bi.min() < 0 or max(bi.max(), bj.max()) >= pts.shape[0]):
        raise ValueError(f"bond indices must lie in 0..{pts.shape[0] - 1}")
    cells = {}
    if hist is None:
        cells["intact"] = np.zeros(0, field_dtype or np.float64)
        cells["break_mode"] = np.zeros(0, np.int8)
    else:
        cells["intact"] = _array("intact", hist.intact, nb, field_dtype)
        cells["break_mode"] = _array("break_mode", hist.break_mode, nb)
        for k in ("normal_force", "shear_force"):
            v = getattr(hist, k, None)
            if v is not None:
                cells[k] = _array(k, v, nb, field_dtype)
    conn = np.ascontiguousarray(np.stack([bi, bj], axis=1).reshape(-1))
    return _write_vtu(_vtu_path(path), pts, conn, np.arange(2, 2 * nb + 1, 2, dtype=np.int32),
                      np.full(nb, VtkLine.tid, dtype=np.uint8), cell_data=cells)


def write_frame(prefix, state, fields: dict | None = None, field_dtype=np.float32) -> tuple[Path, Path]:
    """``prefix_particles.vtu`` and ``prefix_bonds.vtu`` (the two files of one frame)."""
    return (write_particles(f"{prefix}_particles.vtu", state, fields, field_dtype),
            write_bonds(f"{prefix}_bonds.vtu", state, field_dtype))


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

    def write(self, state, time: float, fields: dict | None = None, field_dtype=np.float32) -> tuple[Path, Path]:
        time = float(time)
        if not np.isfinite(time):
            raise ValueError(f"Series.write: time {time!r} is not finite")
        if self.frames and not time > self.frames[-1][0]:
            raise ValueError(f"Series.write: time {time!r} must be later than the last frame's {self.frames[-1][0]!r}")
        fp, fb = write_frame(self.folder / f"frame_{len(self.frames):06d}", state, fields, field_dtype)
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
