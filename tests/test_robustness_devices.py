"""Device and directory ownership that holds whatever the environment (issue 35, item 3).

A second process with another TMPDIR or PALPATE_PORT_LOCKS ran its whole preflight on ports a
running ``module check`` held; a lock file naming a live but unrelated pid refused its folder
forever; ``DIR/.palpate.lock`` being a directory was exit 70.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from palpate.errors import InputError, SafetyStop
from palpate.outputs import LOCK_NAME, output_lock
from palpate.ports import acquire_port, port_holder, port_lock_dir, release_port
from tests.test_robustness import call

ENVS = st.fixed_dictionaries({}, optional={
    "TMPDIR": st.sampled_from(["/tmp/a", "/var/tmp", "/nonexistent", ""]),
    "PALPATE_PORT_LOCKS": st.sampled_from(["/tmp/b", "/nonexistent/locks", ""]),
    "TMP": st.just("/var/tmp"), "TEMP": st.just("/tmp/c")})


def _holder(port: str, env: dict) -> subprocess.Popen:
    child = subprocess.Popen(
        [sys.executable, "-c", "import time; from palpate.ports import acquire_port; "
         f"acquire_port({port!r}); print('held', flush=True); time.sleep(60)"],
        env={**os.environ, **env}, stdout=subprocess.PIPE, text=True)
    assert child.stdout.readline().strip() == "held"
    return child


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(theirs=ENVS, ours=ENVS)
def test_a_held_port_is_refused_whatever_either_environment_says(theirs, ours, tmp_path_factory):
    for k in ("TMPDIR", "TMP", "TEMP"):  # the test's own temporaries must still work
        for env in (theirs, ours):
            if env.get(k) in ("/tmp/a", "/tmp/c"):
                os.makedirs(env[k], exist_ok=True)
    master, slave = os.openpty()
    port = os.ttyname(slave)
    holder = _holder(port, theirs)
    saved = {k: os.environ.get(k) for k in ENVS_KEYS}
    try:
        os.environ.update(ours)
        assert port_holder(port) == holder.pid
        with pytest.raises(SafetyStop, match=rf"in use by palpate \(pid {holder.pid}\)"):
            acquire_port(port, what="the bus")
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        holder.send_signal(signal.SIGKILL)
        holder.wait()
        os.close(master)
        os.close(slave)


ENVS_KEYS = ("TMPDIR", "PALPATE_PORT_LOCKS", "TMP", "TEMP")


def test_the_lock_place_is_fixed_and_freed_by_the_holders_death(monkeypatch):
    monkeypatch.setenv("TMPDIR", "/nonexistent")
    monkeypatch.setenv("PALPATE_PORT_LOCKS", "/elsewhere")
    assert str(port_lock_dir()).startswith(("/run/lock", "/var/lock"))
    master, slave = os.openpty()
    port = os.ttyname(slave)
    holder = _holder(port, {"TMPDIR": "/var/tmp"})
    holder.send_signal(signal.SIGKILL)
    holder.wait()
    assert port_holder(port) is None
    acquire_port(port)
    release_port(port)
    os.close(master)
    os.close(slave)


def test_without_a_lock_directory_the_device_itself_is_locked(monkeypatch):
    import palpate.ports as ports

    monkeypatch.setattr(ports, "SYSTEM_LOCK_DIRS", ("/nonexistent/lock",))
    master, slave = os.openpty()
    port = os.ttyname(slave)
    child = subprocess.Popen(
        [sys.executable, "-c", "import time, palpate.ports as p; "
         "p.SYSTEM_LOCK_DIRS = ('/nonexistent/lock',); "
         f"p.acquire_port({port!r}); print('held', flush=True); time.sleep(60)"],
        stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "held"
        with pytest.raises(SafetyStop, match="in use by palpate"):
            acquire_port(port)
    finally:
        child.kill()
        child.wait()
        os.close(master)
        os.close(slave)


@settings(max_examples=10, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(text=st.one_of(st.just("{pid} palpate deploy\n"), st.just("{pid}\n"),
                      st.text(max_size=40).map(lambda t: t.replace("\x00", ""))))
def test_a_lock_file_nobody_holds_is_taken_over_whatever_it_says(tmp_path, text):
    """The lock is the kernel's: a file left by a killed run, or naming a live unrelated
    process (here: this test's own parent, alive for certain), holds nothing."""
    import tempfile

    out = tempfile.mkdtemp(dir=tmp_path)
    (open(os.path.join(out, LOCK_NAME), "w")).write(text.replace("{pid}", str(os.getppid())))
    with output_lock(out, tool="palpate estimate") as lock:
        assert lock.read_text().split()[0] == str(os.getpid())
    assert not os.path.exists(os.path.join(out, LOCK_NAME))


def test_a_lock_that_is_a_directory_is_a_sentence(tmp_path):
    (tmp_path / "o" / LOCK_NAME).mkdir(parents=True)
    with pytest.raises(InputError, match="is a directory, where palpate keeps its lock file"):
        with output_lock(tmp_path / "o", tool="palpate estimate"):
            pass
    rc, _, err = call(["simulate", "--grid", "2x2", "--out", str(tmp_path / "o")])
    assert rc == 2 and "is a directory" in err and "Traceback" not in err, err
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == [LOCK_NAME]
