"""The lab tests' result file (HDF5, readable with plain h5py), written as the test runs.

Layout (``format = "jaxdem-labtest"``): attributes ``format``, ``version``, ``complete``
(False until ``finish``), ``run_key`` and ``settings`` (JSON: everything that decides the
result, ``jaxdem.provenance.run_key``), the test's settings as JSON attributes and, at
the end, ``summary`` (JSON); rows under ``stages/<stage>/<column>`` (leading axis = rows).
Rows are buffered and appended in chunks (the file is opened once per chunk, not per
row); the stage runner flushes at the end of every stage, also when a stage is stopped
by an error or an interrupt, so a stopped test leaves a valid file with its rows and
``complete = False``.

Safety: a run holds an exclusive lock (``fcntl.flock`` on ``.<name>.lock``) from start to
finish, and a second run into the same file is refused (``ResultLocked``). Rows go to
``<name>.partial.h5``, opened with HDF5 file locking off so that a reader holding it open
never stops the run; ``finish`` renames it over ``<name>.h5`` (atomic): a final file is
always complete. A checkpoint (``<name>.checkpoint.pkl``: the engine state and the stage
runner's position, ``save_checkpoint``) lets the same command resume a killed run.
"""
from __future__ import annotations

import fcntl
import json
import os
import pickle
import time
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import jax
import numpy as np

from jaxdem import __version__
from jaxdem.lab.stages import StageResult
from jaxdem.provenance import atomic_path, dumps

FORMAT = "jaxdem-labtest"
# Seconds between checkpoints of a running test (a killed run loses at most this);
# JAXDEM_CHECKPOINT_S sets another.
CHECKPOINT_S = float(os.environ.get("JAXDEM_CHECKPOINT_S", "30"))


class ResultLocked(RuntimeError):
    """Another run is writing the same result file."""


class NoResult(RuntimeError):
    """A run that ended without a result: no peak before the step limit, no load, E undefined."""


class FileLock:
    """An exclusive, non-blocking ``flock`` on ``path`` (created), held until ``release``;
    the kernel drops it when the process dies, however it dies."""

    def __init__(self, path: Path, what: str):
        self.path = Path(path)
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                holder = self.path.read_text().strip() or "?"
                raise ResultLocked(f"{what} is being written by another run (pid {holder}, lock {self.path}); "
                                   f"wait for it to end, or give another --out") from None
            try:  # the lock file may have been removed by the run that just finished: lock the new one
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        self.fd = fd

    def release(self) -> None:
        if self.fd is not None:
            try:
                os.unlink(self.path)  # still held: a run starting now locks a new file
            except FileNotFoundError:
                pass
            os.close(self.fd)
            self.fd = None


@dataclass
class LabResult:
    """A finished (or stopped) compression or Brazilian test: stage histories and the
    summary (user units)."""

    test: str
    summary: dict
    stages: list[StageResult] = field(default_factory=list)
    path: Path | None = None
    state: object = None  # the final SimState (bond break steps and positions: crack maps)
    settings: dict | None = None  # what decides the result (its run key names the file)


@dataclass
class JointTestResult:
    """A finished (or stopped) joint test: summary (user units), rows per stage (SI), file."""

    test: str
    summary: dict
    rows: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    path: Path | None = None


def _open(path, mode):
    return h5py.File(path, mode, locking=False)  # a reader's lock never stops the writer


class ResultFile:
    """HDF5 result file of one lab test; ``row``/``rows`` buffer, ``flush`` writes.

    ``key``/``settings``: the run key and what it hashes (attributes). With a checkpoint
    of the same key beside the file (and ``resume``), ``resume_point`` is its content and
    the partial file is rewritten from its rows; else the run starts afresh.
    ``checkpoint_s``: seconds between checkpoints (0: every chunk; None: none)."""

    def __init__(self, path: Path, attrs: dict, flush_rows: int = 50, flush_s: float = 10.0, key: str = "",
                 settings: dict | None = None, resume: bool = True, checkpoint_s: float | None = CHECKPOINT_S):
        self.path = Path(path)
        self.partial = self.path.with_name(self.path.stem + ".partial.h5")
        self.checkpoint_path = self.path.with_name(self.path.stem + ".checkpoint.pkl")
        self.flush_rows, self.flush_s = int(flush_rows), float(flush_s)
        self.key, self.checkpoint_s = key, checkpoint_s
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.lock = FileLock(self.path.with_name(f".{self.path.name}.lock"), str(self.path))
        self.resume_point = self._load_checkpoint() if resume and checkpoint_s is not None else None
        attrs = {**attrs, **({"settings": settings} if settings is not None else {})}
        with _open(self.partial, "w") as f:
            f.attrs["format"] = FORMAT
            f.attrs["version"] = __version__
            f.attrs["complete"] = False
            f.attrs["run_key"] = key
            for k, v in attrs.items():
                f.attrs[k] = dumps(v)
        self._buffer: dict[str, list[dict]] = {}
        self._pending = 0
        self._written = False  # any rows in the partial file (a run refused before its first row leaves none)
        self._last = self._saved = time.perf_counter()
        if self.resume_point is not None:  # the rows up to the checkpoint, as they were
            for stage, rows in self.resume_point["file_rows"].items():
                if rows and len(next(iter(rows.values()))):
                    self.rows(stage, rows)
            self.flush()

    def _load_checkpoint(self):
        try:
            with open(self.checkpoint_path, "rb") as f:
                point = pickle.load(f)
        except FileNotFoundError:
            return None
        except Exception:  # noqa: BLE001  (a checkpoint cut short by a kill: start afresh)
            return None
        return point if point.get("run_key") == self.key else None

    def checkpoint_due(self) -> bool:
        return self.checkpoint_s is not None and time.perf_counter() - self._saved >= self.checkpoint_s

    def save_checkpoint(self, point: dict) -> None:
        """Flush, then write ``point`` (the stage runner's position; its ``state`` leaves are
        copied to the host) atomically: the file's rows and the checkpoint agree."""
        self.flush()
        point = {**point, "run_key": self.key, "state": jax.tree_util.tree_map(np.asarray, point["state"])}
        with atomic_path(self.checkpoint_path) as tmp:
            with open(tmp, "wb") as f:
                pickle.dump(point, f, protocol=pickle.HIGHEST_PROTOCOL)
        self._saved = time.perf_counter()

    def row(self, stage: str, row: dict) -> None:
        """Buffer one row (column -> scalar or array); written at the next flush."""
        self.rows(stage, {k: np.asarray([v]) for k, v in row.items()})

    def rows(self, stage: str, rows: dict) -> None:
        """Buffer a block of rows (column -> array with the rows on the leading axis)."""
        self._buffer.setdefault(stage, []).append(rows)
        self._pending += 1
        if self._pending >= self.flush_rows or time.perf_counter() - self._last >= self.flush_s:
            self.flush()

    def flush(self) -> None:
        """Append the buffered rows to the file (one opening for all of them)."""
        self._last = time.perf_counter()
        if not self._buffer:
            return
        with _open(self.partial, "a") as f:
            for stage, blocks in self._buffer.items():
                g = f.require_group(f"stages/{stage}")
                for k in blocks[0]:
                    v = np.concatenate([np.asarray(b[k]) for b in blocks])
                    v = np.asarray(v, dtype=np.float64 if v.dtype.kind == "f" else np.int64)
                    if k not in g:
                        g.create_dataset(k, data=v, maxshape=(None,) + v.shape[1:], chunks=True)
                    else:
                        d = g[k]
                        d.resize(d.shape[0] + v.shape[0], axis=0)
                        d[-v.shape[0]:] = v
        self._buffer, self._pending, self._written = {}, 0, True

    def finish(self, summary: dict) -> None:
        """Write the remaining rows, the summary and ``complete = True``; rename the file
        into place, drop the checkpoint and the lock."""
        self.flush()
        with _open(self.partial, "a") as f:
            f.attrs["summary"] = dumps(summary)
            f.attrs["complete"] = True
        os.replace(self.partial, self.path)
        self.checkpoint_path.unlink(missing_ok=True)
        self.close()

    def close(self) -> None:
        """Release the lock; the partial file and checkpoint stay for a resume, unless the
        run stopped before its first row (then nothing is left)."""
        if self.lock.fd is not None and not self._written and not self.checkpoint_path.exists():
            self.partial.unlink(missing_ok=True)
        self.lock.release()

    def __del__(self):
        lock = getattr(self, "lock", None)
        if lock is not None:
            lock.release()


def complete_summary(path) -> dict | None:
    """The summary of a complete result file; None if the file is missing, unreadable or
    was not finished (an interrupted run)."""
    try:
        with h5py.File(path, "r") as f:
            if not f.attrs.get("complete", False):
                return None
            return json.loads(f.attrs["summary"])
    except (OSError, KeyError, ValueError, TypeError):
        return None
