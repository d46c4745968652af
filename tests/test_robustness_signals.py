"""Stop signals from the first instruction to the last (issue 35, item 4).

pydrake turns an exception raised while it initialises into an ImportError, so a SIGINT at
0.6 s or a SIGHUP at 0.3 s of a command (pydrake loading) was exit 70. A stop that arrives during
an import is now held until the outermost import is done and raised there; one that arrives
before ``main`` stops the command as soon as it starts.
"""

from __future__ import annotations

import importlib
import os
import signal
import subprocess
import sys
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from palpate.cli import EXIT_BUG, stop_signals
from palpate.errors import StopSignal

#: A module that, like pydrake, turns any exception during its initialisation into an
#: ImportError; it signals its own process midway, {depth} imports deep.
PYDRAKE_LIKE = '''
import os, signal
try:
    {inner}
    os.kill(os.getpid(), {signum})
    for _ in range(200000):
        pass  # the handler runs here, inside the module's initialisation
except BaseException as error:
    raise ImportError("initialization failed") from error
LOADED = True
'''


def _modules(tmp_path, name: str, depth: int, signum: int) -> None:
    for k in range(depth):
        inner = f"import {name}_{k + 1}" if k + 1 < depth else "pass"
        text = PYDRAKE_LIKE.format(inner=inner, signum=int(signum)) if k + 1 == depth else \
            f"import {name}_{k + 1}\nLOADED = True\n"
        (tmp_path / f"{name}_{k}.py").write_text(text)


@settings(max_examples=12, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(signum=st.sampled_from([signal.SIGINT, signal.SIGTERM, signal.SIGHUP]),
       depth=st.integers(1, 4), how=st.sampled_from(["statement", "import_module"]))
def test_a_stop_during_an_import_is_raised_after_it_not_inside_it(tmp_path, monkeypatch,
                                                                    signum, depth, how):
    name = f"m{time.monotonic_ns()}"
    _modules(tmp_path, name, depth, signum)
    monkeypatch.syspath_prepend(str(tmp_path))
    expected = KeyboardInterrupt if signum == signal.SIGINT else StopSignal
    with pytest.raises(expected) as caught:
        with stop_signals():
            if how == "statement":
                exec(f"import {name}_0")
            else:
                importlib.import_module(f"{name}_0")
                time.sleep(0.01)  # (import_module alone: raised at the next check)
            for _ in range(10**6):
                pass
    assert not isinstance(caught.value, ImportError)
    assert sys.modules[f"{name}_0"].LOADED  # the module loaded whole
    assert signal.getsignal(signal.SIGTERM) in (signal.SIG_DFL, signal.default_int_handler) \
        or callable(signal.getsignal(signal.SIGTERM))


def _wait_until_palpate_catches_stops(pid: int, timeout_s: float = 60.0) -> None:
    """Wait until process ``pid`` catches SIGTERM (the kernel's SigCgt mask in
    /proc/PID/status): palpate.stops, palpate's first module, has installed its handlers
    (Python itself catches only SIGINT). Returns early if the process has ended."""
    bit = 1 << (signal.SIGTERM - 1)
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        try:
            with open(f"/proc/{pid}/status") as f:
                line = next(x for x in f if x.startswith("SigCgt:"))
        except (FileNotFoundError, ProcessLookupError, StopIteration):
            return
        if int(line.split()[1], 16) & bit:
            return
        time.sleep(0.002)
    raise AssertionError(f"pid {pid} did not install palpate's stop handlers in {timeout_s} s")


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP])
def test_a_stop_at_any_moment_of_a_command_is_never_exit_70(tmp_path, signum):
    """From the moment palpate's first module runs (``palpate.stops``) to the end; the
    interpreter's own start-up (site, the editable install's finder) comes before it."""
    bad = []
    for delay in (0.0, 0.15, 0.35, 0.65, 1.05, 1.75):
        child = subprocess.Popen([sys.executable, "-m", "palpate", "simulate", "--grid", "2x2",
                                  "--dry-run", "--out", str(tmp_path / "o")],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        # The delay counts from palpate's first module (its handlers in place), not from the
        # interpreter's start-up, which takes 0.1-0.5 s on a loaded machine.
        _wait_until_palpate_catches_stops(child.pid)
        time.sleep(delay)
        child.send_signal(signum)
        _, err = child.communicate(timeout=300)
        if child.returncode not in (0, 128 + signum) or "Traceback" in err \
                or child.returncode == EXIT_BUG:
            bad.append((delay, child.returncode, err[-400:]))
    assert not bad, bad
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_signals_ignored_by_the_parent_stay_ignored(tmp_path):
    """nohup ignores SIGHUP: a palpate started so keeps it ignored."""
    code = ("import signal, sys; sys.argv = ['palpate']; import palpate.cli as c; "
            "print(signal.getsignal(signal.SIGHUP) is signal.SIG_IGN)")
    done = subprocess.run(["nohup", sys.executable, "-c", code], capture_output=True,
                          text=True, cwd=tmp_path, env=dict(os.environ))
    out = done.stdout.strip() or (tmp_path / "nohup.out").read_text().strip()
    assert out.endswith("True"), (done.stdout, done.stderr)
