"""Stop signals from the first instruction to the last (base layer: the standard library; it
imports palpate.errors and palpate.fileio only when a signal comes).

A SIGINT, SIGTERM or SIGHUP that arrives while a module is being imported (pydrake's takes up
to 1.2 s and turns an exception raised in it into an ImportError, an exit 70) is held until the
main thread has left every import (a watcher thread looks every 10 ms, then delivers the signal
again) and raised there; before main() runs (this module's own imports)
it is held and main() stops at once. Installed when this module is imported (palpate.cli's
first import) by the palpate command itself (the console script or ``python -m palpate``); a
library user importing palpate.cli gets it only from palpate.cli.main().
"""

from __future__ import annotations

import signal as _signal
import sys as _sys
import threading as _threading
import time

_STOP = {"pending": None, "raised": False, "active": False, "installed": {}}
_STOP_SIGNALS = tuple(s for s in (getattr(_signal, n, None) for n in ("SIGINT", "SIGTERM",
                                                                        "SIGHUP")) if s)


def _in_import(frame) -> bool:
    """True when ``frame`` (the interrupted one) or a caller is in the import machinery."""
    while frame is not None:
        if frame.f_code.co_filename.startswith("<frozen importlib"):
            return True
        frame = frame.f_back
    return False


def _stop_exception(signum: int) -> BaseException:
    # Command boundary: palpate.cli's first import, its handlers installed before any other.
    from palpate.errors import StopSignal

    return KeyboardInterrupt() if signum == _signal.SIGINT else StopSignal(signum)


def _raise_pending() -> None:
    """Raise a stop held back (the start-up) now that it can unwind cleanly."""
    signum = _STOP["pending"]
    if signum is not None and _STOP["active"]:
        _STOP["pending"] = None
        raise _stop_exception(signum)


def _watch(signum: int) -> None:
    """(A thread.) Deliver ``signum`` to the main thread again once it has left every import:
    the handler then raises it at a point where it unwinds like any stop."""
    main = _threading.main_thread()
    while main.is_alive() and _STOP["active"] and _STOP["pending"] == signum:
        frame = _sys._current_frames().get(main.ident)
        if frame is None:
            return
        if not _in_import(frame):
            _STOP["redeliver"] = True
            _signal.pthread_kill(main.ident, signum)
            return
        time.sleep(0.01)


def _stop_handler(signum, frame):
    redelivered = _STOP.pop("redeliver", False)
    if _STOP["raised"] and not redelivered:  # a second signal while the first unwinds
        return
    _STOP["raised"] = True
    if not _STOP["active"]:
        _STOP["pending"] = signum  # before main(): raised as soon as main() starts
        return
    if _in_import(frame):
        _STOP["pending"] = signum  # raised once the main thread has left the import
        _threading.Thread(target=_watch, args=(signum,), daemon=True,
                          name="palpate-stop-after-import").start()
        return
    _STOP["pending"] = None
    # Command boundary: palpate.cli's first import, its handlers installed before any other.
    from palpate.fileio import defer_stop

    if defer_stop(signum):  # a temporary being made or removed: raised once it is done
        return
    raise _stop_exception(signum)


def _install_stop_handlers() -> None:
    """Route SIGINT, SIGTERM and SIGHUP to :func:`_stop_handler` (main thread only; a signal
    its parent ignores, nohup's SIGHUP, stays ignored; idempotent).
    :func:`_restore_stop_handlers` undoes it."""
    if _threading.current_thread() is not _threading.main_thread() or _STOP["installed"]:
        return
    _STOP["installed"] = {}
    for s in _STOP_SIGNALS:
        if _signal.getsignal(s) is _signal.SIG_IGN:
            continue  # ignored by whoever started us (nohup, a background job): kept so
        _STOP["installed"][s] = _signal.signal(s, _stop_handler)


def _restore_stop_handlers() -> None:
    for s, old in _STOP["installed"].items():
        _signal.signal(s, old if old is not None else _signal.SIG_DFL)
    _STOP["installed"] = {}


def _exit_at_once(signum, frame) -> None:
    """After the command: a stop signal while the interpreter winds down (pydrake's and
    numpy's teardown) ends the process with 128 + the signal's number, its output flushed,
    instead of a kill by the signal's default action (the work is done and written)."""
    import os

    for stream in (_sys.stdout, _sys.stderr):
        try:
            stream.flush()
        except Exception:  # noqa: BLE001 - a stream closed or mid-write: nothing left to save
            pass
    os._exit(128 + signum)


def exit_on_stop_after_command() -> None:
    """Once the palpate command itself (not a library user) has returned from main(): every
    stop signal not ignored ends the process at once (:func:`_exit_at_once`)."""
    if not _STOP.get("command") or _threading.current_thread() is not _threading.main_thread():
        return
    for s in _STOP_SIGNALS:
        if _signal.getsignal(s) is not _signal.SIG_IGN:
            _signal.signal(s, _exit_at_once)


if _sys.argv and (_sys.argv[0].rsplit("/", 1)[-1] == "palpate"
                  or _sys.argv[0].endswith(("palpate/__main__.py", "palpate/cli.py"))):
    _STOP["command"] = True
    _install_stop_handlers()
