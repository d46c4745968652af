"""One palpate process per serial device (base layer): :func:`hold_port` takes an exclusive
``flock`` on a lock file named after the device's real path, holding the pid and the command,
re-entrant within a process; :func:`port_holder` names the process that holds a port.

The lock files live in one place fixed for the whole machine, whatever the environment
(``TMPDIR``, ``PALPATE_PORT_LOCKS`` or anything else a user sets cannot move them): the system's
lock directory ``/run/lock/palpate-ports`` (``/var/lock`` where ``/run/lock`` is missing). Where
neither can be written, the lock is the kernel's ``flock`` on the device node itself (opened
without becoming the controlling terminal), which every palpate process meets too."""

from __future__ import annotations

import contextlib
import fcntl
import os
import stat
import sys
from pathlib import Path
from typing import Iterator

from palpate.errors import SafetyStop

# -- one palpate process per serial device -------------------------------------------------

_HELD_PORTS: dict[str, list] = {}  # real device path -> [descriptor, holds, is a lock file]

#: The system's lock directories, first usable one wins (FHS: /run/lock, formerly /var/lock).
SYSTEM_LOCK_DIRS = ("/run/lock", "/var/lock")


def port_lock_dir() -> Path | None:
    """Where the device locks live: ``<system lock dir>/palpate-ports`` (made world-writable
    and sticky like /tmp, so every user's palpate locks there), or None when no system lock
    directory can be written (then the device node itself is locked). Independent of the
    environment, so two processes always agree."""
    for base in SYSTEM_LOCK_DIRS:
        folder = Path(base) / "palpate-ports"
        if folder.is_dir() and os.access(folder, os.W_OK | os.X_OK):
            return folder
        if Path(base).is_dir() and os.access(base, os.W_OK | os.X_OK):
            try:
                folder.mkdir(exist_ok=True)
                os.chmod(folder, 0o1777)  # every user's palpate locks its devices here
            except OSError:
                continue
            return folder
    return None


def _port_lock_file(key: str) -> Path | None:
    folder = port_lock_dir()
    if folder is None:
        return None
    return folder / (key.strip("/").replace("/", "_") + ".lock")


def _open_device(key: str) -> tuple[int, bool]:
    return os.open(key, os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK), False


def _open_lock(key: str, *, create: bool) -> tuple[int, bool]:
    """A descriptor to flock for the device ``key`` and whether it is a lock file (which holds
    the holder's pid and command) rather than the device node."""
    path = _port_lock_file(key)
    if path is None:
        return _open_device(key)
    return os.open(path, (os.O_RDWR | os.O_CREAT) if create else os.O_RDONLY, 0o666), True


def _holder_of(fd: int, is_file: bool) -> list[str]:
    if not is_file:
        return []  # the device node's own lock: its data are the device's, never read here
    try:
        return os.pread(fd, 128, 0).decode("utf-8", "replace").split()
    except OSError:
        return []


def port_holder(port: str) -> int | None:
    """The pid of the palpate process holding ``port`` (another process), or None."""
    key = os.path.realpath(port)
    if key in _HELD_PORTS:
        return os.getpid()
    try:
        fd, is_file = _open_lock(key, create=False)
    except OSError:
        return None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                return int(_holder_of(fd, is_file)[0])
            except (ValueError, IndexError):
                return -1
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)


def acquire_port(port: str, *, what: str = "the port") -> str:
    """Take ``port`` for this process (re-entrant: count the holds). Another palpate process
    holding it: :class:`palpate.errors.SafetyStop` "PORT is in use by palpate (pid N)". The
    kernel drops the lock when the process ends, however it ends (kill -9 included)."""

    key = os.path.realpath(port)
    if key in _HELD_PORTS:
        _HELD_PORTS[key][1] += 1
        return key
    if not _is_serial_device(key):
        return key  # a missing path (its open fails, named) or /dev/null: nothing to share
    try:
        fd, is_file = _open_lock(key, create=True)
    except OSError:
        try:  # a lock file that cannot be made: the device node itself
            fd, is_file = _open_device(key)
        except OSError:
            return key  # the device cannot be opened either: its own open fails, named
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        try:
            holder = _holder_of(fd, is_file)
            pid = int(holder[0])
            tool = " ".join(holder[1:])
        except (ValueError, IndexError, OSError):
            pid, tool = -1, ""
        os.close(fd)
        running = f" running `{tool}`" if tool else ""
        raise SafetyStop(f"{port} is in use by palpate (pid {pid}){running}; {what} serves one "
                         "process at a time: wait for that run to end (or stop it) and try "
                         "again") from None
    if is_file:
        with contextlib.suppress(OSError):
            os.fchmod(fd, 0o666)  # another user's palpate opens the same file (umask aside)
        with contextlib.suppress(OSError):
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()} {_tool_name()}\n".encode("utf-8"), 0)
    _HELD_PORTS[key] = [fd, 1, is_file]
    return key


def _is_serial_device(path: str) -> bool:
    """A character device that can be a serial port (not /dev/null and its kin)."""
    if path in ("/dev/null", "/dev/zero", "/dev/full", "/dev/random", "/dev/urandom"):
        return False
    try:
        return stat.S_ISCHR(os.stat(path).st_mode)
    except OSError:
        return False


def release_port(port: str) -> None:
    """Give back one hold of ``port`` (the lock goes with the last)."""
    key = os.path.realpath(port)
    held = _HELD_PORTS.get(key)
    if held is None:
        return
    held[1] -= 1
    if held[1] > 0:
        return
    del _HELD_PORTS[key]
    with contextlib.suppress(OSError):
        if held[2]:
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
    args = [a for a in sys.argv[1:3] if not a.startswith("-")]
    return " ".join(["palpate", *args])[:80]
