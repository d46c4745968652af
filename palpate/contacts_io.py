"""The contacts CSV codec: ``line,index,x,y,z,nx,ny,nz`` (metres; the pad-face contact point and
outward unit normal, both in frame W), the format ``palpate estimate`` reads and every survey writes.

Other columns (``t``, truth columns) are allowed and ignored by :func:`read_contacts`.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from palpate.errors import input_error

COLUMNS = ("line", "index", "x", "y", "z", "nx", "ny", "nz")
#: Accepted deviation of a normal's length from 1 (rounding in a CSV written to 4 decimals).
UNIT_TOL = 1e-3


def read_contacts(path: str | Path):
    """Parse and check a contacts CSV; returns (p_W, n_W, lines, indices, file_line_numbers)."""
    path = Path(path)
    name = path.name
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as error:
        raise input_error(f"cannot read the file ({error.strerror})", where=str(path),
                          fix="pass an existing CSV file of contacts") from None
    rows = list(csv.reader(text.splitlines()))
    if not rows:
        raise input_error("the file is empty", where=f"{name} line 1",
                          fix="write a header line,index,x,y,z,nx,ny,nz and one row per contact")
    header = [h.strip().lower() for h in rows[0]]
    missing = [c for c in COLUMNS if c not in header]
    if missing:
        raise input_error(f"the header has no column {', '.join(missing)}", where=f"{name} line 1",
                          fix="name the columns line,index,x,y,z,nx,ny,nz (others are ignored)")
    col = {c: header.index(c) for c in COLUMNS}
    p, n, lines, idx, where = [], [], [], [], []
    seen: dict[tuple[int, int], int] = {}
    for number, row in enumerate(rows[1:], start=2):
        if not row or all(not cell.strip() for cell in row):
            continue
        at = f"{name} line {number}"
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
        p.append([values["x"], values["y"], values["z"]])
        n.append(normal / length)
        lines.append(key[0])
        idx.append(key[1])
        where.append(number)
    lines_arr = np.asarray(lines, dtype=int)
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
    return (np.asarray(p, dtype=float).reshape(-1, 3), np.asarray(n, dtype=float).reshape(-1, 3),
            lines_arr, np.asarray(idx, dtype=int), where)
