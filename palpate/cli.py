"""The ``palpate`` command line: one subcommand per module of :mod:`palpate.commands`.

Each module in ``palpate/commands/`` defines ``register(subparsers)``, which adds its parser and
sets ``func`` (a callable taking the parsed ``argparse.Namespace`` and returning an exit code).
Modules are discovered, so adding a subcommand is adding a file.
"""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import re
import sys
import warnings

from palpate import __version__
from palpate.errors import PalpateError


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


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(join_negative_values(sys.argv[1:] if argv is None else list(argv)))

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
        except KeyboardInterrupt:
            print(f"palpate {args.command}: interrupted", file=sys.stderr)
            return 130
        except MemoryError:
            print(f"palpate {args.command}: error: out of memory; the input is larger than this "
                  "machine can take: give a smaller one", file=sys.stderr)
            return 2
        except Exception as error:  # a bug: say so in one sentence (the traceback on request)
            if os.environ.get("PALPATE_TRACEBACK"):
                raise
            print(f"palpate {args.command}: internal error (a bug, please report it with the "
                  f"command line): {type(error).__name__}: {error}; set PALPATE_TRACEBACK=1 to "
                  "see where", file=sys.stderr)
            return EXIT_BUG


if __name__ == "__main__":
    sys.exit(main())
