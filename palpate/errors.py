"""Errors a user can act on.

Every message says what was wrong, where (file, line, column, field or key) and what to do.
The CLI prints :class:`PalpateError` messages without a traceback and exits with status 2.
"""

from __future__ import annotations

import signal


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
        self.signum = int(signum)
        self.name = signal.Signals(self.signum).name
        super().__init__(self.name)

    @property
    def exit_status(self) -> int:
        return 128 + self.signum
