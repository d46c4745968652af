"""``palpate module check``: is the tactile module streaming, healthy and plausible?

Usage::

    palpate module check --sensor-port /dev/ttyACM1 [--seconds 3] [--baud 115200]
                         [--plot out/module_check.png]

What the check does and prints: :data:`CHECK_DESCRIPTION` below (``palpate module check
--help``).
"""

from __future__ import annotations

import math

from palpate.errors import input_error

# What ``palpate module check --help`` prints.
CHECK_DESCRIPTION = """\
Listens for a few seconds with the module at rest and prints the frame rate, dropped and
corrupt (CRC) frames, the ranges, the live readings in SI units (pad frame S), a PNG of the
recording, and a sentence per problem (wrong port, no frames, text from the console port, wrong
baud rate, a chip reporting failures, implausible readings). Exit status 0: all well; 2:
problems found (each printed). The library is :mod:`palpate.app.module_check`.
"""


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "module", help="bring-up of the tactile module (check its stream)",
        description="Bring-up of the tactile module.")
    sub = parser.add_subparsers(dest="module_command", metavar="SUBCOMMAND")
    sub.required = True
    check = sub.add_parser("check", help="listen to the module's stream and diagnose it",
                           description=CHECK_DESCRIPTION)
    check.add_argument("--sensor-port", required=True, metavar="PORT",
                       help="the module's data port, e.g. /dev/ttyACM1")
    check.add_argument("--seconds", type=float, default=3.0, metavar="S",
                       help="how long to listen (default %(default)s)")
    check.add_argument("--baud", type=int, default=115_200, metavar="B",
                       help="bit rate of a UART link (USB ignores it; default %(default)s)")
    check.add_argument("--plot", default="out/module_check.png", metavar="FILE.png",
                       help="PNG of the recording (default %(default)s)")
    check.set_defaults(func=run_check)


def run_check(args) -> int:
    from palpate.app.module_check import check_module, format_check, plot_check

    if not (math.isfinite(args.seconds) and 0.2 <= args.seconds <= 600):
        raise input_error(f"--seconds is {args.seconds}", where="--seconds",
                          fix="listen for 0.2 to 600 s (3 is plenty)")
    from palpate.outputs import check_output_file

    check_output_file(args.plot, where="--plot", suffix=".png")  # before listening: a dir, a tty
    report = check_module(args.sensor_port, seconds=args.seconds, baudrate=args.baud)
    print(format_check(report))
    if report.frames:
        print(f"plot: {plot_check(report, args.plot)}")
    return 0 if report.ok else 2
