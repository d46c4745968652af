"""``palpate deploy``: the survey of ``palpate simulate`` on the real arm and tactile module.

Usage::

    palpate deploy --arm-port /dev/ttyUSB0 --sensor-port /dev/ttyACM0 [--scenario FILE]
                   [--grid LxP] [--region X0,Y0,X1,Y1] [--scout | --safe-height M]
                   [--out DIR] [--resume DIR] [--dry-run] [--method NAME]

1. Plan and preflight, before any motion: every probe target reachable (IK with the pad facing
   down, at the travel height and at the table top), every servo answers with the right model
   and no hardware error, its present position inside the joint limits, and the sensor stream
   alive (frames, drops, corrupt frames counted over a short window). ``--dry-run`` stops here.
2. Lift-off: a survey stopped mid-probe leaves the pad on the surface; if the face is below the
   travel height with the end effector pointing down, it is first raised straight up, slowly.
   The survey: the same survey diagram as the simulation (``palpate.diagrams.survey``) around
   ``make_station(scenario, hardware=True)``, in a Simulator paced at real time. Each contact is
   appended to ``DIR/contacts.csv`` (and each miss to ``DIR/misses.csv``) and flushed to disk as
   soon as the controller records it, so a crash, a fault or a power loss loses nothing already
   collected.
   With ``--scout``, before the grid: the region's centre and corners are touched from the
   highest travel height that reaches all of them (``palpate.app.scout``), with the same detector
   and safeties; the object's top found sets the safe height (written to ``scenario.yaml``), a
   scouting point that finds nothing or touches the table refuses the grid with a smaller
   region, and the scouting contacts stay in ``DIR/scout/`` (contacts.csv, misses.csv, streams).
3. A fault (a servo's timeout, a corrupt packet, a hardware error, the sensor watchdog), a
   safety stop of the probe controller or Ctrl-C stops the arm (``hardware.on_fault``: hold or
   torque off); the message names the device and the fault and how to resume.
   ``--resume DIR`` continues an interrupted survey with its own scenario (``DIR/scenario.yaml``):
   probes already recorded (contacts or misses) are skipped.
4. At the end, from all contacts of the directory: ``surface.obj``, ``patches.json`` and
   ``summary.json`` exactly as ``palpate estimate DIR/contacts.csv`` writes them, ``streams/``
   (the recorded signals of this run as CSV, the format of ``palpate simulate``, with its
   README), ``survey.mcap`` (the same signals, the contacts and the estimate as ROS 2 messages,
   ``palpate.io.mcap``), ``report/std_map.png`` (the estimate's std with the probe points) and
   ``deploy.json`` (run status, counts, stream health, preflight). There is no ground truth on
   the real arm, so no truth columns, no error maps and no error metrics.

This module only parses the options; the run is palpate.app.deploy (setup: deploy_setup, the
recorded survey: deploy_session, the rows: palpate.io.recorded_rows).
"""

from __future__ import annotations

import argparse

from palpate.cli_options import add_adaptive_options, add_follow_up_option


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "deploy", help="run the survey on the real arm (Dynamixel bus + tactile module stream)",
        description="Run the survey of `palpate simulate` on the real arm and tactile module: "
                    "preflight, per-contact recording, safe stops, --resume.")
    p.add_argument("--arm-port", required=True, metavar="PORT",
                   help="serial device of the Dynamixel bus (U2D2), e.g. /dev/ttyUSB0")
    p.add_argument("--sensor-port", required=True, metavar="PORT",
                   help="serial device of the tactile module's stream, e.g. /dev/ttyACM0")
    p.add_argument("--scenario", metavar="FILE", default=None,
                   help="scenario YAML (default: the built-in scenario)")
    p.add_argument("--grid", metavar="LxP", default=None, help="lines x points, e.g. 5x5")
    p.add_argument("--region", metavar="X0,Y0,X1,Y1", default=None,
                   help="probed region in the base frame W [m]")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="output directory (default out/deploy; not with --resume, which "
                        "writes into the directory it resumes)")
    p.add_argument("--resume", metavar="DIR", default=None,
                   help="continue the interrupted survey recorded in DIR")
    p.add_argument("--dry-run", action="store_true",
                   help="run the preflight and print the plan; do not move the arm")
    p.add_argument("--scout", action="store_true",
                   help="first touch the region's centre and corners from a high travel "
                        "height, set the safe height from the object's top found and check "
                        "the object covers the region, then run the grid (scouting contacts "
                        "in DIR/scout/)")
    p.add_argument("--safe-height", default=None, metavar="M",
                   help="travel height of the pad face above the table [m] (scenario "
                        "survey.safe_height_m)")
    p.add_argument("--real-time-rate", type=float, default=1.0, metavar="R",
                   help="pace the survey at R x the wall clock (default 1; on the real arm it "
                        "must be 1, the filter integrates the gyroscope in simulated time; "
                        "below 1 only for hardware in the loop on a slow machine)")
    p.add_argument("--method", default=None,
                   help="surface estimator (default: palpate estimate's default)")
    p.add_argument("--calibration", metavar="FILE", default=None,
                   help="sensor calibration YAML (palpate calibrate) applied to the IMU stream")
    add_adaptive_options(p)
    add_follow_up_option(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from palpate.app.deploy import run_deploy

    return run_deploy(args)
