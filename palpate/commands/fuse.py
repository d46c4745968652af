"""``palpate fuse``: Madgwick orientation fusion of a recorded IMU file.

Input: a CSV file with a header naming the columns ``t,ax,ay,az,gx,gy,gz`` and optionally
``mx,my,mz`` (any order): time [s], accelerometer [m/s^2], gyroscope [rad/s], magnetometer [uT],
all in the sensor frame S. With the magnetometer columns the filter runs 9-axis (MARG), without
them 6-axis. A field may read ``nan`` for a missing reading (that correction is skipped, see
``palpate.systems.madgwick``); anything else that is not a number is an error naming its line
and column. Output: ``t,qw,qx,qy,qz``, the estimate q_NS (S to the earth frame N, NWU: x magnetic
north, z up) after each sample, to ``--out`` (written atomically: nothing on failure) or stdout.

Example: ``palpate fuse data/broad/imu_sample.csv --rate 285.714 --out q.csv``
"""

from __future__ import annotations

import argparse
import csv
import io
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from palpate.errors import input_error
from palpate.fileio import atomic_write_text
from palpate.outputs import check_output_dir

if TYPE_CHECKING:  # numpy is imported where it is used: `palpate fuse --help` stays fast
    import numpy as np

REQUIRED = ("t", "ax", "ay", "az", "gx", "gy", "gz")
MAGNETOMETER = ("mx", "my", "mz")
UNITS = {"t": "s", "ax": "m/s^2", "ay": "m/s^2", "az": "m/s^2", "gx": "rad/s", "gy": "rad/s",
         "gz": "rad/s", "mx": "uT", "my": "uT", "mz": "uT"}
# Relative mismatch between --rate and the file's time stamps that is refused.
RATE_TOLERANCE = 0.05
#: Most turn one sample's correction may give the estimate (madgwick.correction_step_rad)
#: before fuse warns [deg]: at rest the estimate jitters by up to this much on every sample.
#: The bundled BROAD excerpt at the default beta 0.1 and 285.7 Hz: 0.04 deg.
WARN_STEP_DEG = 5.0
#: From this step [deg] on (beta dt >= 0.71) the estimate can turn by a quarter turn or more on
#: every sample, up to flipping (180 deg at beta dt >= 1): refused.
MAX_STEP_DEG = 90.0
#: Share of samples with no usable accelerometer (zero, NaN or inf) above which fuse warns.
WARN_INVALID_ACCEL = 0.1


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "fuse", help="fuse a recorded IMU CSV into orientation quaternions (Madgwick filter)",
        description=__doc__.split("\n\n")[1], formatter_class=argparse.RawDescriptionHelpFormatter)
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


def _check_option(name: str, value: float, *, positive: bool) -> None:
    ok = math.isfinite(value) and (value > 0.0 if positive else value >= 0.0)
    if not ok:
        raise input_error(f"{name} is {value}", where=f"option {name}",
                          fix=f"give a finite number {'> 0' if positive else '>= 0'}")


def read_imu_csv(path: str | Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Read an IMU CSV; return ``(t, columns)`` with columns keyed by name (float arrays).

    Raises :class:`palpate.errors.InputError` naming the file, line and column of any problem.
    """
    import numpy as np

    path = Path(path)
    name = path.name
    try:
        text = path.read_text(encoding="utf-8-sig")  # tolerate a byte-order mark
    except FileNotFoundError:
        raise input_error("no such file", where=str(path),
                          fix="give the path of an IMU CSV file") from None
    except (OSError, UnicodeDecodeError) as error:
        raise input_error(f"cannot be read ({error})", where=str(path),
                          fix="give a readable UTF-8 CSV file") from None
    reader = csv.reader(io.StringIO(text))
    header = None
    header_line = 0
    for row in reader:
        if any(field.strip() for field in row):
            header = [field.strip().lower() for field in row]
            header_line = reader.line_num
            break
    if header is None:
        raise input_error("the file is empty", where=name,
                          fix="write a header line t,ax,ay,az,gx,gy,gz[,mx,my,mz] and the samples")
    known = set(REQUIRED) | set(MAGNETOMETER)
    for i, col in enumerate(header):
        if col not in known:
            raise input_error(f"column {i + 1} is named {col!r}, not one of {', '.join(UNITS)}",
                              where=f"{name} line {header_line}",
                              fix="name the columns t,ax,ay,az,gx,gy,gz and optionally mx,my,mz")
    duplicates = sorted({c for c in header if header.count(c) > 1})
    if duplicates:
        raise input_error(f"column {duplicates[0]!r} appears twice", where=f"{name} line "
                          f"{header_line}", fix="name each column once")
    missing = [c for c in REQUIRED if c not in header]
    if missing:
        raise input_error(f"the header has no column {', '.join(missing)}",
                          where=f"{name} line {header_line}",
                          fix="the columns t,ax,ay,az,gx,gy,gz are required")
    mag = [c for c in MAGNETOMETER if c in header]
    if mag and len(mag) != 3:
        raise input_error(f"the header has magnetometer column(s) {', '.join(mag)} but not all "
                          "three", where=f"{name} line {header_line}",
                          fix="give all of mx,my,mz for 9-axis fusion, or none for 6-axis")
    names = list(REQUIRED) + (list(MAGNETOMETER) if mag else [])
    index = {c: header.index(c) for c in names}
    values: dict[str, list[float]] = {c: [] for c in names}
    for row in reader:
        line = reader.line_num
        if not any(field.strip() for field in row):
            continue
        if len(row) != len(header):
            raise input_error(f"the row has {len(row)} fields, the header {len(header)}",
                              where=f"{name} line {line}",
                              fix=f"write one value per column: {','.join(header)}")
        for c in names:
            field = row[index[c]].strip()
            try:
                v = float(field)
            except ValueError:
                raise input_error(f"column {c} is {field!r}, not a number",
                                  where=f"{name} line {line}, column {c}",
                                  fix="write the sample time in s" if c == "t" else
                                  f"write {c} in {UNITS[c]} (or nan for a missing reading)"
                                  ) from None
            if c == "t" and not math.isfinite(v):
                raise input_error(f"column t is {field!r}", where=f"{name} line {line}, column t",
                                  fix="write the sample time in s as a finite number")
            values[c].append(v)
        t = values["t"]
        if len(t) > 1 and not t[-1] > t[-2]:
            raise input_error(f"t = {t[-1]!r} s does not increase (the previous row has "
                              f"{t[-2]!r} s)", where=f"{name} line {line}, column t",
                              fix="sort the samples by time and remove duplicates")
    if not values["t"]:
        raise input_error("the file has a header but no samples", where=name,
                          fix="add one row per IMU sample")
    return np.array(values["t"]), {c: np.array(values[c]) for c in names if c != "t"}


def _check_rate(t: np.ndarray, rate: float, name: str) -> None:
    import numpy as np

    if len(t) < 2:
        return
    file_rate = 1.0 / float(np.median(np.diff(t)))
    if abs(file_rate - rate) > RATE_TOLERANCE * rate:
        raise input_error(f"the time stamps advance at {file_rate:.6g} Hz but --rate is {rate:g}",
                          where=f"{name} column t",
                          fix=f"pass --rate {file_rate:.6g} (the filter's dt is 1/rate)")
    _check_gaps(t, rate, name)


#: A step of t longer than this many sample periods is a jump (two recordings joined, a clock
#: reset): refused, since the filter would integrate the gyroscope over the wrong time.
MAX_JUMP_PERIODS = 50
#: A step longer than this many periods is a gap (dropped samples): named on stderr.
GAP_PERIODS = 1.5


def _check_gaps(t: np.ndarray, rate: float, name: str) -> None:
    """Name gaps in ``t`` (samples dropped: the filter's fixed dt then lags the clock) and
    refuse jumps (a gap of more than MAX_JUMP_PERIODS periods). Rows are counted from the
    first sample (row 1)."""
    import numpy as np

    dt = np.diff(t) * rate
    jumps = np.flatnonzero(dt > MAX_JUMP_PERIODS)
    if len(jumps):
        k = int(jumps[0])
        raise input_error(f"t jumps from {t[k]:.6g} s to {t[k + 1]:.6g} s between samples "
                          f"{k + 1} and {k + 2} ({dt[k]:.0f} sample periods)",
                          where=f"{name} column t",
                          fix="split the file at the jump and fuse each part (two recordings "
                              "joined, or the clock was reset)")
    gaps = np.flatnonzero(dt > GAP_PERIODS)
    if len(gaps):
        shown = ", ".join(f"after sample {k + 1} ({dt[k]:.1f} periods)" for k in gaps[:5])
        lost = float(np.sum(np.round(dt[gaps]) - 1))
        print(f"palpate fuse: warning: {name}: {len(gaps)} gap(s) in t, about {lost:.0f} "
              f"samples missing ({shown}{' ...' if len(gaps) > 5 else ''}); the filter steps "
              "1/rate per sample, so its orientation lags across each gap", file=sys.stderr)


def _check_beta(beta: float, rate: float) -> None:
    """Refuse a gain whose per-sample correction flips the estimate; warn when it makes the
    estimate jitter by more than WARN_STEP_DEG at rest (madgwick.correction_step_rad)."""
    from palpate.systems.madgwick import correction_step_rad

    step = math.degrees(correction_step_rad(beta, rate))
    bdt = beta / rate
    limit = rate * math.sin(math.radians(MAX_STEP_DEG) / 2)
    if step >= MAX_STEP_DEG:
        raise input_error(f"--beta {beta:g} at {rate:g} Hz is beta*dt = {bdt:.3g}: each sample's "
                          f"correction can turn the estimate by up to {step:.0f} deg, so it "
                          "jumps or flips every sample", where="--beta",
                          fix=f"give --beta below {limit:.4g}; the usual 0.01-0.5 rad/s keeps "
                              "the jitter under a degree")
    if step > WARN_STEP_DEG:
        print(f"palpate fuse: warning: --beta {beta:g} at {rate:g} Hz (beta*dt = {bdt:.3g}) lets "
              f"each sample's correction turn the estimate by up to {step:.1f} deg: it jitters "
              f"by that much even at rest; give --beta below "
              f"{rate * math.sin(math.radians(WARN_STEP_DEG) / 2):.3g} for under "
              f"{WARN_STEP_DEG:g} deg", file=sys.stderr)


def _check_accelerometer(cols: dict, name: str) -> None:
    """Refuse a file whose accelerometer is zero or not finite in every row (the filter has no
    gravity to correct against: it would print the identity throughout); warn when more than
    WARN_INVALID_ACCEL of the rows are."""
    import numpy as np

    a = np.column_stack([cols["ax"], cols["ay"], cols["az"]])
    with np.errstate(over="ignore", invalid="ignore"):
        n2 = np.einsum("ij,ij->i", a, a)
    bad = ~(np.isfinite(n2) & (n2 > 0.0))
    if bad.all():
        what = "zero" if np.all(a == 0.0) else "zero or not a finite number"
        raise input_error(f"the accelerometer (ax, ay, az) is {what} in every one of the "
                          f"{len(a)} rows", where=f"{name} columns ax,ay,az",
                          fix="check the file's accelerometer columns (m/s^2): without gravity "
                              "the filter has no reference and would report the identity")
    if bad.mean() > WARN_INVALID_ACCEL:
        first = int(np.flatnonzero(bad)[0]) + 1
        print(f"palpate fuse: warning: {name}: the accelerometer is zero or not finite in "
              f"{int(bad.sum())} of {len(a)} rows (first: sample {first}); the filter skips "
              "their gravity correction and integrates the gyroscope alone there",
              file=sys.stderr)
    if "mx" in cols:
        m = np.column_stack([cols["mx"], cols["my"], cols["mz"]])
        with np.errstate(over="ignore", invalid="ignore"):
            m2 = np.einsum("ij,ij->i", m, m)
        if not (np.isfinite(m2) & (m2 > 0.0)).any():
            print(f"palpate fuse: warning: {name}: the magnetometer (mx, my, mz) is zero or not "
                  "finite in every row: the fusion is 6-axis (no heading reference)",
                  file=sys.stderr)


def format_quaternions(t: np.ndarray, q_NS: np.ndarray) -> str:
    """CSV text ``t,qw,qx,qy,qz`` (12 significant digits), one row per sample."""
    out = io.StringIO()
    out.write("t,qw,qx,qy,qz\n")
    for ti, (w, x, y, z) in zip(t.tolist(), q_NS.tolist()):
        out.write(f"{ti:.12g},{w:.12g},{x:.12g},{y:.12g},{z:.12g}\n")
    return out.getvalue()


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from palpate.systems import madgwick

    _check_option("--rate", args.rate, positive=True)
    _check_option("--beta", args.beta, positive=False)
    _check_option("--zeta", args.zeta, positive=False)
    _check_option("--still", args.still, positive=False)
    name = Path(args.imu_csv).name
    if args.out is not None:
        out = Path(args.out)
        try:
            same = out.exists() and out.samefile(args.imu_csv)
        except OSError:
            same = False
        if same or out.resolve() == Path(args.imu_csv).resolve():
            raise input_error(f"--out {args.out} is the input file", where="--out",
                              fix="write the quaternions to another file (the input would be "
                                  "replaced)")
        check_output_dir(out.parent if str(out.parent) else ".", where="--out")
        if out.is_dir():
            raise input_error(f"{out} is a directory", where="--out",
                              fix="give a file name for t,qw,qx,qy,qz")
        from palpate.outputs import check_output_file

        check_output_file(out, where="--out", suffix=".csv")  # a tty, another command's file
    t, cols = read_imu_csv(args.imu_csv)
    _check_rate(t, args.rate, name)
    _check_beta(args.beta, args.rate)
    _check_accelerometer(cols, name)
    w_S = np.column_stack([cols["gx"], cols["gy"], cols["gz"]])
    a_S = np.column_stack([cols["ax"], cols["ay"], cols["az"]])
    m_S = np.column_stack([cols["mx"], cols["my"], cols["mz"]]) if "mx" in cols else None
    bias = np.zeros(3)
    if args.still > 0.0:
        still = t - t[0] < args.still
        try:
            bias = madgwick.gyro_bias_from_still(w_S[still])
        except ValueError as error:
            raise input_error(str(error), where=f"{name} rows with t < {t[0] + args.still:g} s "
                              f"(--still {args.still:g})",
                              fix="record a still period at the start, shorten --still, or "
                                  "pass --still 0") from None
    result = madgwick.fuse(w_S, a_S, m_S, rate_hz=args.rate, beta=args.beta, zeta=args.zeta,
                           w_bias0_S=bias)
    text = format_quaternions(t, result.q_NS)
    if args.out is None:
        sys.stdout.write(text)
    else:
        atomic_write_text(args.out, text)
        axes = "9-axis" if m_S is not None else "6-axis"
        print(f"palpate fuse: {len(t)} samples ({axes}) -> {args.out}", file=sys.stderr)
    return 0
