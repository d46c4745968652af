"""Errors a user can act on.

Every message says what was wrong, where (file, line, column, field or key) and what to do.
The CLI prints :class:`PalpateError` messages without a traceback and exits with status 2.
"""

from __future__ import annotations


class PalpateError(Exception):
    """Base class of errors shown to the user as a sentence (no traceback)."""


class InputError(PalpateError, ValueError):
    """Bad user input: a file, a row, an option or a scenario key.

    Build the message with :func:`input_error` so that the location is always named.
    """


class UnreachableError(PalpateError, ValueError):
    """A target the arm cannot reach (names the target, the reason and the joint)."""


class SafetyStop(PalpateError, RuntimeError):
    """Motion stopped by a safety limit or a fault (names the limit or the device)."""


def input_error(what: str, *, where: str, fix: str) -> InputError:
    """Return an :class:`InputError` reading "WHERE: WHAT; FIX".

    Example: ``input_error("nz is 'abc', not a number", where="contacts.csv line 7",
    fix="write the normal's z component in metres")``.
    """
    return InputError(f"{where}: {what}; {fix}")


class StopSignal(KeyboardInterrupt):
    """SIGTERM or SIGHUP, raised in the main thread by the handler ``palpate.cli`` installs, so
    a stop request unwinds exactly like Ctrl-C: the arm stopped as ``hardware.on_fault`` says,
    the recorded data and status written, locks and temporary directories released. The
    process then exits with ``128 + signum`` (143, 129) and a sentence."""

    def __init__(self, signum: int):
        import signal

        self.signum = int(signum)
        self.name = signal.Signals(self.signum).name
        super().__init__(self.name)

    @property
    def exit_status(self) -> int:
        return 128 + self.signum


def _shown(value) -> str:
    """A value as the user gave it: text as typed, a number as Python writes it (2.0, 1e+308)."""
    if isinstance(value, str):
        return value.strip() or repr(value)
    return repr(value)


def require_finite(value, *, field: str, where: str, unit: str = "", fix: str = "") -> float:
    """``value`` as a float, or an :class:`InputError` naming ``field``, the value and the fix
    when it is not a number or not finite (NaN, inf: no physical quantity)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = None
    if v is None or v != v or v in (float("inf"), float("-inf")):
        raise input_error(f"{field} is {_shown(value)}, not a finite number", where=where,
                          fix=fix or f"give {field} as a finite number"
                                     + (f" in {unit}" if unit else ""))
    return v


def require_in_range(value, lo: float | None, hi: float | None, *, field: str, where: str,
                     unit: str = "", why: str = "", fix: str = "") -> float:
    """``value`` as a finite float within [lo, hi] (None: unbounded on that side), or an
    :class:`InputError` naming ``field``, the value, the bounds and ``why`` they are the bounds
    (a sentence such as "the arm reaches 0.38 m"), and the fix."""
    u = f" {unit}" if unit else ""
    if lo is not None and hi is not None:
        span = f"from {lo:g} to {hi:g}{u}"
    elif lo is not None:
        span = f"of at least {lo:g}{u}"
    elif hi is not None:
        span = f"of at most {hi:g}{u}"
    else:
        span = f"(any finite number{u})"
    v = require_finite(value, field=field, where=where, unit=unit,
                       fix=fix or f"give {field} a finite value {span}")
    side = (f"below {lo:g}{u}" if lo is not None and v < lo else
            f"above {hi:g}{u}" if hi is not None and v > hi else "")
    if side:
        raise input_error(f"{field} is {_shown(value)}{u}, {side}" + (f" ({why})" if why else ""),
                          where=where, fix=fix or f"give {field} a value {span}")
    return v
