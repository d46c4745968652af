"""Atomic outputs: all or nothing, readable like an ordinary file."""

import os
import stat

import pytest

from palpate.fileio import atomic_output_dir, atomic_write_text
from palpate.io.append_log import AppendLog


def test_atomic_write_replaces_whole_and_has_ordinary_permissions(tmp_path):
    target = tmp_path / "a" / "x.txt"
    atomic_write_text(target, "one")
    atomic_write_text(target, "two")
    assert target.read_text() == "two"
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE(target.stat().st_mode) == 0o666 & ~mask
    assert [p.name for p in target.parent.iterdir()] == ["x.txt"]  # no temporary left


def test_output_dir_is_untouched_when_the_writer_fails(tmp_path):
    out = tmp_path / "out"
    with atomic_output_dir(out) as d:
        (d / "keep.txt").write_text("first")
    with pytest.raises(RuntimeError):
        with atomic_output_dir(out) as d:
            (d / "keep.txt").write_text("half")
            raise RuntimeError("crash mid-write")
    assert (out / "keep.txt").read_text() == "first"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_append_log_keeps_every_line_written_before_a_crash(tmp_path):
    path = tmp_path / "contacts.csv"
    log = AppendLog(path, header="a,b")
    log.write_line("1,2")
    # No close(): what was written is already on disk.
    assert path.read_text() == "a,b\n1,2\n"
    log.close()
    with AppendLog(path, header="a,b") as again:
        again.write_line("3,4")
    assert path.read_text() == "a,b\n1,2\n3,4\n"


def test_replace_leaves_no_stale_output_of_an_earlier_larger_run(tmp_path):
    out = tmp_path / "out"
    with atomic_output_dir(out, replace=True) as d:
        for name in ("contacts.csv", "surface.obj", "patches.json"):
            (d / name).write_text("first")
        (d / "report").mkdir()
        (d / "report" / "metrics.json").write_text("{}")
    (out / "notes.txt").write_text("mine")  # not palpate's: never touched
    with atomic_output_dir(out, replace=True) as d:  # a smaller run: no surface this time
        (d / "contacts.csv").write_text("second")
    assert sorted(p.name for p in out.iterdir()) == [".palpate-outputs", "contacts.csv",
                                                     "notes.txt"]
    assert (out / "contacts.csv").read_text() == "second"


def hold_lock(out, tool: str):
    """A process holding ``out``'s output lock as ``tool`` until killed (the lock is the kernel's
    flock: a lock file's text alone holds nothing)."""
    import subprocess
    import sys

    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from palpate.outputs import output_lock\n"
         f"with output_lock({str(out)!r}, tool={tool!r}):\n"
         "    print('held', flush=True); time.sleep(60)"], stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "held"
    return holder


def test_one_writer_per_directory_and_stale_locks_are_taken_over(tmp_path):
    import subprocess

    from palpate.errors import InputError
    from palpate.outputs import LOCK_NAME, output_lock

    out = tmp_path / "out"
    with output_lock(out, tool="palpate simulate") as lock:
        assert lock.read_text().split()[0] == str(os.getpid())
        with output_lock(out, tool="palpate estimate"):  # the same process: nested
            pass
        assert lock.exists()
    assert not out.exists()  # the folder it made for the lock, empty: removed again
    out.mkdir()
    # A lock file naming a live process that holds no lock (an unrelated process reusing the
    # pid of a run killed with -9): no lock, taken over (issue 35: it refused the folder forever).
    unrelated = subprocess.Popen(["sleep", "30"])
    try:
        (out / LOCK_NAME).write_text(f"{unrelated.pid} palpate deploy\n")
        with output_lock(out, tool="palpate estimate") as lock:
            assert lock.read_text().split()[0] == str(os.getpid())
    finally:
        unrelated.kill()
        unrelated.wait()
    # Held by another live palpate process: refused with a sentence naming it.
    holder = hold_lock(out, "palpate deploy")
    try:
        with pytest.raises(InputError, match=rf"being written by process {holder.pid} "
                                             r"\(palpate deploy\); wait for that run"):
            with output_lock(out, tool="palpate estimate"):
                pass
    finally:
        holder.kill()
        holder.wait()
    # Its process is gone (a kill -9): the stale lock is taken over.
    with output_lock(out, tool="palpate estimate") as lock:
        assert lock.read_text().split()[0] == str(os.getpid())


def test_two_concurrent_estimates_into_one_directory_one_is_refused(tmp_path):

    from palpate.cli import main
    from palpate.outputs import LOCK_NAME

    csv = tmp_path / "c.csv"
    csv.write_text("line,index,x,y,z,nx,ny,nz\n0,0,0.1,0,0.02,0,0,1\n0,1,0.2,0,0.02,0,0,1\n"
                   "1,0,0.1,0.02,0.02,0,0,1\n1,1,0.2,0.02,0.02,0,0,1\n")
    out = tmp_path / "out"
    out.mkdir()
    holder = hold_lock(out, "palpate estimate")
    try:
        assert main(["estimate", str(csv), "--out", str(out)]) == 2
    finally:
        holder.kill()
        holder.wait()
    assert sorted(p.name for p in out.iterdir()) == [LOCK_NAME]  # nothing written


@pytest.mark.parametrize("kind", ["file", "dangling", "below_file", "read_only"])
def test_output_paths_are_checked_before_anything_runs(tmp_path, kind):
    from palpate.errors import InputError
    from palpate.outputs import check_output_dir

    target = tmp_path / "out"
    if kind == "file":
        target.write_text("x")
        message = "is an existing file"
    elif kind == "dangling":
        target.symlink_to(tmp_path / "nowhere")
        message = "does not exist"
    elif kind == "below_file":
        (tmp_path / "f").write_text("x")
        target = tmp_path / "f" / "out"
        message = "cannot be created below it"
    else:
        (tmp_path / "ro").mkdir(mode=0o555)
        target = tmp_path / "ro" / "out"
        message = "is not writable"
    with pytest.MonkeyPatch.context() as mp:
        if kind == "read_only" and os.geteuid() == 0:  # root may write anywhere: ask as a user
            mp.setattr(os, "access", lambda path, mode: False)
        with pytest.raises(InputError, match=message):
            check_output_dir(target)
    assert not (tmp_path / "ro" / "out").exists()
