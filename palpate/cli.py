"""The ``palpate`` command line: one subcommand per module of :mod:`palpate.commands`.

Each module in ``palpate/commands/`` defines ``register(subparsers)``, which adds its parser and
sets ``func`` (a callable taking the parsed ``argparse.Namespace`` and returning an exit code).
Modules are discovered, so adding a subcommand is adding a file.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import pkgutil
import sys
import warnings

from palpate import __version__
from palpate.errors import PalpateError, StopSignal


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="palpate",
        description="Feel an unknown surface with an OpenMANIPULATOR-X and a soft tactile module.",
    )
    parser.add_argument("--version", action="version", version=f"palpate {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    subparsers.required = True
    import palpate.commands as commands

    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"palpate.commands.{info.name}")
        module.register(subparsers)
    return parser


#: Exit status of an unexpected exception (a bug): sysexits' EX_SOFTWARE.
EXIT_BUG = 70


@contextlib.contextmanager
def stop_signals():
    """SIGTERM and SIGHUP raise :class:`palpate.errors.StopSignal` (a KeyboardInterrupt) in the
    main thread while a command runs: every ``finally``, the arm's stop and the cleanup of
    temporary outputs run as for Ctrl-C. A second signal while the first unwinds is ignored
    (the stop path is not cut short). Only in the main thread; elsewhere a no-op."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    raised = []

    def handler(signum, frame):
        if raised:
            return
        raised.append(signum)
        raise StopSignal(signum)

    wanted = [s for s in (getattr(signal, "SIGTERM", None), getattr(signal, "SIGHUP", None))
              if s is not None]
    before = {s: signal.signal(s, handler) for s in wanted}
    try:
        yield
    finally:
        for s, old in before.items():
            signal.signal(s, old)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    with stop_signals():
        return _run(args)


def _run(args) -> int:
    def show(message, category, filename, lineno, file=None, line=None):
        # A warning about the user's input is a sentence too, not a source line.
        print(f"palpate {args.command}: warning: {message}", file=sys.stderr)

    with warnings.catch_warnings():
        warnings.showwarning = show
        try:
            return int(args.func(args) or 0)
        except PalpateError as error:
            print(f"palpate {args.command}: error: {error}", file=sys.stderr)
            return 2
        except StopSignal as stop:
            print(f"palpate {args.command}: stopped by {stop.name}"
                  + (f"; {stop.done}" if getattr(stop, "done", None) else "; nothing was left "
                     "half-written"), file=sys.stderr)
            return stop.exit_status
        except KeyboardInterrupt:
            print(f"palpate {args.command}: interrupted", file=sys.stderr)
            return 130
        except MemoryError:
            print(f"palpate {args.command}: error: out of memory; the input is larger than this "
                  "machine can take: give a smaller one", file=sys.stderr)
            return 2
        except Exception as error:  # a bug: say so in one sentence (the traceback on request)
            from palpate.fileio import output_error

            import errno

            sentence = (isinstance(error, OSError) and error.errno in (
                errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS) and output_error(
                error, getattr(error, "filename", None) or "an output"))
            if sentence:  # a full disk or an unwritable place met where no writer caught it
                print(f"palpate {args.command}: error: {sentence}", file=sys.stderr)
                return 2
            if os.environ.get("PALPATE_TRACEBACK"):
                raise
            print(f"palpate {args.command}: internal error (a bug, please report it with the "
                  f"command line): {type(error).__name__}: {error}; set PALPATE_TRACEBACK=1 to "
                  "see where", file=sys.stderr)
            return EXIT_BUG


if __name__ == "__main__":
    sys.exit(main())
