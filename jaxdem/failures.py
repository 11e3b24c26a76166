"""Run-time failures of the command lines: each class of failure is one line on stderr and
its own exit status (README, "Exit status"), never a traceback.

``cli_call(prog, fn)`` runs ``fn()`` (which returns the exit status) with SIGTERM turned
into an interrupt, and maps what it raises through ``STATUS``: the first class in the
table that the exception is an instance of gives the status and the advice appended to
its message (the option or parameter that fixes it).
"""
from __future__ import annotations

import signal
import sys

from tqdm import tqdm

from jaxdem.lab.results import NoResult, ResultLocked
from jaxdem.lab.stages import ConfinementFailure, Interrupted, NoEquilibrium
from jaxdem.run import InstabilityError
from jaxdem.timestep import TimestepError


INSTABILITY_FIX = ("the timestep is 0.8 x the critical one, so a blow-up means stresses or micro-parameters out of "
                   "range: lower the stresses (--s3, --s2, --normal, --max-stress) or check E_c_GPa, Ebar_c_GPa, "
                   "density_kg_m3 and damping in --params")
# (exception classes, exit status, advice appended to the message or "")
STATUS = (
    (ResultLocked, 7, ""),
    (ConfinementFailure, 5, "lower --s3 / --s2 below the sample's strength"),
    (NoEquilibrium, 4, "raise damping in --params (0.7: quasi-static) or lower the confinement"),
    ((InstabilityError, TimestepError), 3, INSTABILITY_FIX),
    (NoResult, 6, ""),
    ((ValueError, KeyError, OSError, UnicodeError), 2, ""),
)
INTERRUPTED = {signal.SIGINT: 130, signal.SIGTERM: 143}  # 128 + the signal, as a shell reports it


def message(e: BaseException) -> str:
    """``e``'s message on one line (a KeyError's quotes dropped)."""
    text = e.args[0] if isinstance(e, KeyError) and e.args else str(e)
    return " ".join(str(text).split()) or type(e).__name__


def status_of(e: BaseException) -> tuple[int, str] | None:
    """(exit status, one-line message) of a failure in ``STATUS``, else None (a bug)."""
    for classes, code, fix in STATUS:
        if isinstance(e, classes):
            return code, message(e) + (f" (fix: {fix})" if fix else "")
    return None


def cli_call(prog: str, fn, interrupted: str = "interrupted before anything could be saved; rerun") -> int:
    """Run ``fn()`` -> exit status; a failure in ``STATUS`` or an interrupt is one line
    (``interrupted``: what an interrupt leaves, unless it says so itself: ``Interrupted``)."""
    got = {"signal": signal.SIGINT}

    def on_term(signum, frame):
        got["signal"] = signum
        raise KeyboardInterrupt

    try:
        old = signal.signal(signal.SIGTERM, on_term)
    except ValueError:  # not the main thread: leave SIGTERM alone
        old = None
    try:
        return fn()
    except BaseException as e:
        for bar in list(getattr(tqdm, "_instances", ())):  # a progress bar left open: its line ends first
            bar.close()
        if isinstance(e, KeyboardInterrupt):
            said = message(e) if isinstance(e, Interrupted) else interrupted
            print(f"{prog}: {signal.Signals(got['signal']).name}: {said}", file=sys.stderr)
            return INTERRUPTED[got["signal"]]
        known = status_of(e) if isinstance(e, Exception) else None
        if known is None:  # a bug (or SystemExit): the traceback is wanted
            raise
        print(f"{prog}: error: {known[1]}", file=sys.stderr)
        return known[0]
    finally:
        if old is not None:
            signal.signal(signal.SIGTERM, old)
