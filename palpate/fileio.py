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
  over); :func:`check_output_dir` / :func:`check_output_file`: an output path checked before
  anything runs (really writable: a file is made and removed there, so an immutable or read-only
  place is found as root too);
- the manifest ``DIR/.palpate-outputs`` (JSON: command, palpate version, time, outputs) says
  which command wrote a directory; :func:`claim_output_dir` refuses, before anything runs, a
  directory another kind of command wrote (a deploy's recorded data above all) and an output
  that is, contains or lies inside one of the command's inputs;
- :func:`hold_port`: one palpate process per serial device (an exclusive ``flock`` on a lock
  file named after the device's real path, holding the pid), re-entrant within a process.

Every output lands on the target's own filesystem: the path is resolved (symlinks followed)
first and the temporary file or directory is made beside (or inside) the resolved target, so
``os.replace`` never crosses a device. A full disk or an unwritable place is an
:class:`palpate.errors.InputError` naming the path, and the previous outputs stay as they were.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import json
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Iterator
import zlib


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def resolved(path: str | os.PathLike) -> Path:
    """``path`` with ``~`` expanded and every symlink of its existing part followed: where the
    data really lands (a link to another filesystem, a mount point)."""
    return Path(os.path.realpath(os.path.expanduser(os.fspath(path))))


#: errno values of an output that cannot be written for a reason outside palpate (the user's
#: disk, permissions, a read-only or immutable place): a sentence, never an internal error.
_USER_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS, errno.EACCES, errno.EPERM,
                errno.EXDEV, errno.ENAMETOOLONG, errno.ENOTDIR, errno.EISDIR, errno.EMLINK}


def output_error(error: OSError, path, *, kept: bool = True):
    """The :class:`palpate.errors.InputError` for an OSError met writing ``path`` when its cause
    is the user's (disk full, unwritable, read-only), else None (a bug: re-raise it)."""
    from palpate.errors import input_error

    if not isinstance(error, OSError) or error.errno not in _USER_ERRNOS:
        return None
    what = {errno.ENOSPC: "the disk is full", errno.EDQUOT: "the disk quota is exceeded",
            errno.EFBIG: "the file is too large for the filesystem",
            errno.EROFS: "the filesystem is read-only"}.get(
        error.errno, f"it cannot be written ({error.strerror or error})")
    tail = "; the previous outputs there are unchanged" if kept else ""
    fix = ("free space on that disk or give an --out on another one" if error.errno in
           (errno.ENOSPC, errno.EDQUOT, errno.EFBIG) else "give a place you can write to")
    import re

    public = re.sub(r"/\.palpate-tmp\.[^/]+", "", str(path))  # the output, not its temporary
    return input_error(f"{what}{tail}", where=public, fix=fix)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically, with the permissions ``open`` would give
    (0666 & ~umask). A symlink is followed (the file behind it is replaced, on its own
    filesystem); a full disk or an unwritable place raises InputError, the old file intact."""
    path = resolved(path)
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; a report is for others to read
        os.replace(tmp, path)
    except BaseException as error:
        if tmp is not None:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
        sentence = output_error(error, path) if isinstance(error, OSError) else None
        if sentence is not None:
            raise sentence from None
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


MANIFEST_NAME = ".palpate-outputs"
_TMP_PREFIX = ".palpate-tmp."


def _version() -> str:
    try:
        from palpate import __version__
    except ImportError:  # pragma: no cover - the package is always importable here
        return "unknown"
    return str(__version__)


def read_manifest(directory: str | os.PathLike) -> dict | None:
    """The manifest of ``directory`` ({"command", "version", "time", "outputs"}), None when it
    has none. An older plain list of names gives ``command`` None."""
    path = Path(directory) / MANIFEST_NAME
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return None
    try:
        data = json.loads(text)
    except ValueError:
        data = None
    if isinstance(data, dict):
        outputs = data.get("outputs")
        data["outputs"] = [str(n) for n in outputs] if isinstance(outputs, list) else []
        data["command"] = data.get("command") if isinstance(data.get("command"), str) else None
        return data
    return {"command": None, "version": None, "time": None,
            "outputs": [n for n in text.split("\n") if n]}


def manifest_text(command: str | None, outputs) -> str:
    """The manifest's JSON text: what wrote the directory, with which version, when, and the
    outputs it wrote."""
    return json.dumps({"command": command, "version": _version(),
                       "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                       "pid": os.getpid(), "outputs": sorted(set(outputs))}, indent=1) + "\n"


def write_manifest(directory: str | os.PathLike, command: str, outputs=()) -> None:
    """Write (atomically) the manifest of ``directory``, keeping the outputs listed before."""
    before = read_manifest(directory)
    names = set(outputs) | set(before["outputs"] if before else [])
    atomic_write_text(Path(directory) / MANIFEST_NAME, manifest_text(command, names))


@contextlib.contextmanager
def atomic_output_dir(target: str | os.PathLike, *, replace: bool = False,
                      command: str | None = None) -> Iterator[Path]:
    """Yield a temporary directory; on success move its entries into ``target``.

    Entries already in ``target`` with the same names are replaced; others are kept, except with
    ``replace``: then the outputs an earlier run listed in ``TARGET/.palpate-outputs`` that this
    run did not write are removed (a smaller run over an earlier one leaves no stale surface
    beside its new contacts); files palpate did not write are never touched. ``command`` (e.g.
    "palpate simulate") is recorded in the manifest with the version and the time.

    The target is resolved first (symlinks followed) and the temporary directory is made inside
    it, so every move stays on the target's own filesystem (a link to another disk, a mount
    point). The move is all or nothing: replaced entries are set aside first and put back if a
    move fails. Any error, a full disk included, leaves the previous outputs as they were and
    removes the temporary directory (a signal handled as an exception too: palpate.cli).
    """
    target = resolved(target)
    made = []
    probe = target
    while not probe.exists() and probe != probe.parent:
        made.append(probe)
        probe = probe.parent
    try:
        target.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=_TMP_PREFIX, dir=target))
    except OSError as error:
        sentence = output_error(error, target, kept=False)
        if sentence is not None:
            raise sentence from None
        raise
    committed = False
    try:
        try:
            yield tmp
            _commit(tmp, target, replace=replace, command=command)
            committed = True
        except OSError as error:
            sentence = output_error(error, target)
            if sentence is not None:
                raise sentence from None
            raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        if not committed:
            for folder in made:  # created for this run, which wrote nothing: removed again
                try:
                    folder.rmdir()
                except OSError:
                    break


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()


def _commit(tmp: Path, target: Path, *, replace: bool, command: str | None) -> None:
    names = sorted(entry.name for entry in tmp.iterdir())
    before = read_manifest(target)
    stale = []
    if replace and before is not None:
        stale = [n for n in before["outputs"] if n and n not in names and "/" not in n
                 and not n.startswith(".") and (target / n).exists()]
    if command is not None or replace:
        listed = set(names) | (set(before["outputs"]) - set(stale) if before and not replace
                               else set())
        (tmp / MANIFEST_NAME).write_text(manifest_text(
            command if command is not None else (before or {}).get("command"), listed),
            encoding="utf-8")
        names = sorted(set(names) | {MANIFEST_NAME})
    aside = Path(tempfile.mkdtemp(prefix=_TMP_PREFIX + "old.", dir=target))
    try:  # the finally: removed whatever ends the commit (a signal is raised only once)
        moved_aside, moved_in = [], []
        try:
            for name in names:
                dest = target / name
                if dest.exists() or dest.is_symlink():
                    os.replace(dest, aside / name)
                    moved_aside.append(name)
                os.replace(tmp / name, dest)
                moved_in.append(name)
        except BaseException:
            for name in reversed(moved_in):  # all or nothing: the previous outputs come back
                with contextlib.suppress(OSError):
                    os.replace(target / name, tmp / name)
            for name in reversed(moved_aside):
                with contextlib.suppress(OSError):
                    os.replace(aside / name, target / name)
            raise
        for name in stale:
            with contextlib.suppress(OSError):
                os.replace(target / name, aside / f"stale.{name}")
    finally:
        shutil.rmtree(aside, ignore_errors=True)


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


def _writable(directory: Path) -> str | None:
    """None when a file can be made in ``directory`` (made and removed again: ``os.access``
    says yes to root in an immutable or read-only place), else why not."""
    if not os.access(directory, os.W_OK | os.X_OK):
        return "permission denied"
    try:
        fd, name = tempfile.mkstemp(prefix=".palpate-probe.", dir=directory)
    except OSError as error:
        return error.strerror or str(error)
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(name)
    return None


def _existing_ancestor(p: Path, where: str) -> Path:
    from palpate.errors import input_error

    probe = p
    while not probe.exists():
        if probe.is_symlink():
            raise input_error(f"{probe} is a dangling link", where=where,
                              fix="give a directory that can be created")
        probe = probe.parent
    if not probe.is_dir():
        raise input_error(f"{probe} is a file, so {p} cannot be created below it", where=where,
                          fix="give a directory that is not below a file")
    why = _writable(probe)
    if why is not None:
        raise input_error(f"{probe} is not writable ({why})", where=where,
                          fix="give a directory you can write to")
    return probe


def check_output_dir(path: str | os.PathLike, *, where: str = "--out") -> Path:
    """Refuse, before anything runs, an output directory that cannot be written: an existing
    file, a dangling link, a path below a file, a read-only or immutable directory."""
    from palpate.errors import input_error

    p = Path(path).expanduser()
    if p.is_symlink() and not p.exists():
        raise input_error(f"{p} is a link to {os.readlink(p)}, which does not exist", where=where,
                          fix="create the link's target or give another directory")
    if p.exists() and not p.is_dir():
        raise input_error(f"{p} is an existing file, not a directory", where=where,
                          fix="give a directory (it is created if needed)")
    _existing_ancestor(p, where)
    return p


def check_output_file(path: str | os.PathLike, *, where: str = "--out", inputs=(),
                      suffix: str | None = None) -> Path:
    """Refuse, before anything runs, an output file that cannot be written or must not be: a
    directory, a device or a terminal, a place that is not writable, one of the command's
    ``inputs`` (or a file inside an input directory), a file another palpate command recorded
    (its directory's manifest lists it, e.g. a deploy's contacts.csv). Returns the path."""
    from palpate.errors import input_error

    p = Path(path).expanduser()
    if str(path) == "" or p.name in ("", ".", ".."):
        raise input_error(f"{str(path)!r} is not a file name", where=where,
                          fix="give a file name" + (f" ending in {suffix}" if suffix else ""))
    if p.is_symlink() and not p.exists():
        raise input_error(f"{p} is a link to {os.readlink(p)}, which does not exist", where=where,
                          fix="create the link's target or give another file")
    real = resolved(p)
    if real.is_dir():
        raise input_error(f"{p} is a directory", where=where,
                          fix="give a file name" + (f" ending in {suffix}" if suffix else "")
                              + f", e.g. {p / ('out' + (suffix or ''))}")
    if real.exists() and not real.is_file():
        raise input_error(f"{p} is not a regular file (a device, a terminal or a pipe)",
                          where=where, fix="give the name of a file to write")
    check_not_an_input(real, inputs, where=where)
    owner = read_manifest(real.parent) or {}
    recorded = _recorded_by(real.parent)
    if real.exists() and (real.name in owner.get("outputs", []) and owner.get("command")
                          or (recorded and real.name in RECORDED_FILES)):
        raise input_error(f"{p} is an output of `{owner.get('command') or recorded}` in "
                          f"{real.parent}; writing there would replace it", where=where,
                          fix="give a file outside that output directory")
    if real.exists():
        if not os.access(real, os.W_OK):
            raise input_error(f"{p} is not writable", where=where,
                              fix="give a file you can write to")
    _existing_ancestor(real.parent, where)
    return p


def _inside(a: Path, b: Path) -> bool:
    """True when ``a`` is ``b`` or lies below it."""
    return a == b or b in a.parents


def check_not_an_input(out: str | os.PathLike, inputs, *, where: str = "--out") -> None:
    """Refuse an output path that is one of ``inputs``, lies inside an input directory or
    contains an input: writing it would replace what is being read."""
    from palpate.errors import input_error

    o = resolved(out)
    for given in inputs:
        if given is None or str(given) == "":
            continue
        i = resolved(given)
        if o == i or (i.is_dir() and _inside(o, i)):
            raise input_error(f"{out} is {'' if o == i else 'inside '}the input {given}",
                              where=where, fix="write to another place; the input would be "
                                               "replaced by what is computed from it")
        if _inside(i, o) and o.exists():
            raise input_error(f"{out} contains the input {given}", where=where,
                              fix="write to another directory; the input would be replaced "
                                  "by what is computed from it")


#: Files that hold measurements: never replaced by a command other than the one that recorded
#: them.
RECORDED_FILES = ("contacts.csv", "misses.csv", "deploy.json", "scenario.yaml", "survey.mcap")

#: What a directory without a manifest (written before manifests existed) holds, recognized by
#: its files: the first match names the command that wrote it.
_SIGNATURES = (("palpate deploy", ("deploy.json",)),
               ("palpate deploy", ("scenario.yaml", "contacts.csv")),
               ("palpate simulate", ("report/metrics.json",)),
               ("palpate texture", ("report/texture.json",)),
               ("palpate sweep", ("results.csv", "spec.yaml")),
               ("palpate estimate", ("summary.json", "patches.json")))


def _recorded_by(directory: Path) -> str | None:
    """The command a directory's files say wrote it (manifest first, then the signatures)."""
    manifest = read_manifest(directory)
    if manifest is not None and manifest.get("command"):
        return manifest["command"]
    for command, files in _SIGNATURES:
        if all((directory / f).exists() for f in files):
            return command
    return None


#: Commands whose outputs another command may write over (the same kind of output). A deploy's
#: directory takes its own estimate (``palpate deploy`` writes surface.obj through estimate).
COMPATIBLE = {"palpate deploy": {"palpate deploy"}}


def check_written_by(directory: str | os.PathLike, command: str, *,
                     where: str = "--out") -> None:
    """Refuse ``directory`` when another kind of command wrote it (its manifest, or for an
    older directory its files): a simulate over a deploy would replace the arm's recorded
    contacts."""
    from palpate.errors import input_error

    d = resolved(directory)
    if not d.is_dir():
        return
    owner = _recorded_by(d)
    if owner is None or owner == command or command in COMPATIBLE.get(owner, ()):
        return
    manifest = read_manifest(d) or {}
    when = f", {manifest['time']}" if manifest.get("time") else ""
    precious = " (data recorded on the arm)" if owner == "palpate deploy" else ""
    raise input_error(f"{directory} holds the outputs of `{owner}`{when}{precious}; `{command}` "
                      "would replace them", where=where,
                      fix="give a new or empty directory for this command's outputs")


def claim_output_dir(path: str | os.PathLike, *, command: str, inputs=(),
                     where: str = "--out") -> Path:
    """Every check of an output directory before anything runs: writable
    (:func:`check_output_dir`), not an input nor inside or around one
    (:func:`check_not_an_input`), not written by another kind of command
    (:func:`check_written_by`). Returns the path."""
    p = check_output_dir(path, where=where)
    check_not_an_input(p, inputs, where=where)
    check_written_by(p, command, where=where)
    return p


# -- one palpate process per serial device -------------------------------------------------

_HELD_PORTS: dict[str, list[int]] = {}  # real device path -> [lock file descriptor, holds]


def port_lock_dir() -> Path:
    """Where the device locks live: ``$PALPATE_PORT_LOCKS`` or ``<tmp>/palpate-ports``."""
    return Path(os.environ.get("PALPATE_PORT_LOCKS")
                or Path(tempfile.gettempdir()) / "palpate-ports")


def _port_lock_file(key: str) -> Path:
    folder = port_lock_dir()
    if not folder.is_dir():
        folder.mkdir(parents=True, exist_ok=True)
        with contextlib.suppress(OSError):
            os.chmod(folder, 0o1777)  # every user's palpate locks its devices here
    return folder / (key.strip("/").replace("/", "_") + ".lock")


def port_holder(port: str) -> int | None:
    """The pid of the palpate process holding ``port`` (another process), or None."""
    import fcntl

    key = os.path.realpath(port)
    if key in _HELD_PORTS:
        return os.getpid()
    path = _port_lock_file(key)
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                return int(os.pread(fd, 64, 0).split()[0])
            except (ValueError, IndexError, OSError):
                return -1
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)


def acquire_port(port: str, *, what: str = "the port") -> str:
    """Take ``port`` for this process (re-entrant: count the holds). Another palpate process
    holding it: :class:`palpate.errors.SafetyStop` "PORT is in use by palpate (pid N)". The
    kernel drops the lock when the process ends, however it ends (kill -9 included)."""
    import fcntl

    from palpate.errors import SafetyStop

    key = os.path.realpath(port)
    if key in _HELD_PORTS:
        _HELD_PORTS[key][1] += 1
        return key
    if not _is_serial_device(key):
        return key  # a missing path (its open fails, named) or /dev/null: nothing to share
    try:
        path = _port_lock_file(key)
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError:
        return key  # no place for locks (read-only /tmp): the device is opened unguarded
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        try:
            holder = os.pread(fd, 128, 0).decode("utf-8", "replace").split()
            pid = int(holder[0])
            tool = " ".join(holder[1:])
        except (ValueError, IndexError, OSError):
            pid, tool = -1, ""
        os.close(fd)
        running = f" running `{tool}`" if tool else ""
        raise SafetyStop(f"{port} is in use by palpate (pid {pid}){running}; {what} serves one "
                         "process at a time: wait for that run to end (or stop it) and try "
                         "again") from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()} {_tool_name()}\n".encode("utf-8"), 0)
    _HELD_PORTS[key] = [fd, 1]
    return key


def _is_serial_device(path: str) -> bool:
    """A character device that can be a serial port (not /dev/null and its kin)."""
    import stat

    if path in ("/dev/null", "/dev/zero", "/dev/full", "/dev/random", "/dev/urandom"):
        return False
    try:
        return stat.S_ISCHR(os.stat(path).st_mode)
    except OSError:
        return False


def release_port(port: str) -> None:
    """Give back one hold of ``port`` (the lock goes with the last)."""
    import fcntl

    key = os.path.realpath(port)
    held = _HELD_PORTS.get(key)
    if held is None:
        return
    held[1] -= 1
    if held[1] > 0:
        return
    del _HELD_PORTS[key]
    with contextlib.suppress(OSError):
        os.ftruncate(held[0], 0)
        fcntl.flock(held[0], fcntl.LOCK_UN)
    with contextlib.suppress(OSError):
        os.close(held[0])


@contextlib.contextmanager
def hold_port(*ports: str, what: str = "the port") -> Iterator[None]:
    """Hold every one of ``ports`` for the block (a whole deploy: preflight, lift-off, survey,
    with no gap another process could use)."""
    taken = []
    try:
        for port in ports:
            if port:
                acquire_port(port, what=what)
                taken.append(port)
        yield
    finally:
        for port in reversed(taken):
            release_port(port)


def _tool_name() -> str:
    import sys

    args = [a for a in sys.argv[1:3] if not a.startswith("-")]
    return " ".join(["palpate", *args])[:80]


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
