"""Issue 24: no command replaces recorded data; outputs land on any filesystem, all or nothing;
a full disk or an unwritable place is a sentence before or instead of lost work; a signal
unwinds like Ctrl-C (temporary outputs removed).

Property-based (hypothesis) beside tests/test_robustness.py, plus one test per case of the
issue's adversarial pass. A real second filesystem (a 2 MB tmpfs) when this process may mount
one; otherwise, and always in addition, a simulated one (``os.replace`` raising EXDEV across a
fake device boundary, writes raising ENOSPC).
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from palpate.cli import EXIT_BUG
from palpate.errors import InputError
from palpate.fileio import MANIFEST_NAME, atomic_output_dir, atomic_write_text, read_manifest
from palpate.outputs import check_not_an_input, claim_output_dir

SETTINGS = settings(max_examples=40, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture,
                                           HealthCheck.too_slow])


def fresh(tmp_path: Path) -> Path:
    import tempfile

    return Path(tempfile.mkdtemp(dir=tmp_path))


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file below ``folder`` (relative path -> bytes), the manifest included."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


def write_tree(folder: Path, files: dict[str, bytes]) -> None:
    for name, data in files.items():
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).write_bytes(data)


NAMES = st.sampled_from(["contacts.csv", "surface.obj", "report/metrics.json", "streams/arm.csv",
                         "streams/imu.csv", "summary.json"])
TREES = st.dictionaries(NAMES, st.binary(max_size=64), min_size=1, max_size=5)


# -- all or nothing ----------------------------------------------------------------------------

@SETTINGS
@given(old=TREES, new=TREES, fail_at=st.integers(0, 12), replace=st.booleans())
def test_a_failed_move_leaves_the_previous_outputs_exactly(tmp_path, old, new, fail_at,
                                                           replace):
    """os.replace failing at any one move of the commit (a full disk, a yanked drive): the
    directory is exactly what it was, and no temporary directory is left."""
    out = fresh(tmp_path) / "out"
    with atomic_output_dir(out, replace=True, command="palpate simulate") as tmp:
        write_tree(tmp, old)
    before = snapshot(out)
    calls = [0]
    real = os.replace

    def flaky(src, dst):
        calls[0] += 1
        if calls[0] == fail_at + 1:
            raise OSError(errno.EIO, "Input/output error")
        return real(src, dst)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(os, "replace", flaky)
        try:
            with atomic_output_dir(out, replace=replace, command="palpate simulate") as tmp:
                write_tree(tmp, new)
            failed = False
        except OSError:
            failed = True
    after = snapshot(out)
    if failed:
        assert after == before
    else:
        for name, data in new.items():
            assert after[name] == data
    assert not [p for p in out.iterdir() if p.name.startswith(".palpate-tmp")]


@SETTINGS
@given(old=TREES, new=TREES, after_bytes=st.integers(0, 200))
def test_a_full_disk_is_a_sentence_and_keeps_the_previous_outputs(tmp_path, old, new,
                                                                  after_bytes):
    """Writes raising ENOSPC after some bytes: InputError naming the disk, the old outputs
    exactly as they were, nothing temporary left."""
    out = fresh(tmp_path) / "out"
    with atomic_output_dir(out, command="palpate simulate") as tmp:
        write_tree(tmp, old)
    before = snapshot(out)
    budget = [after_bytes]

    def write_tree_until_full(folder):
        for name, data in new.items():
            if len(data) > budget[0]:
                raise OSError(errno.ENOSPC, "No space left on device")
            budget[0] -= len(data)
            write_tree(folder, {name: data})

    try:
        with atomic_output_dir(out, command="palpate simulate") as tmp:
            write_tree_until_full(tmp)
        full = False
    except InputError as error:
        full = True
        assert "the disk is full" in str(error) and "previous outputs there are unchanged" in \
            str(error)
    if full:
        assert snapshot(out) == before
    assert not [p for p in out.iterdir() if p.name.startswith(".palpate-tmp")]


def _fake_devices(monkeypatch, other: Path) -> None:
    """``os.replace`` across ``other`` (a second 'filesystem') and the rest raises EXDEV, as
    rename(2) does between devices."""
    real = os.replace
    other = other.resolve()

    def dev(path) -> int:
        p = Path(os.path.realpath(path))
        return 2 if p == other or other in p.parents else 1

    def replace(src, dst):
        if dev(src) != dev(Path(dst).parent if not Path(dst).exists() else dst) \
                and dev(src) != dev(Path(dst).parent):
            raise OSError(errno.EXDEV, "Invalid cross-device link")
        return real(src, dst)

    monkeypatch.setattr(os, "replace", replace)


@pytest.mark.parametrize("how", ["link", "link_to_mount_point", "mount_point"])
def test_outputs_through_a_link_or_onto_a_mount_point_land_on_that_filesystem(tmp_path,
                                                                            monkeypatch, how):
    other = tmp_path / "other_fs"
    other.mkdir()
    _fake_devices(monkeypatch, other)
    target = {"link": other / "x", "link_to_mount_point": other, "mount_point": other}[how]
    given_path = target
    if how.startswith("link"):
        given_path = tmp_path / "link"
        given_path.symlink_to(target)
    for run in ("first", "second"):
        with atomic_output_dir(given_path, replace=True, command="palpate simulate") as tmp:
            (tmp / "contacts.csv").write_text(run)
            (tmp / "streams").mkdir()
            (tmp / "streams" / "arm.csv").write_text(run)
        atomic_write_text(Path(given_path) / "report.txt", run)
    assert (target / "contacts.csv").read_text() == "second"
    assert (target / "streams" / "arm.csv").read_text() == "second"
    assert (target / "report.txt").read_text() == "second"
    if how.startswith("link"):
        assert (tmp_path / "link").is_symlink()  # the link is followed, not replaced
    hidden = [p for p in tmp_path.rglob(".*") if p.name != MANIFEST_NAME]
    assert hidden == [] and (target / MANIFEST_NAME).is_file()


@contextlib.contextmanager
def tmpfs(path: Path, size: str = "2m"):
    """A real second filesystem, or skip (no mount rights: the simulated tests still run)."""
    path.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                          capture_output=True)
    if done.returncode != 0:
        pytest.skip("cannot mount a tmpfs here (not root): the simulated EXDEV/ENOSPC cover it")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


def test_a_real_second_filesystem_through_a_link_and_a_full_disk(tmp_path):
    with tmpfs(tmp_path / "fs") as fs:
        link = tmp_path / "link"
        link.symlink_to(fs / "x")
        with atomic_output_dir(link, replace=True, command="palpate simulate") as tmp:
            (tmp / "contacts.csv").write_text("kept\n")
        assert (fs / "x" / "contacts.csv").read_text() == "kept\n"
        with atomic_output_dir(fs, command="palpate simulate") as tmp:  # the mount point
            (tmp / "a.txt").write_text("a")
        before = snapshot(fs / "x")
        with pytest.raises(InputError, match="the disk is full"):
            with atomic_output_dir(link, replace=True, command="palpate simulate") as tmp:
                (tmp / "contacts.csv").write_bytes(b"x" * 3_000_000)  # beyond 2 MB
        assert snapshot(fs / "x") == before
        assert sorted(p.name for p in (fs / "x").iterdir()) == [MANIFEST_NAME, "contacts.csv"]


# -- inputs and other commands' directories ----------------------------------------------------

@SETTINGS
@given(relation=st.sampled_from(["same", "inside", "contains", "sibling", "file_in_dir"]),
       input_is_dir=st.booleans(), through_link=st.booleans())
def test_an_out_that_is_contains_or_lies_inside_an_input_is_refused(tmp_path, relation,
                                                                    input_is_dir, through_link):
    base = fresh(tmp_path)
    inp = base / "in"
    if input_is_dir:
        (inp / "B").mkdir(parents=True)
        (inp / "B" / "one.csv").write_text("t\n")
    else:
        inp.parent.mkdir(parents=True, exist_ok=True)
        inp.write_text("t\n")
    out = {"same": inp, "inside": inp / "B" / "x", "contains": base, "sibling": base / "other",
           "file_in_dir": inp / "B" / "one.csv"}[relation]
    if through_link:
        (base / "alias").symlink_to(base)
        out = base / "alias" / out.relative_to(base)
    overlaps = relation in ("same", "contains") or (relation in ("inside", "file_in_dir")
                                                    and input_is_dir)
    if relation in ("inside", "file_in_dir") and not input_is_dir:
        return  # no such path below a file
    try:
        check_not_an_input(out, [inp])
        refused = False
    except InputError as error:
        refused = True
        assert "input" in str(error)
    assert refused == overlaps


COMMANDS = st.sampled_from(["palpate simulate", "palpate deploy", "palpate estimate",
                            "palpate texture", "palpate sweep"])


@SETTINGS
@given(writer=COMMANDS, claimer=COMMANDS, legacy=st.booleans())
def test_a_directory_written_by_another_kind_of_command_is_refused(tmp_path, writer, claimer,
                                                                   legacy):
    """A manifest (or, for a directory of an older palpate, its files) names the writer; only
    the same kind of command may write there again."""
    out = fresh(tmp_path) / "d"
    out.mkdir()
    if legacy:  # before manifests: recognized by the files each command leaves
        files = {"palpate deploy": ["deploy.json", "contacts.csv"],
                 "palpate simulate": ["report/metrics.json", "contacts.csv"],
                 "palpate texture": ["report/texture.json"],
                 "palpate sweep": ["results.csv", "spec.yaml"],
                 "palpate estimate": ["summary.json", "patches.json"]}[writer]
        write_tree(out, {f: b"x" for f in files})
    else:
        with atomic_output_dir(out, command=writer) as tmp:
            (tmp / "contacts.csv").write_text("x")
        assert read_manifest(out)["command"] == writer
    before = snapshot(out)
    try:
        claim_output_dir(out, command=claimer)
        refused = False
    except InputError as error:
        refused = True
        assert f"holds the outputs of `{writer}`" in str(error)
        if writer == "palpate deploy":
            assert "data recorded on the arm" in str(error)
    assert refused == (writer != claimer)
    assert snapshot(out) == before


def test_the_manifest_names_command_version_and_time(tmp_path):
    from palpate import __version__

    out = tmp_path / "o"
    with atomic_output_dir(out, command="palpate texture") as tmp:
        (tmp / "report").mkdir()
    m = json.loads((out / MANIFEST_NAME).read_text())
    assert m["command"] == "palpate texture" and m["version"] == __version__
    assert m["time"].endswith("Z") and m["outputs"] == ["report"]


# -- the commands: every output checked before any work; a sentence, never exit 70 -------------

def call(argv):
    """``palpate ARGV`` in a fresh interpreter: (status, stderr). A subprocess: the signal and
    lock state of this test process stay out of it."""
    done = subprocess.run([sys.executable, "-m", "palpate", *argv], capture_output=True,
                          text=True, timeout=300)
    return done.returncode, done.stderr


CONTACTS = "line,index,x,y,z,nx,ny,nz\n" + "".join(
    f"{a},{b},{0.14 + 0.01 * b},{0.01 * a},0.03,0,0,1\n" for a in (0, 1) for b in (0, 1))


def _survey_dirs(tmp_path: Path) -> dict[str, Path]:
    """A deploy directory and a simulate directory as their commands leave them."""
    deploy = tmp_path / "deploy"
    with atomic_output_dir(deploy, command="palpate deploy") as tmp:
        (tmp / "contacts.csv").write_text(CONTACTS)
        (tmp / "deploy.json").write_text("{}")
        (tmp / "streams").mkdir()
        (tmp / "streams" / "arm.csv").write_text("t_s\n0\n")
    sim = tmp_path / "sim"
    with atomic_output_dir(sim, command="palpate simulate") as tmp:
        (tmp / "contacts.csv").write_text(CONTACTS)
        (tmp / "report").mkdir()
        (tmp / "report" / "metrics.json").write_text('{"surface_name": "curved_ramp"}')
        (tmp / "streams").mkdir()
        (tmp / "streams" / "arm.csv").write_text("t_s\n0\n")
    rec = tmp_path / "set" / "B"
    rec.mkdir(parents=True)
    (rec / "one_recording.csv").write_text("t_s,pressure_kPa\n0,101\n")
    return {"deploy": deploy, "sim": sim, "set": tmp_path / "set"}


CASES = [
    # issue item 1: simulate over a deploy directory
    (["simulate", "--grid", "2x2", "--out", "{deploy}"], "holds the outputs of `palpate deploy`"),
    (["estimate", "{deploy}/contacts.csv", "--out", "{deploy}"], "contains the input"),
    (["estimate", "{deploy}/contacts.csv", "--out", "{tmp}/sim_alias"],
     "holds the outputs of `palpate simulate`"),
    # item 2: an output over its own input
    (["calibrate", "pad", "{sim}/contacts.csv", "--surface", "sphere_cap", "--out",
      "{sim}/contacts.csv"], "is the input"),
    (["texture", "train", "{set}", "--out", "{set}/B/one_recording.csv"], "is inside the input"),
    # item 3: texture into the survey it reads
    (["texture", "--survey", "{sim}", "--texture", "C", "--out", "{sim}"], "is the input"),
    (["texture", "--survey", "{sim}", "--texture", "C", "--out", "{deploy}"],
     "holds the outputs of `palpate deploy`"),
    # item 6: outputs that cannot be written, refused before any work
    (["calibrate", "--simulated", "--out", "/proc/palpate/cal.yaml"], "is not writable"),
    (["calibrate", "--simulated", "--out", "{tmp}"], "is a directory"),
    (["calibrate", "pad", "{sim}/contacts.csv", "--surface", "sphere_cap", "--out", "{tmp}"],
     "is a directory"),
    (["module", "check", "--sensor-port", "/dev/null", "--plot", "{tmp}"], "is a directory"),
    (["module", "check", "--sensor-port", "/dev/null", "--plot", "/dev/null"],
     "not a regular file"),
    (["module", "check", "--sensor-port", "/dev/null", "--plot", "/proc/palpate/m.png"],
     "is not writable"),
    (["texture", "classify", "{tmp}/list.json", "{set}/B/one_recording.csv"],
     "holds list [], not a model"),
    (["simulate", "--grid", "2x2", "--out", "/proc/palpate/sim"], "is not writable"),
    (["sweep", "{tmp}/spec.yaml", "--out", "{tmp}/spec.yaml"], "is an existing file"),
]


@pytest.mark.slow
@pytest.mark.parametrize("argv, message", CASES, ids=[" ".join(c[0][:2]) + f" #{i}"
                                                        for i, c in enumerate(CASES)])
def test_each_case_of_the_issue_is_a_sentence_before_any_work(tmp_path, argv, message):
    dirs = _survey_dirs(tmp_path)
    (tmp_path / "sim_alias").symlink_to(dirs["sim"])
    (tmp_path / "list.json").write_text("[]")
    (tmp_path / "spec.yaml").write_text("grids: [2x2]\n")
    before = {k: snapshot(v) for k, v in dirs.items()}
    rc, err = call([a.format(tmp=tmp_path, **dirs) for a in argv])
    assert rc == 2 and rc != EXIT_BUG, err
    assert message in err and "Traceback" not in err, err
    assert {k: snapshot(v) for k, v in dirs.items()} == before  # nothing replaced


# -- signals -----------------------------------------------------------------------------------

WRITER = """
import sys, time
from palpate import cli
from palpate.fileio import atomic_output_dir

out, n = sys.argv[1], int(sys.argv[2])

def rounds(args):
    print("ready", flush=True)
    for version in (1, 2, 3):  # three complete outputs in turn, each all or nothing
        with atomic_output_dir(out, replace=True, command="palpate simulate") as tmp:
            (tmp / "streams").mkdir()
            for k in range(n):
                (tmp / "streams" / f"{k}.csv").write_text(f"{version}" * 2000)
            (tmp / "contacts.csv").write_text(f"{version}")
            time.sleep(0.15)
    return 0

import palpate.commands.estimate as command
command.run = rounds  # registered by name when the parser is built
sys.exit(cli.main(["estimate", "x.csv"]))
"""


def _version_of(out: Path, n: int) -> int | None:
    """The version a directory holds when it is one complete output, else None."""
    files = snapshot(out)
    files.pop(MANIFEST_NAME, None)
    versions = {data[:1].decode() for data in files.values()}
    complete = set(files) == {"contacts.csv", *(f"streams/{k}.csv" for k in range(n))}
    return int(versions.pop()) if complete and len(versions) == 1 else None


@pytest.mark.realtime
@settings(max_examples=8, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(signame=st.sampled_from(["SIGTERM", "SIGHUP"]), delay=st.floats(0.0, 0.6),
       n=st.integers(1, 40))
def test_a_signal_at_any_moment_of_writing_leaves_one_whole_output_and_no_temporary(
        tmp_path, signame, delay, n):
    """A command stopped by SIGTERM/SIGHUP at any moment of writing its outputs unwinds like
    Ctrl-C: exit 128+N with a sentence, the directory holding one whole output (the old one or a
    new one, never a mix), no hidden temporary directory left (issue: a 1.7 MB ``.simTERM.*/``
    beside --out forever)."""
    import signal
    import time

    out = fresh(tmp_path) / "out"
    with atomic_output_dir(out, command="palpate simulate") as tmp:
        (tmp / "streams").mkdir()
        for k in range(n):
            (tmp / "streams" / f"{k}.csv").write_text("0" * 2000)
        (tmp / "contacts.csv").write_text("0")
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(out), str(n)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(delay)
        proc.send_signal(getattr(signal, signame))
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    status = 128 + getattr(signal, signame)
    # 0, or killed by the default action once main had returned: it finished first.
    assert proc.returncode in (status, 0, -status + 128), err
    if proc.returncode == status:
        assert f"stopped by {signame}" in err and "Traceback" not in err, err
        assert _version_of(out, n) in (0, 1, 2, 3), snapshot(out).keys()
    else:
        assert _version_of(out, n) == 3, snapshot(out).keys()
    assert not [p for p in out.rglob(".*") if p.name != MANIFEST_NAME]


@pytest.mark.parametrize("which", ["output directory", "set-aside directory", "file"])
def test_a_signal_just_as_a_temporary_is_made_leaves_none(tmp_path, monkeypatch, which):
    """SIGTERM the instant a temporary directory or file exists, before the code holding it has
    its name (found by the property test below on CI: a ``.palpate-tmp.*`` left in --out): the
    stop still unwinds as StopSignal and nothing hidden stays behind."""
    import signal
    import tempfile

    from palpate import fileio
    from palpate.cli import stop_signals
    from palpate.errors import StopSignal

    name = "mkstemp" if which == "file" else "mkdtemp"
    real = getattr(tempfile, name)
    calls = []
    target_call = 1 if which == "set-aside directory" else 0

    def made_then_signalled(*args, **kwargs):
        made = real(*args, **kwargs)
        if len(calls) == target_call:
            os.kill(os.getpid(), signal.SIGTERM)
        calls.append(made)
        return made

    monkeypatch.setattr(fileio.tempfile, name, made_then_signalled)
    out = tmp_path / "out"
    with pytest.raises(StopSignal), stop_signals():
        if which == "file":
            atomic_write_text(out / "contacts.csv", "1")
        else:
            with atomic_output_dir(out, command="palpate simulate") as tmp:
                (tmp / "contacts.csv").write_text("1")
    assert len(calls) > target_call
    assert not [p for p in tmp_path.rglob(".*")], sorted(tmp_path.rglob("*"))
