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

import numpy as np

from palpate import compiled
from palpate.errors import input_error
from palpate.fileio import check_user_file

REQUIRED = ("t", "ax", "ay", "az", "gx", "gy", "gz")
MAGNETOMETER = ("mx", "my", "mz")
UNITS = {"t": "s", "ax": "m/s^2", "ay": "m/s^2", "az": "m/s^2", "gx": "rad/s", "gy": "rad/s",
         "gz": "rad/s", "mx": "uT", "my": "uT", "mz": "uT"}


def read_imu_csv(path: str | Path, *, with_lines: bool = False):
    """Read an IMU CSV; return ``(t, columns)`` with columns keyed by name (float arrays), and
    with ``with_lines`` also the file's line number (1-based) of every sample.

    A file in the plain form (one header line, then rows of numbers separated by commas, no
    blank lines or quotes) is parsed by the compiled :func:`_parse_rows` (a few ms for 44,000
    rows); anything else, and any problem, goes through the general reader, so the values
    (each field as Python's ``float`` reads it) and the messages are the same either way.
    Raises :class:`palpate.errors.InputError` naming the file, line and column of any problem.
    """
    path = Path(path)
    if path.exists():  # a pipe or a device would be waited on forever: a sentence instead
        check_user_file(path, fix="give an IMU CSV file")
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise input_error("no such file", where=str(path),
                          fix="give the path of an IMU CSV file") from None
    except OSError as error:
        raise input_error(f"cannot be read ({error})", where=str(path),
                          fix="give a readable UTF-8 CSV file") from None
    fast = _read_fast(data[3:] if data.startswith(b"\xef\xbb\xbf") else data)
    if fast is not None:
        t, cols, lines = fast
    else:
        try:
            text = data.decode("utf-8-sig")  # tolerate a byte-order mark
        except UnicodeDecodeError as error:
            raise input_error(f"cannot be read ({error})", where=str(path),
                              fix="give a readable UTF-8 CSV file") from None
        # universal newlines, as text mode reads them
        text = text.replace("\r\n", "\n").replace("\r", "\n")
        t, cols, lines = _read_general(text, path.name)
    return (t, cols, lines) if with_lines else (t, cols)


def _header(fields: list[str]) -> list[str]:
    return [field.strip().lower() for field in fields]


def _read_fast(data: bytes):
    """``(t, columns, lines)`` of a file (bytes, no byte-order mark) in the plain form with
    valid values, else None."""
    start = 0
    header_line = 0
    while True:  # the header: the first line that is not blank
        end = data.find(b"\n", start)
        if end < 0:
            return None
        header_line += 1
        try:
            line = data[start:end].decode("utf-8")
        except UnicodeDecodeError:
            return None
        if line.strip():
            break
        start = end + 1
    if '"' in line or "\r" in line.rstrip("\r"):
        return None
    header = _header(next(csv.reader([line.rstrip("\r")])))
    mag = [c for c in MAGNETOMETER if c in header]
    names = list(REQUIRED) + mag
    if len(mag) not in (0, 3) or sorted(header) != sorted(names) or len(set(header)) != len(header):
        return None  # the general reader names the problem
    parse = _compiled_csv()
    if parse is None:
        return None
    body = data[end + 1:]
    buf = np.frombuffer(body, dtype=np.uint8)
    ncols = len(header)
    cap = body.count(b"\n") + 1
    out = np.empty((cap, ncols))
    slow = np.empty((min(cap * ncols, 4096), 4), dtype=np.int64)
    counts = np.zeros(2, dtype=np.int64)
    if parse.parse_rows(buf, ncols, out, slow, counts) != 0:
        return None
    n, n_slow = int(counts[0]), int(counts[1])
    if n == 0:
        return None
    for row, col, a, b in slow[:n_slow].tolist():
        try:
            out[row, col] = float(body[a:b].decode("utf-8"))
        except (ValueError, UnicodeDecodeError):
            return None
    out = out[:n]
    t = out[:, header.index("t")]
    if not (np.isfinite(t).all() and (n < 2 or bool(np.all(t[1:] > t[:-1])))):
        return None
    lines = np.arange(header_line + 1, header_line + 1 + n)
    cols = {c: np.ascontiguousarray(out[:, header.index(c)]) for c in names if c != "t"}
    return np.ascontiguousarray(t), cols, lines


def _read_general(text: str, name: str):
    reader = csv.reader(io.StringIO(text))
    header = None
    header_line = 0
    for row in reader:
        if any(field.strip() for field in row):
            header = _header(row)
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
    lines: list[int] = []
    for row in reader:
        line = reader.line_num
        if not any(field.strip() for field in row):
            continue
        lines.append(line)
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
    return (np.array(values["t"]), {c: np.array(values[c]) for c in names if c != "t"},
            np.array(lines))


def format_quaternions(t: np.ndarray, q_NS: np.ndarray) -> str:
    """CSV text ``t,qw,qx,qy,qz`` (12 significant digits, as ``%.12g``), one row per sample.

    The compiled :func:`_format_rows` writes the rows (a few ms for 44,000); a row it cannot
    write exactly as ``%.12g`` would (a value beyond 1e12 or below 1e-11, not finite) is
    written by Python instead, so the text is the same either way.
    """
    values = np.column_stack([np.asarray(t, dtype=float).reshape(-1), np.asarray(q_NS,
                                                                                   dtype=float)])
    n = len(values)
    module = _compiled_csv() if n else None
    if module is None:
        rows = "".join(_ROW % tuple(r) for r in values.tolist())
        return "t,qw,qx,qy,qz\n" + rows
    buf = np.empty(n * 5 * _FIELD_BYTES, dtype=np.uint8)
    offsets = np.empty(n + 1, dtype=np.int64)
    python = np.zeros(n, dtype=np.uint8)
    size = module.format_rows(values, buf, offsets, python)
    text = buf[:size].tobytes().decode("ascii")
    if python.any():
        pieces, last = [], 0
        for k in np.flatnonzero(python).tolist():
            pieces.append(text[offsets[last]:offsets[k]])
            pieces.append(_ROW % tuple(values[k].tolist()))
            last = k + 1
        pieces.append(text[offsets[last]:offsets[n]])
        text = "".join(pieces)
    return "t,qw,qx,qy,qz\n" + text


#: 10^0 .. 10^22, each an exact double (read from its decimal literal, correctly rounded).
_POW10 = (1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15,
          1e16, 1e17, 1e18, 1e19, 1e20, 1e21, 1e22)
_ROW = "%.12g,%.12g,%.12g,%.12g,%.12g\n"
#: Most bytes one field of _format_rows takes ("-0.00012345678901" and its separator: 18).
_FIELD_BYTES = 20


def _compiled_csv():
    """The compiled :func:`_parse_rows` / :func:`_format_rows` (palpate.compiled), or None."""
    return compiled.load(__name__, {
        "parse_rows": (_parse_rows, "i8(u1[:], i8, f8[:, :], i8[:, :], i8[:])"),
        "format_rows": (_format_rows, "i8(f8[:, :], u1[:], i8[:], u1[:])")},
        announce="palpate: compiling the CSV reader and writer")


def _parse_rows(buf, ncols, out, slow, counts):
    """Parse CSV rows of ``ncols`` numbers (ASCII bytes ``buf``, after the header) into ``out``.

    Plain Python over bytes (compiled by :mod:`palpate.compiled`). A field of the plain form
    (``[+-]digits[.digits][(e|E)[+-]digits]``) whose digits make an integer M below 2^53 and
    whose decimal exponent e is within 22 is M * 10^e or M / 10^-e in one correctly rounded
    operation (both are exact doubles: Clinger's fast path), i.e. exactly Python's float().
    Any other field (nan, inf, more digits, spaces) is listed in ``slow`` as (row, column,
    start, end) for Python's float(). Returns 0 with ``counts = [rows, slow fields]``, or -1
    when the text leaves the plain form (a blank line, a row with another number of fields,
    too many slow fields): the caller reads it with the general reader.
    """
    n = buf.shape[0]
    cap = out.shape[0]
    n_slow = 0
    row = 0
    col = 0
    i = 0
    while i < n:
        if row >= cap:
            return -1
        start = i
        neg = False
        c = buf[i]
        if c == 45 or c == 43:  # '-' '+'
            neg = c == 45
            i += 1
        mant = 0
        digits = 0
        exp10 = 0
        ok = True
        while i < n and 48 <= buf[i] <= 57:
            if mant < 100000000000000000:
                mant = mant * 10 + (buf[i] - 48)
            else:
                exp10 += 1
                ok = False
            digits += 1
            i += 1
        if i < n and buf[i] == 46:  # '.'
            i += 1
            while i < n and 48 <= buf[i] <= 57:
                if mant < 100000000000000000:
                    mant = mant * 10 + (buf[i] - 48)
                    exp10 -= 1
                else:
                    ok = False
                digits += 1
                i += 1
        if digits == 0:
            ok = False
        if ok and i < n and (buf[i] == 101 or buf[i] == 69):  # 'e' 'E'
            i += 1
            eneg = False
            if i < n and (buf[i] == 45 or buf[i] == 43):
                eneg = buf[i] == 45
                i += 1
            e = 0
            edigits = 0
            while i < n and 48 <= buf[i] <= 57:
                if e < 10000:
                    e = e * 10 + (buf[i] - 48)
                edigits += 1
                i += 1
            if edigits == 0:
                ok = False
            exp10 += -e if eneg else e
        # the field ends at ',' '\n' '\r\n' or the end of the text; anything else: a slow field
        while i < n and buf[i] != 44 and buf[i] != 10:
            if buf[i] == 13 and i + 1 < n and buf[i + 1] == 10:
                break
            ok = False
            i += 1
        end = i
        if i < n and buf[i] == 13:
            i += 1
        if end == start:
            return -1  # an empty field or a blank line
        if col >= ncols:
            return -1
        if ok and mant <= 9007199254740992 and -22 <= exp10 <= 22:
            v = float(mant) * _POW10[exp10] if exp10 >= 0 else float(mant) / _POW10[-exp10]
            out[row, col] = -v if neg else v
        else:
            if n_slow >= slow.shape[0]:
                return -1
            slow[n_slow, 0] = row
            slow[n_slow, 1] = col
            slow[n_slow, 2] = start
            slow[n_slow, 3] = end
            n_slow += 1
            out[row, col] = 0.0
        col += 1
        if i < n and buf[i] == 44:
            i += 1
            if i >= n or buf[i] == 10:
                return -1  # a trailing comma: an empty field
        else:  # '\n' or the end: the row is complete
            if col != ncols:
                return -1
            row += 1
            col = 0
            i += 1
    counts[0] = row
    counts[1] = n_slow
    return 0


def _format_rows(values, buf, offsets, python):
    """Write each row of ``values`` as ``%.12g`` fields separated by commas, ending in a newline.

    Plain Python on scalars (compiled by :mod:`palpate.compiled`). For 1e-11 <= |v| < 1e12 the
    12 significant digits are exact: M = round(|v| 10^k) (k = 11 - floor(log10 |v|), 10^k an
    exact double) from Dekker's exact product (hi + lo) with ties to even, as C's printf rounds
    the binary value; then %g's layout (fixed for exponents -4..11, else d.ddde-XX; trailing
    zeros dropped). Zero is ``0`` or ``-0``. A row with any other value is flagged in
    ``python`` (written by the caller) and left empty. Returns the bytes written; ``offsets``
    gets each row's start (and the end).
    """
    pos = 0
    digit = [0] * 12
    for r in range(values.shape[0]):
        offsets[r] = pos
        row_start = pos
        for j in range(values.shape[1]):
            v = values[r, j]
            if j > 0:
                buf[pos] = 44
                pos += 1
            if v == 0.0:
                if math.copysign(1.0, v) < 0.0:
                    buf[pos] = 45
                    pos += 1
                buf[pos] = 48
                pos += 1
                continue
            a = abs(v)
            if not (1e-11 <= a < 1e12):
                python[r] = 1
                break
            e = int(math.floor(math.log10(a)))
            m = 0
            for _ in range(4):
                k = 11 - e
                if k < 0 or k > 22:
                    break
                p = _POW10[k]
                hi = a * p
                ca = 134217729.0 * a
                ah = ca - (ca - a)
                al = a - ah
                cp = 134217729.0 * p
                ph = cp - (cp - p)
                pl = p - ph
                lo = ((ah * ph - hi) + ah * pl + al * ph) + al * pl
                fl = math.floor(hi)
                f = hi - fl
                m = int(fl)
                if f > 0.5 or (f == 0.5 and (lo > 0.0 or (lo == 0.0 and m % 2 == 1))):
                    m += 1
                if m >= 1000000000000:
                    e += 1
                elif m < 100000000000:
                    e -= 1
                else:
                    break
            if not (100000000000 <= m < 1000000000000):
                python[r] = 1
                break
            for d in range(11, -1, -1):
                digit[d] = m % 10
                m //= 10
            nd = 12
            while nd > 1 and digit[nd - 1] == 0:
                nd -= 1
            if v < 0.0:
                buf[pos] = 45
                pos += 1
            if -4 <= e < 12:
                if e >= 0:
                    for d in range(e + 1):
                        buf[pos] = 48 + digit[d]
                        pos += 1
                    if nd > e + 1:
                        buf[pos] = 46
                        pos += 1
                        for d in range(e + 1, nd):
                            buf[pos] = 48 + digit[d]
                            pos += 1
                else:
                    buf[pos] = 48
                    buf[pos + 1] = 46
                    pos += 2
                    for _ in range(-e - 1):
                        buf[pos] = 48
                        pos += 1
                    for d in range(nd):
                        buf[pos] = 48 + digit[d]
                        pos += 1
            else:
                buf[pos] = 48 + digit[0]
                pos += 1
                if nd > 1:
                    buf[pos] = 46
                    pos += 1
                    for d in range(1, nd):
                        buf[pos] = 48 + digit[d]
                        pos += 1
                buf[pos] = 101
                buf[pos + 1] = 45 if e < 0 else 43
                pos += 2
                x = -e if e < 0 else e
                if x >= 10:
                    buf[pos] = 48 + x // 10
                    pos += 1
                else:
                    buf[pos] = 48
                    pos += 1
                buf[pos] = 48 + x % 10
                pos += 1
        if python[r]:
            pos = row_start
        else:
            buf[pos] = 10
            pos += 1
    offsets[values.shape[0]] = pos
    return pos
