"""An output place checked and held before anything runs (base layer: the standard library and
palpate.errors/palpate.fileio only).

- :func:`output_lock`: one writer per output directory (stale locks of dead processes taken
  over); :func:`check_output_dir` / :func:`check_output_file`: an output path checked before
  anything runs (really writable: a file is made and removed there, so an immutable or read-only
  place is found as root too);
- :func:`check_written_by`, :func:`claim_output_dir`: the manifest ``DIR/.palpate-outputs``
  (palpate.fileio) says which command wrote a directory; a directory another kind of command
  wrote (a deploy's recorded data above all) is refused, and so is an output that is, contains or
  lies inside one of the command's inputs."""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import tempfile
from pathlib import Path
from typing import Iterator

from palpate.errors import input_error
from palpate.fileio import output_error, read_manifest, resolved

# -- one writer per output directory --------------------------------------------------------

LOCK_NAME = ".palpate.lock"


_HELD_OUTPUTS: dict[str, int] = {}  # real lock path -> holds by this process (nested calls)


def _holder(fd: int) -> tuple[int, str]:
    """The pid and tool written in a lock file (-1, "" when unreadable or damaged)."""
    try:
        words = os.pread(fd, 256, 0).decode("utf-8", "replace").split()
        return int(words[0]), " ".join(w for w in words[1:] if not w.startswith("start="))
    except (OSError, ValueError, IndexError):
        return -1, ""


def _start_time(pid: int) -> str:
    """The start time of process ``pid`` in clock ticks since boot (/proc/PID/stat field 22),
    "" where unknown: with the pid it names one process, never a later one reusing the pid."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            return f.read().rsplit(b")", 1)[1].split()[19].decode()
    except (OSError, IndexError):
        return ""


@contextlib.contextmanager
def output_lock(directory: str | os.PathLike, *, tool: str) -> Iterator[Path]:
    """Hold ``DIRECTORY/.palpate.lock`` while writing into it: the kernel's ``flock`` on that
    file (the pid, its start time and the tool written in it for the message).

    A second writer is refused with :class:`palpate.errors.InputError` naming the holder. The
    kernel drops the lock when its process ends however it ends (kill -9, a power loss), so a
    lock file left behind, or naming a pid now used by an unrelated process, is no lock: it is
    taken over. Re-entrant within a process (a library call inside a command that locked the
    directory). The lock file and the folders made for it are removed when the block ends.
    """

    directory = Path(directory)
    created = []  # the folders made for the lock: removed again if the run wrote nothing
    probe = directory
    while not probe.exists() and probe != probe.parent:
        created.append(probe)
        probe = probe.parent
    lock = directory / LOCK_NAME
    fix = "wait for that run to end or choose another --out"
    try:
        key = os.path.join(os.path.realpath(directory), LOCK_NAME)
    except OSError:
        key = str(lock)
    if _HELD_OUTPUTS.get(key):
        _HELD_OUTPUTS[key] += 1
        try:
            yield lock
        finally:
            _HELD_OUTPUTS[key] -= 1
        return
    fd = None
    try:
        try:
            directory.mkdir(parents=True, exist_ok=True)
            for _ in range(5):
                fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    pid, what = _holder(fd)
                    os.close(fd)
                    fd = None
                    raise input_error(f"{directory} is being written by process {pid} "
                                      f"({what or 'another palpate run'})", where="--out",
                                      fix=fix) from None
                # The holder before may have removed the file between our open and our flock:
                # then the lock is on a file no one else sees; open the one at the path again.
                try:
                    same = os.fstat(fd).st_ino == os.stat(lock, follow_symlinks=False).st_ino
                except FileNotFoundError:
                    same = False
                if same:
                    break
                os.close(fd)
                fd = None
            else:
                raise input_error(f"cannot take the lock {lock}", where="--out", fix=fix)
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()} start={_start_time(os.getpid())} {tool}\n"
                      .encode("utf-8"), 0)
        except OSError as error:
            if error.errno == errno.EISDIR or (lock.is_dir() and not lock.is_symlink()):
                raise input_error(f"{lock} is a directory, where palpate keeps its lock file",
                                  where="--out", fix=f"remove the directory {lock} (palpate "
                                                     "never makes one) or choose another "
                                                     "--out") from None
            if error.errno == errno.ELOOP:
                raise input_error(f"{lock} is a symbolic link", where="--out",
                                  fix=f"remove the link {lock} or choose another --out") from None
            sentence = output_error(error, lock, kept=False)
            if sentence is not None:
                raise sentence from None
            raise
        _HELD_OUTPUTS[key] = 1
        try:
            yield lock
        finally:
            _HELD_OUTPUTS.pop(key, None)
    finally:
        if fd is not None:
            with contextlib.suppress(OSError):
                os.unlink(lock)  # while still locked: a waiting process opens a new file
            with contextlib.suppress(OSError):
                os.close(fd)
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


#: Longest name of one path component and of a whole path the kernel takes [bytes] (Linux
#: NAME_MAX, PATH_MAX).
NAME_MAX, PATH_MAX = 255, 4096


def user_path(path: str | os.PathLike, *, where: str = "--out") -> Path:
    """``path`` with ``~`` / ``~user`` expanded, or an InputError naming it: a ``~user`` that is
    no user of this machine (it would become a folder named "~user"), no home directory, a
    component longer than NAME_MAX bytes or a path longer than PATH_MAX."""
    text = os.fspath(path)
    if text.startswith("~"):
        head = text[1:].split("/", 1)[0]
        try:
            expanded = Path(text).expanduser()
        except RuntimeError:
            expanded = None
        if expanded is None or str(expanded).startswith("~"):
            who = f"user {head!r}" if head else "the home directory"
            raise input_error(f"{text!r}: {who} is not known on this machine", where=where,
                              fix="write the directory out in full (e.g. /home/NAME/...)")
        text = str(expanded)
    raw = os.fsencode(text)
    if len(raw) >= PATH_MAX:
        raise input_error(f"the path is {len(raw)} bytes long, above the limit of {PATH_MAX - 1}",
                          where=where, fix="give a shorter path")
    for part in raw.split(b"/"):
        if len(part) > NAME_MAX:
            shown = os.fsdecode(part[:40]) + "..."
            raise input_error(f"the name {shown!r} is {len(part)} bytes long, above the "
                              f"filesystem's limit of {NAME_MAX}", where=where,
                              fix=f"give names of at most {NAME_MAX} bytes")
    return Path(text)


def owned_ancestor(path: str | os.PathLike) -> tuple[Path, str] | None:
    """The nearest directory strictly above ``path`` (resolved) that holds a palpate command's
    outputs (its manifest, or an older directory's files), with that command; None when no
    directory above it does."""
    real = resolved(path)
    for above in real.parents:
        try:
            owner = _recorded_by(above)
        except OSError:  # an unreadable directory above: nothing can be said of it
            owner = None
        if owner:
            return above, owner
    return None


def check_not_inside_outputs(path: str | os.PathLike, *, command: str | None = None,
                             where: str = "--out") -> None:
    """Refuse an output that lies inside another command's output directory at any depth (a
    deploy's ``streams/`` or ``report/``, a simulate's ``streams/``): writing there would
    replace or mix with what that command recorded. The sentence names the owner."""
    hit = owned_ancestor(path)
    if hit is None:
        return
    above, owner = hit
    manifest = read_manifest(above) or {}
    when = f", {manifest['time']}" if manifest.get("time") else ""
    precious = " (data recorded on the arm)" if owner == "palpate deploy" else ""
    who = f"`{command}`" if command else "this command"
    raise input_error(f"{path} lies inside {above}, which holds the outputs of `{owner}`{when}"
                      f"{precious}; {who} would write into them", where=where,
                      fix=f"give a place outside {above}")


def check_output_dir(path: str | os.PathLike, *, where: str = "--out",
                     command: str | None = None) -> Path:
    """Refuse, before anything runs, an output directory that cannot be written: an existing
    file, a dangling link, a path below a file, a read-only or immutable directory, a place
    inside another command's outputs (:func:`check_not_inside_outputs`)."""
    p = user_path(path, where=where)
    if p.is_symlink() and not p.exists():
        raise input_error(f"{p} is a link to {os.readlink(p)}, which does not exist", where=where,
                          fix="create the link's target or give another directory")
    if p.exists() and not p.is_dir():
        raise input_error(f"{p} is an existing file, not a directory", where=where,
                          fix="give a directory (it is created if needed)")
    check_not_inside_outputs(p, command=command, where=where)
    _existing_ancestor(p, where)
    return p


def check_output_file(path: str | os.PathLike, *, where: str = "--out", inputs=(),
                      suffix: str | None = None, command: str | None = None) -> Path:
    """Refuse, before anything runs, an output file that cannot be written or must not be: a
    directory, a device or a terminal, a place that is not writable, one of the command's
    ``inputs`` (or a file inside an input directory), a file another palpate command recorded
    (its directory's manifest lists it, e.g. a deploy's contacts.csv), a file anywhere inside
    another command's output directory (a deploy's ``streams/arm.csv``). Returns the path."""
    p = user_path(path, where=where) if str(path) != "" else Path("")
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
    check_not_inside_outputs(p, command=command, where=where)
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


def recorded_by(directory: str | os.PathLike) -> str | None:
    """The command that wrote ``directory`` (its manifest, else its files), None if none."""
    return _recorded_by(Path(directory))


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
COMPATIBLE = {"palpate deploy": {"palpate deploy"},
              "palpate texture record": {"palpate texture generate"},
              "palpate texture generate": {"palpate texture record"}}


def check_written_by(directory: str | os.PathLike, command: str, *,
                     where: str = "--out") -> None:
    """Refuse ``directory`` when another kind of command wrote it (its manifest, or for an
    older directory its files): a simulate over a deploy would replace the arm's recorded
    contacts."""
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
    p = check_output_dir(path, where=where, command=command)
    check_not_an_input(p, inputs, where=where)
    check_written_by(p, command, where=where)
    return p
