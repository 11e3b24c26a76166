"""The lab tests' result file (HDF5, readable with plain h5py), written as the test runs.

Layout (``format = "jaxdem-labtest"``): attributes ``format``, ``version``, ``complete``
(False until ``finish``), the test's settings as JSON attributes and, at the end,
``summary`` (JSON); rows under ``stages/<stage>/<column>`` (leading axis = rows).
Rows are buffered and appended in chunks (the file is opened once per chunk, not per
row); the stage runner flushes at the end of every stage, also when a stage is stopped
by an error or an interrupt, so a stopped test leaves a valid file with its rows and
``complete = False``.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from jaxdem import __version__
from jaxdem.lab.stages import StageResult

FORMAT = "jaxdem-labtest"


@dataclass
class LabResult:
    """A finished (or stopped) compression or Brazilian test: stage histories and the
    summary (user units)."""

    test: str
    summary: dict
    stages: list[StageResult] = field(default_factory=list)
    path: Path | None = None
    state: object = None  # the final SimState (bond break steps and positions: crack maps)


@dataclass
class JointTestResult:
    """A finished (or stopped) joint test: summary (user units), rows per stage (SI), file."""

    test: str
    summary: dict
    rows: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    path: Path | None = None


class ResultFile:
    """HDF5 result file of one lab test; ``row``/``rows`` buffer, ``flush`` writes."""

    def __init__(self, path: Path, attrs: dict, flush_rows: int = 50, flush_s: float = 10.0):
        self.path = Path(path)
        self.flush_rows, self.flush_s = int(flush_rows), float(flush_s)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with h5py.File(self.path, "w") as f:
            f.attrs["format"] = FORMAT
            f.attrs["version"] = __version__
            f.attrs["complete"] = False
            for k, v in attrs.items():
                f.attrs[k] = json.dumps(v)
        self._buffer: dict[str, list[dict]] = {}
        self._pending = 0
        self._last = time.perf_counter()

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
        with h5py.File(self.path, "a") as f:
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
        self._buffer, self._pending = {}, 0

    def finish(self, summary: dict) -> None:
        """Write the remaining rows, the summary and ``complete = True``."""
        self.flush()
        with h5py.File(self.path, "a") as f:
            f.attrs["summary"] = json.dumps(summary)
            f.attrs["complete"] = True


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
