"""``palpate emulate``: the arm and the tactile module without hardware, for every hardware command.

Usage::

    palpate emulate [--scenario FILE] [--surface NAME | --surface-mesh FILE [--place X,Y[,YAW]]]
                    [--real-time-rate R] [--sensor emulator|firmware] [--fault WHAT[@WHEN] ...]

What it starts and how to use it: :data:`DESCRIPTION` below (``palpate emulate --help``).
"""

from __future__ import annotations

# What ``palpate emulate --help`` prints.
DESCRIPTION = """\
Starts the OpenMANIPULATOR-X's Dynamixel bus (servos 11-14 and the gripper 15, answering at
1 Mbit/s only) and the tactile module's stream on two pseudo-terminals, driven by the simulated
physics of the scenario (the arm, the pad, the surface), and prints one line with each port.
`palpate arm scan`, `module check`, `calibrate`, `deploy` (with `--scout`) and `texture record`
then work against them as against the arm. Runs until Ctrl-C or SIGTERM, then closes its ports
and exits 0. ``--fault`` injects a fault at the pad's N-th touch or some seconds after the
torque is first on, e.g. ``servo-error:12:overload@touch:2``, ``arm-unplug@10`` (every form:
docs/hardware.md). The library is :mod:`palpate.app.emulate`.
"""


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "emulate", help="emulate the arm's bus and the tactile module on pseudo-terminals, "
                        "driven by the simulated physics (try the hardware commands)",
        description=DESCRIPTION)
    p.add_argument("--scenario", default=None, help="scenario YAML (default: built-in defaults)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--surface", default=None,
                   help="named truth surface under the arm (palpate.models.surfaces)")
    g.add_argument("--surface-mesh", default=None,
                   help="object mesh (OBJ, STL, PLY) under the arm, laid on the table as "
                        "palpate simulate does")
    p.add_argument("--place", default=None, metavar="X,Y[,YAW]",
                   help="lay the mesh on the table centred at X,Y in W [m], turned YAW [deg]")
    p.add_argument("--mesh-rpy", default=None, help="R,P,Y: the mesh orientation in W [deg]")
    p.add_argument("--mesh-scale", default=None, help="S: uniform scale of the mesh to metres")
    p.add_argument("--mesh-xyz", default=None, help="X,Y,Z: the mesh origin in W [m]")
    p.add_argument("--real-time-rate", type=float, default=1.0, metavar="R",
                   help="simulated seconds per wall-clock second (default 1; below 1 on a "
                        "machine too busy for real time: give the hardware commands the same "
                        "--real-time-rate)")
    p.add_argument("--sensor", choices=("emulator", "firmware"), default="emulator",
                   help="the module's stream from the emulator (default) or from its own "
                        "firmware over simulated chips")
    p.add_argument("--seed", type=int, default=None, help="seed of every random source")
    p.add_argument("--fault", action="append", default=None, metavar="WHAT[@WHEN]",
                   help="inject a fault (repeatable): servo-error:ID[:BITS], servo-timeout:ID, "
                        "servo-unplug:ID, servo-crc:ID, arm-unplug, sensor-unplug, "
                        "sensor-stale:S, sensor-nan[:N], sensor-corrupt[:N], sensor-drop[:N]; "
                        "WHEN: touch:N (the pad's N-th touch, default touch:1) or seconds "
                        "after the torque is first on")
    p.set_defaults(func=run)


def run(args) -> int:
    from palpate.app.emulate import run_emulate

    return run_emulate(args)
