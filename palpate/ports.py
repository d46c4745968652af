"""One palpate process per serial device (base layer): :func:`hold_port` takes an exclusive
``flock`` on a lock file named after the device's real path, holding the pid and the command,
re-entrant within a process; :func:`port_holder` names the process that holds a port."""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import Iterator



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
