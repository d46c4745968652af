"""``palpate fuse``: Madgwick orientation fusion of a recorded IMU file (palpate.io.imu_csv),
every option and the file's time stamps, gain and accelerometer checked first (an InputError
names the option or the file's column and says how to fix it; doubtful but usable input is
named on stderr as a warning). The command palpate.commands.fuse only parses and prints.
"""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path

# fuse runs no linear algebra: one BLAS thread spares OpenBLAS's pool start-up (about 0.1 s of
# CPU on import). Only when numpy is not loaded yet and the user has not chosen.
if "numpy" not in sys.modules:
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from palpate.errors import input_error  # noqa: E402
from palpate.fileio import atomic_write_text  # noqa: E402
from palpate.io.imu_csv import format_quaternions, read_imu_csv  # noqa: E402
from palpate.outputs import check_output_dir, check_output_file, user_path  # noqa: E402
from palpate.systems import madgwick  # noqa: E402
from palpate.systems.madgwick import correction_step_rad  # noqa: E402

# Relative mismatch between --rate and the file's time stamps that is refused.
RATE_TOLERANCE = 0.05
#: Most turn one sample's correction may give the estimate (madgwick.correction_step_rad)
#: before fuse warns [deg]: at rest the estimate jitters by up to this much on every sample.
#: The bundled BROAD excerpt at the default beta 0.1 and 285.7 Hz: 0.04 deg.
WARN_STEP_DEG = 5.0
#: From this step [deg] on (beta dt >= 0.71) the estimate can turn by a quarter turn or more on
#: every sample, up to flipping (180 deg at beta dt >= 1): refused.
MAX_STEP_DEG = 90.0
#: Share of samples with a zero accelerometer above which fuse warns.
WARN_INVALID_ACCEL = 0.1
#: A reading beyond this magnitude is unusable: the filter squares readings (sums of squares
#: overflow to inf from about 1.3e154) and a gyroscope this large turns the estimate by more
#: than any float can hold. Such rows are reported like NaN and inf (_check_non_finite).
LARGEST_READING = 1e150
#: Rows named in a warning (then "..." and the count).
SHOWN_ROWS = 5
#: What the filter does with an unusable reading of each sensor (systems/madgwick.py).
_SKIPPED = {
    "gyroscope": "no rotation is integrated there (the estimate is only corrected toward "
                 "gravity and the field)",
    "accelerometer": "no correction there (gravity nor field): the gyroscope is integrated alone",
    "magnetometer": "the gravity-only (6-axis) correction there",
}


def _check_option(name: str, value: float, *, positive: bool) -> None:
    ok = math.isfinite(value) and (value > 0.0 if positive else value >= 0.0)
    if not ok:
        raise input_error(f"{name} is {value}", where=f"option {name}",
                          fix=f"give a finite number {'> 0' if positive else '>= 0'}")


def _check_rate(t: np.ndarray, rate: float, name: str) -> None:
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


def _unusable(v: np.ndarray) -> np.ndarray:
    """Rows of (N, 3) readings with a NaN, an inf or a component beyond LARGEST_READING."""
    with np.errstate(invalid="ignore"):
        return ~np.all(np.abs(v) <= LARGEST_READING, axis=1)


def _check_non_finite(cols: dict, lines: np.ndarray, name: str) -> None:
    """Name on stderr, per sensor, the rows whose reading is NaN, inf or beyond
    LARGEST_READING (count and file lines), and make those readings NaN in ``cols``: the filter
    then skips that sensor's reading there (madgwick's bad-sample rules, _SKIPPED); the estimate
    never becomes NaN. A file whose accelerometer is unusable in every row is refused by
    _check_accelerometer."""
    sensors = [("gyroscope", "gx", "gy", "gz"), ("accelerometer", "ax", "ay", "az")]
    if "mx" in cols:
        sensors.append(("magnetometer", "mx", "my", "mz"))
    for sensor, *axes in sensors:
        bad = np.flatnonzero(_unusable(np.column_stack([cols[a] for a in axes])))
        if not len(bad):
            continue
        for a in axes:
            cols[a][bad] = np.nan
        shown = ", ".join(str(int(k)) for k in lines[bad[:SHOWN_ROWS]])
        more = f" ... ({len(bad) - SHOWN_ROWS} more)" if len(bad) > SHOWN_ROWS else ""
        article = "an" if sensor[0] in "aeiou" else "a"
        print(f"palpate fuse: warning: {name}: {len(bad)} of {len(lines)} rows have {article} "
              f"{sensor} "
              f"({', '.join(axes)}) reading that is NaN, inf or beyond {LARGEST_READING:g} "
              f"(line{'s' if len(bad) > 1 else ''} {shown}{more}); the filter skips it: "
              f"{_SKIPPED[sensor]}", file=sys.stderr)


def _check_accelerometer(cols: dict, name: str) -> None:
    """Refuse a file whose accelerometer is zero or unusable (_unusable) in every row (the
    filter has no gravity to correct against: it would print the identity throughout); warn
    when more than WARN_INVALID_ACCEL of the rows are zero (unusable rows are named by
    _check_non_finite)."""
    a = np.column_stack([cols["ax"], cols["ay"], cols["az"]])
    zero = np.all(a == 0.0, axis=1)
    bad = zero | _unusable(a)
    if bad.all():
        what = "zero" if np.all(a == 0.0) else f"zero, NaN, inf or beyond {LARGEST_READING:g}"
        raise input_error(f"the accelerometer (ax, ay, az) is {what} in every one of the "
                          f"{len(a)} rows", where=f"{name} columns ax,ay,az",
                          fix="check the file's accelerometer columns (m/s^2): without gravity "
                              "the filter has no reference and would report the identity")
    if zero.mean() > WARN_INVALID_ACCEL:
        first = int(np.flatnonzero(zero)[0]) + 1
        print(f"palpate fuse: warning: {name}: the accelerometer is zero in "
              f"{int(zero.sum())} of {len(a)} rows (first: sample {first}); the filter skips "
              "their gravity correction and integrates the gyroscope alone there",
              file=sys.stderr)
    if "mx" in cols:
        m = np.column_stack([cols["mx"], cols["my"], cols["mz"]])
        if (np.all(m == 0.0, axis=1) | _unusable(m)).all():
            print(f"palpate fuse: warning: {name}: the magnetometer (mx, my, mz) is zero or not "
                  "finite in every row: the fusion is 6-axis (no heading reference)",
                  file=sys.stderr)


def fuse_file(imu_csv, *, rate: float, beta: float = 0.1, zeta: float = 0.0, still: float = 0.0,
              out=None) -> tuple[str, str]:
    """(CSV text t,qw,qx,qy,qz of q_NS, a one-line summary) of the IMU file ``imu_csv`` fused at
    ``rate`` [Hz] with gain ``beta`` [rad/s], bias drift gain ``zeta`` [rad/s^2], the gyroscope
    bias calibrated over the first ``still`` seconds (0: none); with ``out`` the text is also
    written there atomically (nothing on failure)."""
    _check_option("--rate", rate, positive=True)
    _check_option("--beta", beta, positive=False)
    _check_option("--zeta", zeta, positive=False)
    _check_option("--still", still, positive=False)
    name = Path(imu_csv).name
    if out is not None:
        path = Path(out)
        try:
            same = path.exists() and path.samefile(imu_csv)
        except OSError:
            same = False
        if same or path.resolve() == Path(imu_csv).resolve():
            raise input_error(f"--out {out} is the input file", where="--out",
                              fix="write the quaternions to another file (the input would be "
                                  "replaced)")
        check_output_dir(path.parent if str(path.parent) else ".", where="--out")

        user_path(path, where="--out")  # a name over 255 bytes: a sentence, before is_dir()
        if path.is_dir():
            raise input_error(f"{path} is a directory", where="--out",
                              fix="give a file name for t,qw,qx,qy,qz")
        check_output_file(path, where="--out", suffix=".csv")  # a tty, another command's file
    t, cols, lines = read_imu_csv(imu_csv, with_lines=True)
    _check_rate(t, rate, name)
    _check_beta(beta, rate)
    _check_accelerometer(cols, name)
    _check_non_finite(cols, lines, name)
    w_S = np.column_stack([cols["gx"], cols["gy"], cols["gz"]])
    a_S = np.column_stack([cols["ax"], cols["ay"], cols["az"]])
    m_S = np.column_stack([cols["mx"], cols["my"], cols["mz"]]) if "mx" in cols else None
    bias = np.zeros(3)
    if still > 0.0:
        resting = t - t[0] < still
        try:
            bias = madgwick.gyro_bias_from_still(w_S[resting])
        except ValueError as error:
            raise input_error(str(error), where=f"{name} rows with t < {t[0] + still:g} s "
                              f"(--still {still:g})",
                              fix="record a still period at the start, shorten --still, or "
                                  "pass --still 0") from None
    result = madgwick.fuse(w_S, a_S, m_S, rate_hz=rate, beta=beta, zeta=zeta, w_bias0_S=bias)
    text = format_quaternions(t, result.q_NS)
    axes = "9-axis" if m_S is not None else "6-axis"
    if out is not None:
        atomic_write_text(out, text)
    return text, f"palpate fuse: {len(t)} samples ({axes}) -> {out}"
