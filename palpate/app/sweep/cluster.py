"""The Dask side of a sweep: the cluster (local or an existing scheduler), the groups submitted
and collected, the workers checked (same palpate code, by fingerprint) and the dashboard."""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import logging
import os
import shlex
import sys
import time
import warnings
from pathlib import Path

from distributed import Client, LocalCluster, as_completed

import palpate
from palpate.app.sweep.progress import clock_text
from palpate.app.sweep.worker import error_record
from palpate.errors import input_error


def close_quietly(cluster) -> None:
    """Stop the local cluster. Its nannies warn "Worker process still alive after 4.0 seconds,
    killing" when a worker is slow to exit on a loaded machine: at the end of a sweep that is
    the intended stop, not news, so their warnings are held back while it closes."""
    log = logging.getLogger("distributed.nanny")
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        cluster.close()
    finally:
        log.setLevel(level)


def run_on_cluster(client, spec, todo, runner, finish, report, say, seen, lost, refused, *,
                    poll_s: float, t0: float) -> None:
    """Submit the groups, collect them as they finish; every ``poll_s``: the workers (new ones
    checked, unfit ones retired; the ones gone are lost) and the progress."""
    def current() -> set[str]:
        return set(client.scheduler_info().get("workers", {}))

    now = current()
    for w in sorted(now):
        seen[w] = time.perf_counter() - t0
    if not now:
        say("the scheduler has no workers yet: the cases wait for one (dask worker)")
    futures = {client.submit(runner, g, key=f"palpate-sweep-{g.sim_id}",
                             retries=spec.retries, pure=False): g for g in todo}
    keys = {f.key for f in futures}
    pending = as_completed(futures)
    last_poll = -1e9
    while not pending.is_empty():
        batch = pending.next_batch(block=False)
        for fut in batch:
            g = futures[fut]
            try:
                records = fut.result()
            except Exception as exc:      # the worker died too often (KilledWorker), ...
                records = [error_record(c, exc, float("nan"), "") for c in g.cases]
            finish(records)
        t = time.perf_counter()
        if batch or t - last_poll >= poll_s:
            last_poll = t
            try:
                now = current()
            except Exception:             # the scheduler is busy: look again next time
                continue
            for w in sorted(now - set(seen)):
                seen[w] = t - t0
                bad = _worker_problems(client, [w])
                if bad:
                    refused.append(w)
                    say(f"worker {w} joined but {bad[w]}: retired from this sweep's cluster")
                    _retire_soon(client, w)
            for w in sorted(set(seen) - now - set(lost) - set(refused)):
                lost.append(w)
                say(f"worker {w} left the cluster (lost) {clock_text(t - t0)} into the sweep; "
                    "its survey is rescheduled on another worker")
            running = _running(client, keys)
            report(running, len(now))
        if not batch:
            time.sleep(min(0.2, poll_s))
    report(0, len(now))


def _retire_soon(client, address: str) -> None:
    """Ask the scheduler to retire and close the worker at ``address`` without waiting for it
    (a retirement waits for the worker's own tasks, which this loop must go on collecting)."""
    async def retire():
        with contextlib.suppress(Exception):
            await client.scheduler.retire_workers(workers=[address], close_workers=True)

    client.loop.add_callback(retire)


def _running(client, keys: set) -> int:
    """Surveys executing on a worker now (the workers' call stacks; 0 if they do not answer)."""
    try:
        stacks = client.call_stack()
    except Exception:
        return 0
    return sum(1 for per_worker in stacks.values() for k in per_worker if k in keys)


# The probe the workers run: built from source in a module of its own that is not importable
# anywhere, so cloudpickle sends it by value and a worker without palpate can still run it.
_PROBE_SOURCE = '''
def palpate_worker_probe():
    import sys
    try:
        import palpate
        import palpate.app.sweep.cluster
        import pydrake
    except BaseException as exc:
        return {"ok": False, "error": type(exc).__name__ + ": " + str(exc),
                "python": sys.executable}
    return {"ok": True, "version": getattr(palpate, "__version__", "?"),
            "code": palpate.app.sweep.cluster.code_fingerprint(), "python": sys.executable}
'''


def _probe_function():
    namespace = {"__name__": "palpate_worker_probe_module"}
    exec(compile(_PROBE_SOURCE, "<palpate worker probe>", "exec"), namespace)
    return namespace["palpate_worker_probe"]


def code_fingerprint() -> str:
    """SHA-256 (16 hex digits) of palpate's Python sources as installed here: two processes with
    the same fingerprint run the same code."""
    h = hashlib.sha256()
    for pkg in ("palpate", "palpate.commands", "palpate.app", "palpate.app.sweep",
                "palpate.app.texture", "palpate.io", "palpate.systems", "palpate.diagrams",
                "palpate.hardware", "palpate.models", "palpate.models.surfaces"):
        found = importlib.util.find_spec(pkg)
        for folder in (found.submodule_search_locations or []) if found else []:
            for f in sorted(Path(folder).glob("*.py")):
                h.update(f"{pkg}/{f.name}".encode())
                h.update(f.read_bytes())
    return h.hexdigest()[:16]


def _worker_problems(client, addresses=None, notes: list | None = None) -> dict[str, str]:
    """Ask the workers (all, or ``addresses``) to import palpate: {address: what is wrong} for
    each that cannot, or runs another version of palpate than this process. A worker of the
    same version whose sources differ from this process's (an edited checkout) is fit, with a
    sentence in ``notes``."""
    answers = client.run(_probe_function(), workers=addresses, on_error="return")
    mine = code_fingerprint()
    bad = {}
    for addr, a in sorted(answers.items()):
        if isinstance(a, BaseException) or not isinstance(a, dict):
            bad[addr] = f"could not run palpate's check ({type(a).__name__}: {a})"
        elif not a.get("ok"):
            bad[addr] = f"cannot import palpate ({a.get('error')}; Python {a.get('python')})"
        elif a.get("version") != palpate.__version__:
            bad[addr] = (f"runs palpate {a.get('version')}, this process {palpate.__version__} "
                         f"(Python {a.get('python')})")
        elif a.get("code") != mine and notes is not None:
            notes.append(f"worker {addr}: palpate {a.get('version')} from other sources than "
                         f"this process's (code {a.get('code')}, here {mine}): its cases may "
                         "differ in the last digits or more")
    return bad


def check_workers(client, *, where: str = "--scheduler") -> list[str]:
    """Refuse (InputError naming each worker's address) a cluster with a worker that cannot
    import palpate or runs another version, before any case is submitted. Returns notes on
    fit workers whose palpate sources differ from this process's."""
    notes: list[str] = []
    bad = _worker_problems(client, notes=notes)
    if bad:
        listed = "; ".join(f"{addr} {why}" for addr, why in bad.items())
        raise input_error(f"{len(bad)} Dask worker{'s' if len(bad) > 1 else ''} cannot run "
                          f"the cases: {listed}", where=where,
                          fix="install this palpate on those workers (pip install -e . in a "
                              "checkout of the same commit) or stop them, then run the sweep "
                              "again")
    return notes


def dashboard_link(client, cluster, *, asked: bool = False) -> str:
    """The dashboard's address when one runs (the local cluster's when ``asked`` for; an
    existing scheduler's when it serves bokeh's), else ""."""
    if cluster is not None:
        return client.dashboard_link if asked else ""

    def has_dashboard(dask_scheduler=None):
        return "distributed.dashboard.scheduler" in sys.modules

    try:
        ok = client.run_on_scheduler(has_dashboard)   # a nested function: sent by value
    except Exception:
        return ""
    return client.dashboard_link if ok else ""


def connect(workers: int | None, scheduler: str | None, dashboard: str | None = None):
    """A Dask client of the scheduler at ``scheduler``, or of a new LocalCluster of ``workers``
    single-threaded processes (default: one per core) on 127.0.0.1, with the dashboard at
    ``dashboard`` (needs bokeh) or none (its HTTP server on a free port: no port warning)."""
    if scheduler is not None:
        try:
            return Client(scheduler, timeout="30s"), None
        except Exception as exc:
            raise input_error(f"no Dask scheduler answers at {scheduler!r} ({exc})",
                              where="--scheduler",
                              fix="start one with 'dask scheduler' and give its tcp:// "
                                  "address, or drop --scheduler for a local cluster") from None
    if dashboard is not None:
        check_dashboard_available()
    n = workers if workers is not None else (os.cpu_count() or 1)
    # A survey is one Python thread: one thread per worker process. The scheduler's HTTP
    # server always starts (health routes); without a dashboard it takes a free port, so Dask
    # never warns that 8787 is taken by another cluster.

    with warnings.catch_warnings():
        # Asked-for port taken: Dask takes another and says so; the link printed is the real one.
        warnings.filterwarnings("ignore", message="Port .* is already in use")
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               host="127.0.0.1",
                               dashboard_address=dashboard or "127.0.0.1:0",
                               scheduler_kwargs={"dashboard": dashboard is not None})
    return Client(cluster), cluster


def dashboard_install_hint() -> str:
    """The command that installs the dashboard's bokeh into the environment running palpate:
    the same interpreter's pip, so it works from a checkout's .venv (where the extra
    ``palpate[dashboard]`` names no package to pip) as from a wheel."""
    return f"{shlex.quote(sys.executable)} -m pip install 'bokeh>=3.1'"


def check_dashboard_available() -> None:
    """Refuse a dashboard without bokeh >= 3.1 (Dask's dashboard needs it) with the fix."""
    try:  # bokeh is the optional extra palpate[dashboard]: imported only to check for it
        import bokeh
    except ImportError:
        raise input_error("the Dask dashboard needs bokeh, which is not installed",
                          where="--dashboard",
                          fix=f"install it with {dashboard_install_hint()} (the extra "
                              "palpate[dashboard]), or drop --dashboard") from None
    major, minor = (int(x) for x in bokeh.__version__.split(".")[:2])
    if (major, minor) < (3, 1):
        raise input_error(f"the Dask dashboard needs bokeh >= 3.1, found {bokeh.__version__}",
                          where="--dashboard", fix=f"upgrade it: {dashboard_install_hint()}")
