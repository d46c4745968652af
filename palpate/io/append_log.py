"""Recorded data as it is collected: :class:`AppendLog` appends text lines flushed and fsynced
per record (a crash loses nothing already recorded); with ``checked=True`` each row carries a
CRC-32 column that :func:`read_checked_rows` verifies, telling a torn last row apart, and
:func:`cut_torn_tail` cuts it, keeping its bytes aside."""

from __future__ import annotations

import dataclasses
import os
import zlib
from pathlib import Path

from palpate.errors import input_error


class AppendLog:
    """Append text lines to a file, flushed and fsynced after every :meth:`write_line`."""

    def __init__(self, path: str | os.PathLike, header: str | None = None, *,
                 checked: bool = False):
        """``checked``: every row gets a check column (:func:`with_crc`; the header names it
        ``crc``), so a reader can tell a whole row from one torn by a crash."""
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.checked = checked
        fresh = not self.path.exists() or self.path.stat().st_size == 0
        self._file = open(self.path, "a", encoding="utf-8")
        if fresh and header is not None:
            self._write(header)

    def write_line(self, line: str) -> None:
        line = line.rstrip("\n")
        self._write(with_crc(line) if self.checked else line)

    def _write(self, line: str) -> None:
        self._file.write(line + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> "AppendLog":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# -- verifiable rows ----------------------------------------------------------------------
# A recorded row ends with ",crc": 8 hex digits of the CRC-32 (zlib) of the row's text before that
# comma. A crash mid-write leaves at most the last row torn (rows are appended and fsynced one at
# a time); every row can be checked on its own, so a torn or damaged row is never taken as data.

CRC_COLUMN = "crc"


def row_crc(text: str) -> str:
    """The check column of a row whose other cells are ``text``: CRC-32 as 8 lowercase hex."""
    return f"{zlib.crc32(text.encode('utf-8')) & 0xFFFFFFFF:08x}"


def with_crc(text: str) -> str:
    """``text`` followed by its check column."""
    return f"{text},{row_crc(text)}"


def row_is_whole(line: str) -> bool:
    """True when ``line`` (without its newline) ends with the check column of its own text."""
    body, sep, crc = line.rpartition(",")
    return bool(sep) and crc == row_crc(body)


@dataclasses.dataclass
class CheckedRows:
    """The rows of a checked log: ``header`` (cells), ``rows`` [(file line number, cells without
    the check column)], ``torn``: the text of an incomplete last row (a crash mid-write), if any,
    and ``whole_bytes``: the length of the file up to the last whole row."""

    header: list[str]
    rows: list[tuple[int, list[str]]]
    torn: str | None
    whole_bytes: int


def read_checked_rows(path: str | os.PathLike, *, header: str) -> CheckedRows:
    """Read a log written with :class:`AppendLog` (``checked=True``), verifying every row.

    A last row that is incomplete (no newline, or its check column does not match) is reported
    as ``torn``, not returned. A damaged row before the last one, a foreign header or a file that
    is not UTF-8 raises :class:`palpate.errors.InputError` naming the file and line.
    """
    path = Path(path)
    data = path.read_bytes()
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as error:
        # Only the torn tail may be cut mid-character: decode up to the last newline.
        cut = data.rfind(b"\n", 0, error.start) + 1
        if data.find(b"\n", error.start) != -1:
            raise input_error(f"byte {error.start} is not UTF-8 text", where=str(path),
                              fix="this is not a palpate log; restore it or choose another "
                                  "directory") from None
        text = data[:cut].decode("utf-8") + "\ufffd"
    parts = text.split("\n")
    tail = parts.pop()  # the text after the last newline: "" when the last row is whole
    if not parts and not tail:
        return CheckedRows(header=header.split(","), rows=[], torn=None, whole_bytes=0)
    if not parts:  # only a torn header
        return CheckedRows(header=header.split(","), rows=[], torn=tail, whole_bytes=0)
    first = parts[0].strip()
    if first != header:
        raise input_error(f"the header is {first[:80]!r}, not {header!r}", where=f"{path} line 1",
                          fix="this file was not written by this version of palpate deploy; "
                              "choose another directory")
    rows: list[tuple[int, list[str]]] = []
    whole = len(parts[0].encode("utf-8")) + 1
    torn = tail or None
    for number, line in enumerate(parts[1:], start=2):
        last = number == len(parts) and not tail
        if not line.strip():
            whole += len(line.encode("utf-8")) + 1
            continue
        if not row_is_whole(line):
            if last:
                torn = line
                break
            raise input_error(f"the row {line[:80]!r} fails its check column (damaged after "
                              "it was written)", where=f"{path} line {number}",
                              fix="restore the file from a copy, or delete that row and resume "
                                  "to probe it again")
        rows.append((number, line.rpartition(",")[0].split(",")))
        whole += len(line.encode("utf-8")) + 1
    return CheckedRows(header=header.split(","), rows=rows, torn=torn, whole_bytes=whole)


def cut_torn_tail(path: str | os.PathLike, checked: CheckedRows) -> str | None:
    """Cut ``path`` back to its last whole row; the torn bytes are kept, appended to
    ``PATH.torn`` (nothing recorded is thrown away). Returns the torn text or None."""
    path = Path(path)
    size = path.stat().st_size
    if size <= checked.whole_bytes:
        return None
    with open(path, "r+b") as f:
        f.seek(checked.whole_bytes)
        torn = f.read()
        with open(path.with_name(path.name + ".torn"), "ab") as keep:
            keep.write(torn + b"\n")
            keep.flush()
            os.fsync(keep.fileno())
        f.truncate(checked.whole_bytes)
        f.flush()
        os.fsync(f.fileno())
    return torn.decode("utf-8", errors="replace")
