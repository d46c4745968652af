"""The IMU file ``palpate fuse`` reads and the quaternion file it writes (CSV, frame S).

Input: a header naming the columns ``t,ax,ay,az,gx,gy,gz`` and optionally ``mx,my,mz`` (any
order): time [s], accelerometer [m/s^2], gyroscope [rad/s], magnetometer [uT], all in the
sensor frame S; a field may read ``nan`` for a missing reading. Output: ``t,qw,qx,qy,qz``, the
estimate q_NS (S to the earth frame N, NWU) after each sample.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import TYPE_CHECKING

from palpate.errors import input_error

if TYPE_CHECKING:  # numpy is imported where it is used
    import numpy as np

REQUIRED = ("t", "ax", "ay", "az", "gx", "gy", "gz")
MAGNETOMETER = ("mx", "my", "mz")
UNITS = {"t": "s", "ax": "m/s^2", "ay": "m/s^2", "az": "m/s^2", "gx": "rad/s", "gy": "rad/s",
         "gz": "rad/s", "mx": "uT", "my": "uT", "mz": "uT"}


def read_imu_csv(path: str | Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Read an IMU CSV; return ``(t, columns)`` with columns keyed by name (float arrays).

    Raises :class:`palpate.errors.InputError` naming the file, line and column of any problem.
    """
    import numpy as np

    path = Path(path)
    name = path.name
    if path.exists():  # a pipe or a device would be waited on forever: a sentence instead
        from palpate.fileio import check_user_file

        check_user_file(path, fix="give an IMU CSV file")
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


def format_quaternions(t: np.ndarray, q_NS: np.ndarray) -> str:
    """CSV text ``t,qw,qx,qy,qz`` (12 significant digits), one row per sample."""
    out = io.StringIO()
    out.write("t,qw,qx,qy,qz\n")
    for ti, (w, x, y, z) in zip(t.tolist(), q_NS.tolist()):
        out.write(f"{ti:.12g},{w:.12g},{x:.12g},{y:.12g},{z:.12g}\n")
    return out.getvalue()
