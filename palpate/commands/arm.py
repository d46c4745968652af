"""``palpate arm scan``: which Dynamixel servos answer on the arm's port, at which ID and rate?

Usage::

    palpate arm scan --arm-port /dev/ttyUSB0 [--baud B ...]

What the scan does and prints: :data:`SCAN_DESCRIPTION` below (``palpate arm scan --help``).
"""

from __future__ import annotations

from palpate.errors import input_error

# What ``palpate arm scan --help`` prints.
SCAN_DESCRIPTION = """\
One broadcast PING per standard bit rate (1 Mbit/s first, then 57600, the factory setting, and
the others), so every ID 0-252 is covered with one packet per rate. Prints each servo (ID, rate,
model, firmware), the U2D2's latency timer, and what to change so that IDs 11-15 answer at
1 Mbit/s as ``palpate deploy`` expects. Exit status 0: ready; 2: something to fix (each
printed). The library is :mod:`palpate.app.arm_scan`.
"""


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "arm", help="bring-up of the arm's Dynamixel bus (find the servos)",
        description="Bring-up of the arm's Dynamixel bus.")
    sub = parser.add_subparsers(dest="arm_command", metavar="SUBCOMMAND")
    sub.required = True
    scan = sub.add_parser("scan", help="find the servos at every standard rate and ID",
                          description=SCAN_DESCRIPTION)
    scan.add_argument("--arm-port", required=True, metavar="PORT",
                      help="serial device of the U2D2, e.g. /dev/ttyUSB0")
    scan.add_argument("--baud", type=int, action="append", default=None, metavar="B",
                      help="scan only this rate (repeatable; default: every standard rate)")
    scan.set_defaults(func=run_scan)


def run_scan(args) -> int:
    from palpate.app.arm_scan import STANDARD_BAUDS, format_scan, scan_arm

    bauds = tuple(args.baud) if args.baud else STANDARD_BAUDS
    for b in bauds:
        if b not in STANDARD_BAUDS:
            raise input_error(f"--baud {b} is not a Dynamixel rate", where="--baud",
                              fix=f"use one of {', '.join(str(x) for x in STANDARD_BAUDS)}")
    result = scan_arm(args.arm_port, bauds=bauds)
    print(format_scan(result))
    return 0 if result.ready else 2
