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


def _plain(obj, nonfinite, strict: bool):
    """``obj`` as plain JSON-able data; ``nonfinite(x)`` for a non-finite float; an object
    of another type: TypeError (``strict``) or kept as it is."""
    def rec(o):
        if dataclasses.is_dataclass(o) and not isinstance(o, type):
            return rec(dataclasses.asdict(o))
        if isinstance(o, dict):
            return {str(k): rec(v) for k, v in o.items()}
        if isinstance(o, (list, tuple)):
            return [rec(v) for v in o]
        if isinstance(o, np.ndarray):
            return rec(o.tolist())
        if isinstance(o, (bool, np.bool_)):
            return bool(o)
        if isinstance(o, (int, np.integer)):
            return int(o)
        if isinstance(o, (float, np.floating)):
            x = float(o)
            return x if math.isfinite(x) else nonfinite(x)
        if isinstance(o, Path):
            return str(o)
        if o is None or isinstance(o, str) or not strict:
            return o
        raise TypeError(f"run_key: cannot hash a {type(o).__name__} ({o!r})")
    return rec(obj)


def canonical(obj):
    """``obj`` as plain JSON-able data (dicts with str keys, lists, str, int, float, bool,
    None). Non-finite floats become the strings "nan", "inf", "-inf" (JSON has none)."""
    return _plain(obj, repr, strict=True)


def shown_path(path) -> str:
    """``path`` for a record that a fresh clone elsewhere can read: relative to the checkout
    when inside it (``jaxdem/data/params/database-4000.toml``), else absolute; a text that
    names no file ("defaults") as it is."""
    if not Path(path).exists():
        return str(path)
    p = Path(path).resolve()
    try:
        return p.relative_to(Path(__file__).resolve().parents[1]).as_posix()
    except ValueError:
        return str(p)


def environment() -> dict:
    """What computed a result besides its settings: the jax and jaxlib versions and
    ``XLA_FLAGS`` as the process has it (jaxdem's XLA CPU defaults included; another
    code generator rounds differently: the same settings give numbers different at
    round-off). Recorded, not part of the key."""
    import jax
    import jaxlib

    return {"jax": jax.__version__, "jaxlib": jaxlib.__version__, "xla_flags": os.environ.get("XLA_FLAGS", "")}


def xla_flag_values(flags: str) -> dict:
    """``XLA_FLAGS`` as {flag: value} (a bare ``--flag`` is "true"): the same flags in any
    order are the same setup."""
    out = {}
    for token in flags.split():
        name, _, value = token.lstrip("-").partition("=")
        out[name] = value if "=" in token else "true"
    return out


def environment_id(env: dict) -> str:
    """One line naming an ``environment()``: jax, jaxlib and the XLA flags, sorted."""
    flags = " ".join(f"--{k}={v}" for k, v in sorted(xla_flag_values(env.get("xla_flags", "")).items()))
    return f"jax {env.get('jax')}, jaxlib {env.get('jaxlib')}, XLA_FLAGS {flags!r}"


def same_environment(a: dict, b: dict) -> bool:
    """Whether two ``environment()`` records are the same setup (flag order aside)."""
    return environment_id(a) == environment_id(b)


def run_key(settings: dict, version: str = __version__) -> str:
    """A ``KEY_LENGTH``-hex-digit hash of ``settings`` and the code version."""
    text = json.dumps({"settings": canonical(settings), "version": version}, sort_keys=True,
                      separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()[:KEY_LENGTH]


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


FILE_MODE = 0o666 & ~_umask()  # what open() would give a new file (read once: umask is per process)


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path in ``path``'s folder; rename it over ``path`` on success."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, FILE_MODE)  # mkstemp's 0600 would hide results from others on a shared filesystem
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def jsonable(obj):
    """``obj`` with non-finite floats replaced by None, numpy scalars and arrays by Python
    ones, tuples by lists, dataclasses by dicts (strict JSON)."""
    return _plain(obj, lambda x: None, strict=False)


def dumps(obj, indent: int | None = None) -> str:
    """Strict JSON text of ``obj`` (``jsonable``, then ``allow_nan=False``)."""
    return json.dumps(jsonable(obj), indent=indent, allow_nan=False)


def write_text_atomic(path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_json_atomic(path, obj, indent: int | None = 1) -> None:
    """Strict JSON (no NaN/Infinity: ``allow_nan=False`` raises on them; ``dumps`` writes null)."""
    write_text_atomic(path, json.dumps(obj, indent=indent, allow_nan=False) + "\n")
