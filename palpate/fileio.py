"""Writing outputs so that nothing half-written is ever left behind.

- :func:`atomic_write_text` / :func:`atomic_write_bytes`: write a sibling temporary file, fsync,
  then ``os.replace`` it over the target.
- :func:`atomic_output_dir`: a context manager yielding a fresh temporary directory beside the
  target; on success its files are moved into the target directory (created if needed), on an
  exception the temporary directory is removed and the target is untouched.
- the manifest ``DIR/.palpate-outputs`` (JSON: command, palpate version, time, outputs) says
  which command wrote a directory (palpate.outputs checks it before a run);
- :func:`read_user_text`: a file a user named, or an InputError naming it.

Beside it in the base: palpate.outputs (an output place checked and locked before a run),
palpate.ports (one process per serial device); recorded rows are palpate.io.append_log.

Every output lands on the target's own filesystem: the path is resolved (symlinks followed)
first and the temporary file or directory is made beside (or inside) the resolved target, so
``os.replace`` never crosses a device. A full disk or an unwritable place is an
:class:`palpate.errors.InputError` naming the path, and the previous outputs stay as they were.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import re
import shutil
import stat
import tempfile
import threading
import time
from pathlib import Path
from typing import Iterator

from palpate import __version__
from palpate.errors import StopSignal, input_error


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
    if not isinstance(error, OSError) or error.errno not in _USER_ERRNOS:
        return None
    what = {errno.ENOSPC: "the disk is full", errno.EDQUOT: "the disk quota is exceeded",
            errno.EFBIG: "the file is too large for the filesystem",
            errno.EROFS: "the filesystem is read-only"}.get(
        error.errno, f"it cannot be written ({error.strerror or error})")
    tail = "; the previous outputs there are unchanged" if kept else ""
    fix = ("free space on that disk or give an --out on another one" if error.errno in
           (errno.ENOSPC, errno.EDQUOT, errno.EFBIG) else "give a place you can write to")

    public = re.sub(r"/\.palpate-tmp\.[^/]+", "", str(path))  # the output, not its temporary
    return input_error(f"{what}{tail}", where=public, fix=fix)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically, with the permissions ``open`` would give
    (0666 & ~umask). A symlink is followed (the file behind it is replaced, on its own
    filesystem); a full disk or an unwritable place raises InputError, the old file intact."""
    path = resolved(path)
    tmp = None
    held = _hold_stop_signals()  # a signal before tmp is known would leave it: raised below
    try:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        finally:
            _release_stop_signals(held)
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


_DEFERRAL = {"depth": 0, "pending": None}


def _hold_stop_signals() -> bool:
    """Hold a stop signal (SIGTERM, SIGHUP: palpate.cli's handler) that arrives from here until
    :func:`_release_stop_signals`, which raises it: code that makes or removes a temporary runs
    whole, and the release sits inside the ``try`` whose ``finally`` removes it. Python runs
    signal handlers in the main thread only, so only the main thread holds (returns False
    elsewhere). A mask of the OS signal would not do: another thread may take the signal."""
    if threading.current_thread() is not threading.main_thread():
        return False
    _DEFERRAL["depth"] += 1
    return True


def _release_stop_signals(held: bool) -> None:
    if not held:
        return
    _DEFERRAL["depth"] -= 1
    if _DEFERRAL["depth"] == 0 and _DEFERRAL["pending"] is not None:
        signum, _DEFERRAL["pending"] = _DEFERRAL["pending"], None
        raise StopSignal(signum)


def defer_stop(signum: int) -> bool:
    """For the stop handler (palpate.cli): True when a temporary is being made or removed; the
    stop is then raised as :class:`palpate.errors.StopSignal` as soon as that is done."""
    if _DEFERRAL["depth"] > 0:
        _DEFERRAL["pending"] = signum
        return True
    return False


@contextlib.contextmanager
def _stop_signals_held():
    held = _hold_stop_signals()
    try:
        yield
    finally:
        _release_stop_signals(held)


def _version() -> str:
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
    tmp: Path | None = None
    committed = False
    # A stop signal between making the temporary directory and the try that removes it would
    # leave it behind: signals wait until the try below is entered (then raise inside it).
    held = _hold_stop_signals()
    try:
        try:
            target.mkdir(parents=True, exist_ok=True)
            tmp = Path(tempfile.mkdtemp(prefix=_TMP_PREFIX, dir=target))
        except OSError as error:
            sentence = output_error(error, target, kept=False)
            if sentence is not None:
                raise sentence from None
            raise
        finally:
            _release_stop_signals(held)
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
        with _stop_signals_held():  # the clean-up runs whole; a signal meanwhile raises after it
            if tmp is not None:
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
    aside: Path | None = None
    held = _hold_stop_signals()
    try:  # the finally: removed whatever ends the commit (a signal is raised only once)
        try:
            aside = Path(tempfile.mkdtemp(prefix=_TMP_PREFIX + "old.", dir=target))
        finally:
            _release_stop_signals(held)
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
        if aside is not None:
            with _stop_signals_held():
                shutil.rmtree(aside, ignore_errors=True)


#: Largest text file a user may name [bytes] (a scenario, a spec, 100,000 contacts are a few
#: MB): read whole into memory, so a larger one is refused before it is read.
MAX_USER_TEXT_BYTES = 256 * 1024 * 1024


def check_user_file(path: str | os.PathLike, *, fix: str,
                    max_bytes: int = MAX_USER_TEXT_BYTES) -> int:
    """The size of a file a user named for reading, or an InputError naming it: missing, a
    directory, a named pipe, a device or a socket (reading one would wait forever or never end),
    or larger than ``max_bytes``. ``os.stat`` does not open the file, so a pipe never blocks."""

    p = Path(path)
    try:
        st = os.stat(p)
    except OSError as error:
        raise input_error(f"cannot read the file ({error.strerror or error})", where=str(p),
                          fix=fix) from None
    if stat.S_ISDIR(st.st_mode):
        raise input_error("is a directory, not a file", where=str(p), fix=fix)
    if not stat.S_ISREG(st.st_mode):
        kind = ("a named pipe" if stat.S_ISFIFO(st.st_mode) else
                "a socket" if stat.S_ISSOCK(st.st_mode) else "a device")
        raise input_error(f"is {kind}, not a regular file (reading it could wait forever)",
                          where=str(p), fix=fix + " (save the data to a file first)")
    if st.st_size > max_bytes:
        raise input_error(f"is {st.st_size} bytes, above the limit of {max_bytes} bytes",
                          where=str(p), fix="give a smaller file (split the data)")
    return st.st_size


def read_user_text(path: str | os.PathLike, *, fix: str, encoding: str = "utf-8",
                   max_bytes: int = MAX_USER_TEXT_BYTES) -> str:
    """The text of a file a user named, or an InputError naming the file: unreadable, not a
    regular file (a named pipe is refused, not waited on), larger than ``max_bytes`` (``fix``
    says what to pass) or not UTF-8 (the first bad byte named). ``encoding`` "utf-8-sig" also
    accepts a byte-order mark."""
    p = Path(path)
    check_user_file(p, fix=fix, max_bytes=max_bytes)
    try:
        return p.read_text(encoding=encoding)
    except OSError as error:
        raise input_error(f"cannot read the file ({error.strerror or error})", where=str(p),
                          fix=fix) from None
    except UnicodeDecodeError as error:
        raise input_error(f"byte {error.start} is not UTF-8 text", where=str(p),
                          fix="save the file as UTF-8 (or ASCII) text") from None
