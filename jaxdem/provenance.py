"""What decides a result, as one key; and files written so that no reader ever sees half.

``run_key(settings)``: a short hash of everything that decides a result (the test, its
stresses, joints, parameters, resolution, seed, loading rate, code version). Result
names and attributes carry it, so a run with other settings never overwrites or is
mistaken for another, and a campaign's manifest is keyed by it. Settings are hashed as
canonical JSON (sorted keys; floats by ``repr``, so 0.1 and 0.1000000001 differ; tuples
as lists; numpy scalars and arrays as Python numbers and lists; dataclasses as dicts).

``atomic_path(path)``: a context manager giving a temporary path beside ``path``; on a
clean exit the temporary file is renamed over ``path`` (``os.replace``: atomic on POSIX,
so a reader sees the old file or the new one, never a partial one), on an error it is
removed. ``write_text_atomic`` / ``write_json_atomic`` use it.

``jsonable(obj)`` / ``dumps(obj)``: strict JSON of results (non-finite floats become
null, numpy scalars Python numbers; ``allow_nan=False``), the one conversion every printed
or written result goes through (a summary names why a value is null in ``undefined``).
"""
from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np

from jaxdem import __version__

KEY_LENGTH = 12  # hex digits: 48 bits, no collision in any campaign this project runs


def canonical(obj):
    """``obj`` as plain JSON-able data (dicts with str keys, lists, str, int, float, bool,
    None). Non-finite floats become the strings "nan", "inf", "-inf" (JSON has none)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return canonical(dataclasses.asdict(obj))
    if isinstance(obj, dict):
        return {str(k): canonical(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [canonical(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return canonical(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        x = float(obj)
        return x if math.isfinite(x) else repr(x)
    if obj is None or isinstance(obj, str):
        return obj
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"run_key: cannot hash a {type(obj).__name__} ({obj!r})")


def run_key(settings: dict, version: str = __version__) -> str:
    """A ``KEY_LENGTH``-hex-digit hash of ``settings`` and the code version."""
    text = json.dumps({"settings": canonical(settings), "version": version}, sort_keys=True,
                      separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()[:KEY_LENGTH]


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path in ``path``'s folder; rename it over ``path`` on success."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def jsonable(obj):
    """``obj`` with non-finite floats replaced by None, numpy scalars and arrays by Python
    ones, tuples by lists (strict JSON)."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def dumps(obj, indent: int | None = None) -> str:
    """Strict JSON text of ``obj`` (``jsonable``, then ``allow_nan=False``)."""
    return json.dumps(jsonable(obj), indent=indent, allow_nan=False)


def write_text_atomic(path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_json_atomic(path, obj, indent: int | None = 1) -> None:
    """Strict JSON (no NaN/Infinity: ``allow_nan=False`` raises on them; ``dumps`` writes null)."""
    write_text_atomic(path, json.dumps(obj, indent=indent, allow_nan=False) + "\n")
