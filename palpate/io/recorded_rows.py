"""The rows ``palpate deploy`` records, one per probe, flushed as soon as the controller records
it: ``DIR/contacts.csv`` (a contact: line, index, the point and the outward normal in W [m],
its time and settling time [s], its quality) and ``DIR/misses.csv`` (a probe that found
nothing, and why). Every row ends with a CRC-32 check column (palpate.io.append_log), so a
resumed survey tells a whole row from one torn by a crash; ``palpate estimate`` verifies it too.
"""

from __future__ import annotations

import math
from pathlib import Path

from palpate.errors import input_error
from palpate.io.append_log import cut_torn_tail, read_checked_rows
from palpate.io.contacts import contact_values, format_row

CONTACT_HEADER = "line,index,x,y,z,nx,ny,nz,t,settle_s,quality,crc"
# Before issue 25 the rows had no quality (read as "ok"); a directory begun then is resumed in
# its own layout.
LEGACY_CONTACT_HEADER = "line,index,x,y,z,nx,ny,nz,t,settle_s,crc"
MISS_HEADER = "line,index,reason,t,crc"


def contact_header(out: Path) -> str:
    """The contacts.csv header of ``out``: the legacy one when an existing file has it."""
    path = Path(out) / "contacts.csv"
    try:
        with open(path, "rb") as f:
            first = f.readline().rstrip(b"\r\n").decode("utf-8", "replace")
    except OSError:
        return CONTACT_HEADER
    return LEGACY_CONTACT_HEADER if first == LEGACY_CONTACT_HEADER else CONTACT_HEADER


def read_recorded(out: Path, plan=None, *, cut: bool = False
                  ) -> tuple[list[tuple], set[tuple[int, int]]]:
    """Rows of DIR/contacts.csv and the (line, index) of every probe done (contacts, misses).

    Every row is verified by its check column (``palpate.io.append_log.read_checked_rows``). A torn
    last row (a crash while it was written) is not counted: with ``cut`` the file is cut back to
    its last whole row (the torn bytes kept in ``NAME.torn``) so the probe is done again. With
    ``plan``, a row of a probe not in the plan (a foreign row) or a probe recorded twice is
    refused with the row named.
    """
    rows, done = [], {}
    planned = None if plan is None else {(tg.line, tg.index): tg for tg in plan}
    for name, header in (("contacts.csv", contact_header(out)), ("misses.csv", MISS_HEADER)):
        path = out / name
        if not path.exists():
            continue
        checked = read_checked_rows(path, header=header)
        if checked.torn is not None and cut:
            cut_torn_tail(path, checked)
            print(f"deploy: {path} ended in a torn row (the run stopped while writing it); cut "
                  f"it (kept in {path.name}.torn), its probe is done again")
        for number, cells in checked.rows:
            where = f"{path} line {number}"
            try:
                key = (int(cells[0]), int(cells[1]))
            except (ValueError, IndexError):
                raise input_error(f"{','.join(cells)[:60]!r} does not start with line,index",
                                  where=where, fix="remove the damaged row, then resume"
                                  ) from None
            if planned is not None and key not in planned:
                raise input_error(f"probe line {key[0]}, index {key[1]} is not in this survey's "
                                  "plan (a row of another survey?)", where=where,
                                  fix="remove the row, or resume the directory it came from")
            if planned is not None and name == "contacts.csv":
                _check_near_target(cells, planned[key], where)
            if key in done:
                raise input_error(f"probe line {key[0]}, index {key[1]} is recorded twice (also "
                                  f"{done[key]})", where=where,
                                  fix="keep one row per probe, then resume")
            done[key] = where
            if name == "contacts.csv":
                rows.append(tuple(cells))
    return rows, set(done)


#: Farthest a recorded contact point lies from its probe's target in x, y [m]: the pad face
#: (24 mm square, half-diagonal 17 mm) lands centred on the target, so a contact farther away is
#: a row of another survey (another region or grid) written into this directory.
FOREIGN_TOLERANCE_M = 0.03


def _check_near_target(cells, target, where: str) -> None:
    try:
        x, y = float(cells[2]), float(cells[3])
    except (ValueError, IndexError):
        raise input_error(f"{','.join(cells)[:60]!r} has no x, y", where=where,
                          fix="remove the damaged row, then resume") from None
    off = math.hypot(x - target.x, y - target.y)
    if not off <= FOREIGN_TOLERANCE_M:
        raise input_error(f"the contact at ({x:.4f}, {y:.4f}) m lies {off * 1e3:.0f} mm from its "
                          f"probe's target ({target.x:.4f}, {target.y:.4f}) m (a row of another "
                          "survey?)", where=where,
                          fix="remove the row, or resume the directory it came from")


def contact_row(c, legacy: bool = False) -> str:
    """One recorded row (the contacts codec, palpate.io.contacts, without the check column);
    its quality is the controller's (``tainted`` after a safety event of the probe, else
    ``ok``), which ``palpate estimate`` takes as the file's quality column."""
    header = LEGACY_CONTACT_HEADER if legacy else CONTACT_HEADER
    return format_row(contact_values(c, header.split(",")[:-1]))


def miss_row(m) -> str:
    reason = str(m.reason).replace(",", ";").replace("\n", " ")
    return f"{m.line},{m.index},{reason},{m.t:.3f}"


def read_rows(path: Path, header: str) -> list[list[str]]:
    """The verified rows of one recorded file (``[]`` if there is none)."""
    if not Path(path).exists():
        return []
    return [cells for _, cells in read_checked_rows(path, header=header).rows]
