"""The contacts CSV codec: ``line,index,x,y,z,nx,ny,nz`` (metres; the pad-face contact point and
outward unit normal, both in frame W), the format ``palpate estimate`` reads and every survey
writes.

Other columns (``t``, truth columns) are allowed and ignored by :func:`read_contacts`; an
optional ``quality`` column (``ok``, ``edge``, ``bridged``, ``tainted``; docs/surface.md) is read
with ``quality=True`` (``ok`` where the file has none). A last
column ``crc`` (``palpate deploy``'s recorded rows, :func:`palpate.io.append_log.with_crc`) is
verified on every row: a torn or changed row is refused with its line number.
"""

from __future__ import annotations

import csv
import math
import warnings
from pathlib import Path

import numpy as np

from palpate.errors import input_error
from palpate.fileio import read_user_text
from palpate.io.append_log import CRC_COLUMN, row_is_whole

COLUMNS = ("line", "index", "x", "y", "z", "nx", "ny", "nz")
#: Most rows read (about 20 MB of text; the thesis patches estimate 10,000 in 0.1 s; the GP's own,
#: lower limit is palpate.app.estimate.MAX_GP_CONTACTS).
MAX_CONTACTS = 200_000
#: Largest |x|, |y|, |z| of a contact [m]: far beyond the arm's reach, so a unit mistake.
MAX_COORDINATE_M = 10.0
#: Contacts spread less than this in x and y are "at one point" [m].
MIN_SPREAD_M = 1e-6
#: A normal with a smaller z component is horizontal or inward (warned about, not refused).
MIN_NORMAL_Z = 0.1


class ContactsWarning(UserWarning):
    """A contacts file that can be read but looks wrong (named rows)."""
#: Accepted deviation of a normal's length from 1 (rounding in a CSV written to 4 decimals).
UNIT_TOL = 1e-3


#: The optional column of a contact's quality class (palpate.systems.contact_quality); a file
#: without it (written before issue 25, or by hand) reads as every contact ``ok``.
QUALITY_COLUMN = "quality"


def read_contacts(path: str | Path, *, grid: bool = True, quality: bool = False):
    """Parse and check a contacts CSV; returns (p_W, n_W, lines, indices, file_line_numbers),
    and with ``quality=True`` also the quality class of each contact (N,) (column
    ``quality``; ``ok`` for every contact of a file without it).

    ``grid``: the contacts must form survey lines (at least 2 lines of 2 or more points, none
    of a single point), as the thesis patches need. With ``grid=False`` any line structure or
    none is accepted (an adaptive survey's scattered probes), given at least 3 contacts whose
    (x, y) do not all lie on one straight line (a surface needs an area)."""
    path = Path(path)
    name = path.name
    text = read_user_text(path, fix="pass an existing CSV file of contacts",
                          encoding="utf-8-sig")
    raw = text.splitlines()
    rows = list(csv.reader(raw))
    if not rows:
        raise input_error("the file is empty", where=f"{name} line 1",
                          fix="write a header line,index,x,y,z,nx,ny,nz and one row per contact")
    header = [h.strip().lower() for h in rows[0]]
    missing = [c for c in COLUMNS if c not in header]
    if missing:
        raise input_error(f"the header has no column {', '.join(missing)}", where=f"{name} line 1",
                          fix="name the columns line,index,x,y,z,nx,ny,nz (others are ignored)")
    col = {c: header.index(c) for c in COLUMNS}
    checked = header[-1] == CRC_COLUMN  # palpate deploy's rows carry a CRC-32 check column
    if len(rows) - 1 > MAX_CONTACTS:
        raise input_error(f"{len(rows) - 1} rows, above the limit of {MAX_CONTACTS} contacts",
                          where=name, fix=f"estimate a part of the survey (at most "
                                          f"{MAX_CONTACTS} rows), or thin the contacts")
    qcol = header.index(QUALITY_COLUMN) if QUALITY_COLUMN in header else None
    p, n, lines, idx, where, qual = [], [], [], [], [], []
    seen: dict[tuple[int, int], int] = {}
    for number, row in enumerate(rows[1:], start=2):
        if not row or all(not cell.strip() for cell in row):
            continue
        at = f"{name} line {number}"
        if checked and not row_is_whole(raw[number - 1]):
            torn = number == len(rows) and not text.endswith(("\n", "\r"))
            raise input_error(
                "the row is incomplete (the recording stopped while writing it)" if torn else
                "the row fails its check column (crc): it was changed after it was recorded",
                where=at, fix="continue the survey with `palpate deploy --resume DIR` (it cuts "
                              "a torn last row and probes it again), or delete that row")
        if len(row) < len(header):
            raise input_error(f"{len(row)} fields, the header has {len(header)}", where=at,
                              fix="give every row a value in every column")
        values = {}
        for c in COLUMNS:
            cell = row[col[c]].strip()
            try:
                values[c] = int(cell) if c in ("line", "index") else float(cell)
            except ValueError:
                kind = "an integer" if c in ("line", "index") else "a number"
                raise input_error(f"{c} is {cell!r}, not {kind}", where=at,
                                  fix=f"write {c} as {kind}") from None
            if c not in ("line", "index") and not math.isfinite(values[c]):
                raise input_error(f"{c} is {cell}", where=at,
                                  fix="give finite numbers (metres for x,y,z; a unit normal)")
            if c in ("x", "y", "z") and abs(values[c]) > MAX_COORDINATE_M:
                raise input_error(f"{c} is {cell} m, beyond {MAX_COORDINATE_M:g} m of the arm's "
                                  "base", where=at,
                                  fix="give positions in metres in the base frame W (the arm "
                                      "reaches about 0.4 m)")
        if values["line"] < 0 or values["index"] < 0:
            raise input_error(f"line {values['line']}, index {values['index']} is negative",
                              where=at, fix="number lines and indices from 0")
        normal = np.array([values["nx"], values["ny"], values["nz"]])
        length = float(np.linalg.norm(normal))
        if length < 1e-9:
            raise input_error("the normal (nx, ny, nz) is zero", where=at,
                              fix="give the outward unit surface normal of the contact")
        if abs(length - 1.0) > UNIT_TOL:
            raise input_error(f"the normal has length {length:.6g}, not 1", where=at,
                              fix="give a unit normal (nx^2 + ny^2 + nz^2 = 1)")
        key = (values["line"], values["index"])
        if key in seen:
            raise input_error(f"contact line {key[0]}, index {key[1]} also on line {seen[key]}",
                              where=at, fix="keep one row per probe (line, index)")
        seen[key] = number
        if qcol is not None:
            from palpate.systems.contact_quality import check_quality

            qual.append(check_quality(row[qcol], f"{at}, column {QUALITY_COLUMN}"))
        else:
            qual.append("ok")
        p.append([values["x"], values["y"], values["z"]])
        n.append(normal / length)
        lines.append(key[0])
        idx.append(key[1])
        where.append(number)
    if len(p) >= 2 and np.ptp(np.asarray(p)[:, :2], axis=0).max() < MIN_SPREAD_M:
        raise input_error(f"all {len(p)} contacts are at one (x, y) = ({p[0][0]:.6g}, "
                          f"{p[0][1]:.6g}) m", where=name,
                          fix="record contacts spread over the surface (a survey grid)")
    facing = [w for w, nn in zip(where, n) if nn[2] < MIN_NORMAL_Z]
    if facing:
        shown = ", ".join(str(w) for w in facing[:10]) + (" ..." if len(facing) > 10 else "")
        warnings.warn(f"{name}: {len(facing)} contact normal(s) are horizontal or point down "
                      f"(nz < {MIN_NORMAL_Z:g}) on line(s) {shown}: a surface seen from above "
                      "has upward normals; check the frame (W, z up) and the normals' sign",
                      ContactsWarning, stacklevel=2)
    lines_arr = np.asarray(lines, dtype=int)
    if not grid:
        xy = np.asarray(p, dtype=float).reshape(-1, 3)[:, :2]
        if len(xy) < 3 or np.linalg.matrix_rank(xy - xy.mean(axis=0), tol=1e-6) < 2:
            raise input_error(f"{len(xy)} contact(s) whose (x, y) span no area",
                              where=f"{name} line {len(rows)}",
                              fix="record at least 3 contacts not all on one straight line")
        out = (np.asarray(p, dtype=float).reshape(-1, 3),
               np.asarray(n, dtype=float).reshape(-1, 3), lines_arr,
               np.asarray(idx, dtype=int), where)
        return out + (np.asarray(qual, dtype=str),) if quality else out
    counts = {a: int(np.sum(lines_arr == a)) for a in sorted(set(lines))}
    for a, count in counts.items():
        if count == 1:
            number = where[lines.index(a)]
            raise input_error(f"survey line {a} has a single point", where=f"{name} line {number}",
                              fix="probe at least 2 points per line, or remove the row")
    if sum(1 for c in counts.values() if c >= 2) < 2:
        raise input_error(f"{len(counts)} survey line(s) of 2 or more points; need 2",
                          where=f"{name} line {len(rows)}",
                          fix="record at least 2 lines of 2 points each")
    out = (np.asarray(p, dtype=float).reshape(-1, 3), np.asarray(n, dtype=float).reshape(-1, 3),
           lines_arr, np.asarray(idx, dtype=int), where)
    return out + (np.asarray(qual, dtype=str),) if quality else out
