"""``palpate fuse``: Madgwick orientation fusion of a recorded IMU file.

Input and output: :data:`DESCRIPTION` below (what ``palpate fuse --help`` prints).

Example: ``palpate fuse data/broad/imu_sample.csv --rate 285.714 --out q.csv``
"""

from __future__ import annotations

import argparse
import sys

# What ``palpate fuse --help`` prints (kept as written: RawDescriptionHelpFormatter).
DESCRIPTION = """\
Input: a CSV file with a header naming the columns ``t,ax,ay,az,gx,gy,gz`` and optionally
``mx,my,mz`` (any order): time [s], accelerometer [m/s^2], gyroscope [rad/s], magnetometer [uT],
all in the sensor frame S. With the magnetometer columns the filter runs 9-axis (MARG), without
them 6-axis. A field may read ``nan`` for a missing reading (that correction is skipped, see
``palpate.systems.madgwick``); anything else that is not a number is an error naming its line
and column. Output: ``t,qw,qx,qy,qz``, the estimate q_NS (S to the earth frame N, NWU: x magnetic
north, z up) after each sample, to ``--out`` (written atomically: nothing on failure) or stdout."""


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "fuse", help="fuse a recorded IMU CSV into orientation quaternions (Madgwick filter)",
        description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("imu_csv", metavar="IMU.csv",
                        help="columns t,ax,ay,az,gx,gy,gz[,mx,my,mz] (s, m/s^2, rad/s, uT)")
    parser.add_argument("--rate", type=float, required=True, metavar="HZ",
                        help="sample rate of the file [Hz] (the filter's dt is 1/HZ)")
    parser.add_argument("--beta", type=float, default=0.1, metavar="B",
                        help="filter gain [rad/s] (default 0.1)")
    parser.add_argument("--zeta", type=float, default=0.0, metavar="Z",
                        help="gyroscope bias drift gain [rad/s^2] (default 0: off)")
    parser.add_argument("--still", type=float, default=0.0, metavar="SECONDS",
                        help="calibrate the gyroscope bias over the first SECONDS, which must be "
                             "still (the thesis uses 10); default 0: no calibration")
    parser.add_argument("--out", metavar="Q.csv", default=None,
                        help="output file t,qw,qx,qy,qz (default: stdout)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from palpate.app.fuse import fuse_file

    text, summary = fuse_file(args.imu_csv, rate=args.rate, beta=args.beta, zeta=args.zeta,
                              still=args.still, out=args.out)
    if args.out is None:
        sys.stdout.write(text)
    else:
        print(summary, file=sys.stderr)
    return 0
