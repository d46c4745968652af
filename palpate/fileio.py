"""Writing outputs so that nothing half-written is ever left behind.

- :func:`atomic_write_text` / :func:`atomic_write_bytes`: write a sibling temporary file, fsync,
  then ``os.replace`` it over the target.
- :func:`atomic_output_dir`: a context manager yielding a fresh temporary directory beside the
  target; on success its files are moved into the target directory (created if needed), on an
  exception the temporary directory is removed and the target is untouched.
- :class:`AppendLog`: a line-oriented file appended to and flushed (and fsynced) per record, for
  data collected during a run, so a crash loses nothing already recorded; with ``checked=True``
  each row carries a CRC-32 column (:func:`read_checked_rows` verifies them, a torn last row is
  told apart and :func:`cut_torn_tail` cuts it, keeping its bytes aside).
- :func:`output_lock`: one writer per output directory (stale locks of dead processes taken
  over); :func:`check_output_dir`: an output path checked before anything runs.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import shutil
import tempfile
from pathlib import Path
from typing import Iterator
import zlib


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically, with the permissions ``open`` would give
    (0666 & ~umask)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; a report is for others to read
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


MANIFEST_NAME = ".palpate-outputs"


@contextlib.contextmanager
def atomic_output_dir(target: str | os.PathLike, *, replace: bool = False) -> Iterator[Path]:
    """Yield a temporary directory; on success move its entries into ``target``.

    Entries already in ``target`` with the same names are replaced; others are kept, except with
    ``replace``: then the outputs a previous ``replace`` run listed in ``TARGET/.palpate-outputs``
    that this run did not write are removed (a smaller run over an earlier one leaves no stale
    surface beside its new contacts); files palpate did not write are never touched.
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
    try:
        yield tmp
        target.mkdir(parents=True, exist_ok=True)
        names = sorted(entry.name for entry in tmp.iterdir())
        if replace:
            manifest = target / MANIFEST_NAME
            try:
                before = manifest.read_text(encoding="utf-8").split("\n")
            except (OSError, UnicodeDecodeError):
                before = []
            for name in before:
                stale = target / name
                if not name or name in names or "/" in name or name.startswith("."):
                    continue
                if stale.is_dir() and not stale.is_symlink():
                    shutil.rmtree(stale, ignore_errors=True)
                else:
                    with contextlib.suppress(FileNotFoundError):
                        stale.unlink()
        for name in names:
            entry, dest = tmp / name, target / name
            if dest.is_dir() and not dest.is_symlink():
                shutil.rmtree(dest)
            os.replace(entry, dest)
        if replace:
            atomic_write_text(target / MANIFEST_NAME, "\n".join(names) + "\n")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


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
    from palpate.errors import input_error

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


# -- one writer per output directory --------------------------------------------------------

LOCK_NAME = ".palpate.lock"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


@contextlib.contextmanager
def output_lock(directory: str | os.PathLike, *, tool: str) -> Iterator[Path]:
    """Hold ``DIRECTORY/.palpate.lock`` (the pid and the tool) while writing into it.

    A second writer is refused with :class:`palpate.errors.InputError` naming the holder; a lock
    left by a process that no longer exists (a kill -9, a power loss) is taken over.
    """
    from palpate.errors import input_error

    directory = Path(directory)
    created = []  # the folders made for the lock: removed again if the run wrote nothing
    probe = directory
    while not probe.exists() and probe != probe.parent:
        created.append(probe)
        probe = probe.parent
    directory.mkdir(parents=True, exist_ok=True)
    lock = directory / LOCK_NAME
    for _ in range(3):
        holder: list[str] = []
        try:
            fd = os.open(lock, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            try:
                holder = lock.read_text(encoding="utf-8", errors="replace").split()
                pid = int(holder[0])
            except (OSError, ValueError, IndexError):
                pid = None
            if pid is None:
                # Being written this instant by its creator, or damaged: look again once.
                import time

                time.sleep(0.05)
                try:
                    holder = lock.read_text(encoding="utf-8", errors="replace").split()
                    pid = int(holder[0])
                except (OSError, ValueError, IndexError):
                    pid = -1
            if pid == os.getpid():  # this process holds it already (a library call inside a
                yield lock            # command that locked the directory): nested, not taken
                return
            if pid > 0 and _pid_alive(pid):
                what = " ".join(holder[1:]) if pid > 0 else "another run"
                raise input_error(f"{directory} is being written by process {pid} ({what})",
                                  where="--out",
                                  fix="wait for that run to end or choose another --out") from None
            with contextlib.suppress(FileNotFoundError):  # stale: its process is gone
                os.unlink(lock)
            continue
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(f"{os.getpid()} {tool}\n")
        break
    else:
        raise input_error(f"cannot take the lock {lock}", where="--out",
                          fix="remove the file if no palpate run is using the directory")
    try:
        yield lock
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(lock)
        for folder in created:
            try:
                folder.rmdir()  # only when empty: nothing was written
            except OSError:
                break


def check_output_dir(path: str | os.PathLike, *, where: str = "--out") -> Path:
    """Refuse, before anything runs, an output directory that cannot be written: an existing
    file, a dangling link, a path below a file, a read-only directory."""
    from palpate.errors import input_error

    p = Path(path).expanduser()
    if p.is_symlink() and not p.exists():
        raise input_error(f"{p} is a link to {os.readlink(p)}, which does not exist", where=where,
                          fix="create the link's target or give another directory")
    if p.exists() and not p.is_dir():
        raise input_error(f"{p} is an existing file, not a directory", where=where,
                          fix="give a directory (it is created if needed)")
    probe = p
    while not probe.exists():
        if probe.is_symlink():
            raise input_error(f"{probe} is a dangling link", where=where,
                              fix="give a directory that can be created")
        probe = probe.parent
    if not probe.is_dir():
        raise input_error(f"{probe} is a file, so {p} cannot be created below it", where=where,
                          fix="give a directory that is not below a file")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise input_error(f"{probe} is not writable", where=where,
                          fix="give a directory you can write to")
    return p


def read_user_text(path: str | os.PathLike, *, fix: str, encoding: str = "utf-8") -> str:
    """The text of a file a user named, or an InputError naming the file: unreadable
    (``fix`` says what to pass) or not UTF-8 (the first bad byte named). ``encoding``
    "utf-8-sig" also accepts a byte-order mark."""
    from palpate.errors import input_error

    p = Path(path)
    try:
        return p.read_text(encoding=encoding)
    except OSError as error:
        raise input_error(f"cannot read the file ({error.strerror or error})", where=str(p),
                          fix=fix) from None
    except UnicodeDecodeError as error:
        raise input_error(f"byte {error.start} is not UTF-8 text", where=str(p),
                          fix="save the file as UTF-8 (or ASCII) text") from None
