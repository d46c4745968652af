"""The contacts CSV codec: ``line,index,x,y,z,nx,ny,nz`` (metres; the pad-face contact point and
outward unit normal, both in frame W), the format ``palpate estimate`` reads and every survey
writes: the one reader (:func:`read_contacts`, :func:`read_columns`) and the one writer
(:func:`format_row`, :func:`contacts_text`, :func:`write_contacts`) of ``palpate simulate``
(with the simulator's truth columns), ``palpate deploy`` (its CRC'd append log,
palpate.io.recorded_rows) and the benchmarks. One number format, :data:`NUMBER_FORMAT`.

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
from palpate.fileio import atomic_write_text, read_user_text
from palpate.io.append_log import CRC_COLUMN, row_is_whole
from palpate.systems.contact_quality import check_quality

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


#: Every number of every contacts file: 9 significant digits (a nanometre at the arm's reach,
#: a float32's round trip), ``nan`` for an unknown value.
NUMBER_FORMAT = ".9g"


def format_value(value) -> str:
    """One cell: an int as itself, a string as itself (no comma), a float in
    :data:`NUMBER_FORMAT` (``nan`` when not finite)."""
    if isinstance(value, (bool, np.bool_)):
        return str(int(value))
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, str):
        if "," in value or "\n" in value:
            raise ValueError(f"contacts cell {value!r} has a comma or a line break")
        return value
    v = float(value)
    return f"{v:{NUMBER_FORMAT}}" if math.isfinite(v) else "nan"


def format_row(values) -> str:
    """One contacts row (no line end) of the cells ``values`` (:func:`format_value`)."""
    return ",".join(format_value(v) for v in values)


def contact_values(c, columns) -> list:
    """The cells of contact ``c`` (a :class:`palpate.systems.contact.Contact`) for ``columns``:
    line, index, x..nz, t, settle_s, quality from the record; any other column from
    ``c``'s attribute of that name (NaN when it has none)."""
    p, n = np.asarray(c.p_W, float).reshape(3), np.asarray(c.n_W, float).reshape(3)
    known = {"line": int(c.line), "index": int(c.index), "x": p[0], "y": p[1], "z": p[2],
             "nx": n[0], "ny": n[1], "nz": n[2], "t": getattr(c, "t", float("nan")),
             "settle_s": getattr(c, "settle_s", float("nan")),
             "quality": str(getattr(c, "quality", "ok"))}
    return [known[k] if k in known else getattr(c, k, float("nan")) for k in columns]


def contacts_text(columns, rows) -> str:
    """A whole contacts CSV: the header ``columns`` (starting with :data:`COLUMNS`) and one
    line per row of cells (:func:`format_row`)."""
    columns = tuple(columns)
    if columns[:len(COLUMNS)] != COLUMNS:
        raise ValueError(f"contacts columns {columns} do not start with {COLUMNS}")
    lines = [",".join(columns)]
    for row in rows:
        row = list(row)
        if len(row) != len(columns):
            raise ValueError(f"a contacts row of {len(row)} cells for {len(columns)} columns")
        lines.append(format_row(row))
    return "\n".join(lines) + "\n"


def write_contacts(path, columns, rows) -> Path:
    """Write :func:`contacts_text` to ``path`` atomically (palpate.fileio); returns the path."""
    path = Path(path)
    atomic_write_text(path, contacts_text(columns, rows))
    return path


def has_column(path, name: str) -> bool:
    """True when the header of the contacts CSV ``path`` names the column ``name``."""
    text = read_user_text(Path(path), fix="pass an existing CSV file of contacts",
                          encoding="utf-8-sig")
    first = next(csv.reader(text.splitlines()[:1]), [])
    return name.strip().lower() in [h.strip().lower() for h in first]


def read_columns(path, names) -> dict:
    """The extra columns ``names`` of a contacts CSV as arrays, in file order (truth columns,
    ``t``, ``settle_s``...): floats where every cell is a number or ``nan``, else strings; a
    column the file does not have is left out (every one is optional). The file is checked by
    :func:`read_contacts` first (rows are those it keeps)."""
    path = Path(path)
    read_contacts(path, grid=False)
    text = read_user_text(path, fix="pass an existing CSV file of contacts",
                          encoding="utf-8-sig")
    rows = [r for r in csv.reader(text.splitlines()) if r and any(c.strip() for c in r)]
    header = [h.strip().lower() for h in rows[0]]
    out = {}
    for name in names:
        if name not in header:
            continue
        k = header.index(name)
        cells = [r[k].strip() for r in rows[1:]]
        try:
            out[name] = np.array([float(v) for v in cells], float)
        except ValueError:
            out[name] = np.array(cells, dtype=str)
    return out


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
