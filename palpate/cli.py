"""The ``palpate`` command line: one subcommand per module of :mod:`palpate.commands`.

Each module in ``palpate/commands/`` defines ``register(subparsers)``, which adds its parser and
sets ``func`` (a callable taking the parsed ``argparse.Namespace`` and returning an exit code).
Modules are discovered, so adding a subcommand is adding a file.

Start-up is lazy: :func:`main` imports only the module of the subcommand on the command line
(``palpate fuse ...`` never imports Drake or the GP estimator), and ``palpate --help`` imports
none: it lists each command with the ``help=`` of its ``add_parser`` call, read from the
module's source (:func:`command_summaries`). A command module keeps its own top-level imports
light and imports the heavy ones (pydrake, the estimators, matplotlib) in its run function.
"""

from __future__ import annotations

# Before any other import: stop signals held while modules load (palpate.stops).
from palpate.stops import (_STOP, _install_stop_handlers, _raise_pending, _restore_stop_handlers,
                           exit_on_stop_after_command)

import argparse
import contextlib
import importlib
import os
import pkgutil
import re
import sys
import warnings

from palpate import __version__
from palpate.errors import PalpateError


def command_names() -> list[str]:
    """The subcommands: the public modules of :mod:`palpate.commands`, sorted."""
    import palpate.commands as commands

    return sorted(info.name for info in pkgutil.iter_modules(commands.__path__)
                  if not info.name.startswith("_"))


def command_summaries() -> dict[str, str]:
    """name -> one-line help of every subcommand, without importing the command modules: the
    literal ``help=`` of the first ``add_parser`` call in the module's source (else the first
    line of its docstring)."""
    import ast

    import palpate.commands as commands

    out = {}
    for name in command_names():
        path = os.path.join(commands.__path__[0], f"{name}.py")
        with open(path, encoding="utf-8") as file:
            tree = ast.parse(file.read(), filename=path)
        summary = None
        for node in ast.walk(tree):
            if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                    and node.func.attr == "add_parser"):
                summary = next((k.value.value for k in node.keywords
                                if k.arg == "help" and isinstance(k.value, ast.Constant)), None)
                break
        out[name] = summary or (ast.get_docstring(tree) or "").strip().splitlines()[0]
    return out


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The parser. ``only``: register just that subcommand fully (importing its module) and
    list the others by name and help (see the module docstring); None registers every one."""
    parser = argparse.ArgumentParser(
        prog="palpate",
        description="Feel an unknown surface with an OpenMANIPULATOR-X and a soft tactile module.",
    )
    parser.add_argument("--version", action="version", version=f"palpate {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    subparsers.required = True
    names = command_names()
    summaries = command_summaries() if only is not None else {}
    for name in names:
        if only is None or name == only:
            importlib.import_module(f"palpate.commands.{name}").register(subparsers)
        else:
            subparsers.add_parser(name, help=summaries[name])
    return parser


def _command_of(argv: list[str]) -> str:
    """The subcommand named on the command line ("" when none: ``palpate --help``). The
    top-level options take no value, so it is the first word not starting with ``-``."""
    return next((word for word in argv if not word.startswith("-")), "")


#: Exit status of an unexpected exception (a bug): sysexits' EX_SOFTWARE.
EXIT_BUG = 70


_NEGATIVE_VALUE = re.compile(r"^-\.?\d[\d.eE+\-]*(,[-+]?[\d.eE+\-]*)*$")


def join_negative_values(argv: list[str]) -> list[str]:
    """``--opt -0.1,0,0`` as ``--opt=-0.1,0,0``: argparse takes a value starting with '-' for an
    option unless it is one plain negative number, so comma lists of numbers are joined to the
    long option before them (a value of a flag-like option stays as typed)."""
    out: list[str] = []
    for tok in argv:
        prev = out[-1] if out else ""
        if (_NEGATIVE_VALUE.match(tok) and prev.startswith("--") and "=" not in prev
                and len(prev) > 2):
            out[-1] = f"{prev}={tok}"
        else:
            out.append(tok)
    return out


@contextlib.contextmanager
def stop_signals():
    """SIGINT, SIGTERM and SIGHUP stop a command as an exception in the main thread (SIGINT a
    KeyboardInterrupt, SIGTERM/SIGHUP :class:`palpate.errors.StopSignal`): every ``finally``,
    the arm's stop and the cleanup of temporary outputs run as for Ctrl-C. A signal while a
    module is imported, or while palpate.fileio makes or removes a temporary, is raised as soon
    as that is done; a second signal while the first unwinds is ignored (the stop path is not cut
    short). Only in the main thread; elsewhere a no-op."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    installed_here = not _STOP["installed"]
    _install_stop_handlers()
    was_active = _STOP["active"]
    _STOP["active"] = True
    try:
        _raise_pending()  # a signal during start-up (the imports before main)
        yield
        _raise_pending()
    finally:
        _STOP["active"] = was_active
        if not was_active and _STOP.get("command"):
            exit_on_stop_after_command()  # no moment with the default action back in place
            _STOP["installed"] = {}
        elif installed_here or not was_active:
            _restore_stop_handlers()
        _STOP["raised"] = False
        _STOP["pending"] = None


def _stopped(command: str, stop: BaseException) -> int:
    from palpate.errors import StopSignal as _Stop

    if isinstance(stop, _Stop):
        print(f"palpate {command}: stopped by {stop.name}"
              + (f"; {stop.done}" if getattr(stop, "done", None) else "; nothing was left "
                 "half-written"), file=sys.stderr)
        return stop.exit_status
    print(f"palpate {command}: interrupted", file=sys.stderr)
    return 130


def main(argv: list[str] | None = None) -> int:
    command = "command"
    try:
        with stop_signals():
            argv = join_negative_values(sys.argv[1:] if argv is None else list(argv))
            command = _command_of(argv) or command
            parser = build_parser(only=command if command in command_names() else "")
            args = parser.parse_args(argv)
            return _run(args)
    except KeyboardInterrupt as stop:  # a stop before the command ran, or while it reported
        return _stopped(command, stop)
    finally:
        exit_on_stop_after_command()  # the interpreter's teardown is not cut by a signal


def command_main() -> None:
    """The palpate command (the console script and ``python -m palpate``): :func:`main`, then
    the end of the process without the interpreter's own teardown of its modules (pydrake's
    takes a moment, and Python resets the signal handlers before it, so a stop signal there was
    a kill by signal instead of an exit status). Other threads are waited for and the exit
    functions run as at a normal exit; a stop signal meanwhile ends the process at once with
    128 + its number (:func:`palpate.stops.exit_on_stop_after_command`)."""
    import atexit
    import os
    import threading

    status = main()
    exit_on_stop_after_command()
    for thread in threading.enumerate():
        if thread is not threading.main_thread() and not thread.daemon:
            thread.join()
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except Exception:  # noqa: BLE001 - a closed pipe: nothing left to write to
            pass
    os._exit(int(status or 0))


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
        except KeyboardInterrupt as stop:  # StopSignal (SIGTERM, SIGHUP) or SIGINT
            return _stopped(args.command, stop)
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
