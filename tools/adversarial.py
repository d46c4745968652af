"""The adversarial pass of issue 35, as a script: several hundred hostile cases over files,
numbers, outputs, signals, devices and sweeps, each run as a real ``palpate`` process, and the
outcomes counted.

    .venv/bin/python tools/adversarial.py [--jobs 2] [--only outputs,numbers,...] [--json F]

Each case says what it must do: ``refuse`` (exit 2 with a one-line sentence), ``succeed``
(exit 0), ``stop`` (a signal: exit 0 or 128+N, no traceback), ``any`` (0 or 2). Outcomes:

- ``exit70``: exit 70 or "internal error" (a bug); ``traceback``: a Python traceback printed;
- ``hang``: no exit within the case's timeout (the process group is killed);
- ``data_lost``: a protected directory (a deploy's, a simulate's, with ``streams/`` and
  ``report/``) changed, or a lock / temporary was left behind;
- ``nonsense``: a case that must be refused exited 0 (silent nonsense);
- ``ok``: what the case must do.

Nothing here is timed for speed; a case's timeout only bounds a hang. Signals are sent from
0.2 s on: before that the interpreter itself is starting (site, the editable install's finder),
before any palpate code runs (see palpate/stops.py).
"""

from __future__ import annotations

import argparse
import collections
import concurrent.futures
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PALPATE = [sys.executable, "-m", "palpate"]

CONTACTS = "line,index,x,y,z,nx,ny,nz\n" + "".join(
    f"{a},{b},{0.14 + 0.01 * b},{0.01 * a},0.03,0,0,1\n" for a in (0, 1, 2) for b in (0, 1, 2))
IMU = "t_s,ax,ay,az,gx,gy,gz\n" + "".join(f"{k / 100},0,0,9.81,0,0,0\n" for k in range(30))


@dataclass
class Case:
    category: str
    name: str
    argv: list[str]
    expect: str = "refuse"          # refuse | succeed | stop | any
    signal_at: tuple[int, float] | None = None
    env: dict = field(default_factory=dict)
    timeout: float = 180.0
    setup: object = None            # callable(case_dir) -> None, run before


def _survey(folder: Path, command: str) -> None:
    from palpate.fileio import atomic_output_dir

    with atomic_output_dir(folder, command=command) as tmp:
        (tmp / "contacts.csv").write_text(CONTACTS)
        if command == "palpate deploy":
            (tmp / "deploy.json").write_text("{}")
            (tmp / "scenario.yaml").write_text("{}\n")
        for sub in ("streams", "report"):
            (tmp / sub).mkdir()
        (tmp / "streams" / "imu.csv").write_text(IMU)
        (tmp / "streams" / "arm.csv").write_text("t_s\n0\n")
        (tmp / "report" / "metrics.json").write_text("{}")


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): (p.read_bytes() if p.is_file() else b"<dir>")
            for p in sorted(folder.rglob("*"))} if folder.exists() else {}


def _litter(folder: Path) -> list[str]:
    return [str(p) for p in folder.rglob("*")
            if p.name == ".palpate.lock" or p.name.startswith(".palpate-tmp")]


# -- the cases ---------------------------------------------------------------------------------

def output_cases(base: Path) -> list[Case]:
    cases = []
    for owner in ("palpate deploy", "palpate simulate"):
        d = base / owner.split()[1]
        for sub in ("", "streams", "report", "streams/x", "report/a/b", "new/deeper"):
            place = d / sub if sub else d
            name = f"{owner.split()[1]}/{sub or '.'}"
            cases += [
                Case("outputs", f"fuse -> {name}/imu.csv",
                     ["fuse", str(base / "imu.csv"), "--rate", "100", "--out",
                      str(place / "imu.csv")]),
                Case("outputs", f"calibrate --simulated -> {name}/fusion.csv",
                     ["calibrate", "--simulated", "--out", str(place / "fusion.csv")]),
                Case("outputs", f"estimate -> {name}",
                     ["estimate", str(base / "c.csv"), "--out", str(place)]),
                Case("outputs", f"simulate --dry-run -> {name}",
                     ["simulate", "--grid", "2x2", "--dry-run", "--out", str(place)],
                     # a simulate over its own outputs replaces them as a whole (by design)
                     expect="succeed" if owner == "palpate simulate" and not sub
                     else "refuse"),
                Case("outputs", f"texture generate -> {name}",
                     ["texture", "generate", "--trials", "1", "--out", str(place)]),
                Case("outputs", f"texture train -> {name}/model.json",
                     ["texture", "train", str(base / "set"), "--out",
                      str(place / "model.json")]),
            ]
    return cases


SCENARIO_BAD = {
    "survey.lines": ["0", "-3", "99999999999999999999999", "1000000", "1.5", "true", "abc"],
    "survey.points": ["3000000000", "0", "-1", "[2]"],
    "survey.dwell_s": ["1e308", "-1", ".nan", ".inf", "61"],
    "survey.move_s": ["1e308", "0", "-0.5"],
    "survey.region": ["[0.14, 0.0, 0.14000001, 0.00000001]", "[1, 2]", "[0.2, 0, 0.1, 0.1]",
                      "[.nan, 0, 0.2, 0.1]"],
    "survey.safe_height_m": ["-1", "0", ".inf"],
    "survey.adaptive.budget": ["99999999999", "0"],
    "seed": ["-1", "99999999999999999999999", "4294967296"],
    "surface.mesh_rpy_deg": ["[1e308, 0, 0]", "[400, 0, 0]", "[0, 0]"],
    "surface.mesh_cells": ["100000", "1"],
    "barometer.rate_hz": ["1e308", "0"],
    "gyroscope.rate_hz": ["1e9"],
    "plant.time_step": ["1e308", "0", "-0.001"],
    "module.compression_stiffness_N_per_m": ["0", "-5", ".inf"],
}


def _yaml_of(key: str, value: str) -> str:
    parts = key.split(".")
    text = f"{parts[-1]}: {value}"
    for p in reversed(parts[:-1]):
        text = f"{p}: {{{text}}}"
    return text + "\n"


def number_cases(base: Path) -> list[Case]:
    cases = []
    for key, values in SCENARIO_BAD.items():
        for v in values:
            f = base / "scen" / f"{key}={v}.yaml".replace("/", "_")
            f.parent.mkdir(parents=True, exist_ok=True)
            f.write_text(_yaml_of(key, v))
            for cmd in (["simulate"], ["deploy", "--arm-port", "/dev/null", "--sensor-port",
                                       "/dev/null"]):
                cases.append(Case("numbers", f"{cmd[0]} {key}: {v}",
                                  [*cmd, "--scenario", str(f), "--dry-run", "--out",
                                   str(base / "n_out")]))
    cli = [
        ["simulate", "--grid", "99999999999999999999999x2", "--dry-run"],
        ["simulate", "--grid", "0x0", "--dry-run"], ["simulate", "--grid", "200x200", "--dry-run"],
        ["simulate", "--grid", "2x2", "--region", "0.14,0,0.14000001,0.00000001", "--dry-run"],
        ["simulate", "--region", "nan,0,1,1", "--dry-run"],
        ["simulate", "--region", "1e308,0,1e308,1", "--dry-run"],
        ["simulate", "--seed", "-1", "--dry-run"],
        ["simulate", "--seed", "4294967296", "--dry-run"],
        ["simulate", "--mesh-rpy", "1e308,0,0", "--dry-run"],
        ["simulate", "--safe-height", "1e308", "--dry-run"],
        ["simulate", "--safe-height", "-1", "--dry-run"],
        ["simulate", "--grid", "101x100", "--method", "thesis-highest", "--dry-run"],
        ["module", "check", "--sensor-port", "/dev/null", "--baud", "0"],
        ["module", "check", "--sensor-port", "/dev/null", "--baud", "-5"],
        ["module", "check", "--sensor-port", "/dev/null", "--baud", "99999999999"],
        ["module", "check", "--sensor-port", "/dev/null", "--seconds", "1e308"],
        ["module", "check", "--sensor-port", "/dev/null", "--seconds", "nan"],
        ["texture", "generate", "--seed", "-1", "--trials", "1"],
        ["texture", "generate", "--rate", "1e308"], ["texture", "generate", "--trials", "0"],
        ["texture", "generate", "--trials", "99999999999"],
        ["texture", "generate", "--speed", "1e308:1e308"],
        ["fuse", "{imu}", "--rate", "0"], ["fuse", "{imu}", "--rate", "1e308"],
        ["fuse", "{imu}", "--rate", "nan"], ["fuse", "{imu}", "--rate", "100", "--beta", "-1"],
        ["estimate", "{c}", "--mesh-samples", "99999999"],
        ["estimate", "{c}", "--mesh-samples", "1"],
        ["estimate", "{c}", "--method", "nosuch"],
        ["deploy", "--arm-port", "/dev/null", "--sensor-port", "/dev/null", "--grid", "2x2",
         "--real-time-rate", "1e308", "--dry-run"],
        ["deploy", "--resume", "{dep}", "--out", "{base}/other", "--arm-port", "/dev/null",
         "--sensor-port", "/dev/null"],
    ]
    for argv in cli:
        argv = [a.format(imu=base / "imu.csv", c=base / "c.csv", dep=base / "deploy", base=base)
                for a in argv]
        if "--out" not in argv and argv[0] not in ("module", "fuse"):
            argv += ["--out", str(base / "cli_out" / str(len(cases)))]
        cases.append(Case("numbers", " ".join(argv[:6]), argv))
    return cases


def file_cases(base: Path) -> list[Case]:
    f = base / "files"
    f.mkdir(exist_ok=True)
    (f / "binary.csv").write_bytes(bytes(range(256)) * 40)
    (f / "empty.csv").write_text("")
    (f / "header.csv").write_text("line,index,x,y,z,nx,ny,nz\n")
    (f / "nan.csv").write_text(CONTACTS + "3,0,nan,0,0.03,0,0,1\n")
    (f / "inf.csv").write_text(CONTACTS.replace("0.03", "1e308", 1))
    (f / "dup_header.csv").write_text("line,line,x,y,z,nx,ny,nz\n0,0,0,0,0,0,0,1\n")
    # One line of contacts more than one estimate takes (palpate.app.estimate.MAX_CONTACTS,
    # 20,000: 150 lines of 134).
    (f / "big.csv").write_text("line,index,x,y,z,nx,ny,nz\n" + "".join(
        f"{a},{b},{0.1 + 0.001 * b},{-0.03 + 0.0004 * a},0.03,0,0,1\n"
        for a in range(150) for b in range(134)))
    os.mkfifo(f / "pipe.csv")
    (f / "dir.csv").mkdir()
    (f / "degen.obj").write_text("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n")
    (f / "flat.obj").write_text("v 0.1 -0.05 0\nv 0.2 -0.05 0\nv 0.2 0.05 0\nv 0.1 0.05 0\n"
                                "f 1 2 3\nf 1 3 4\n")
    (f / "garbage.obj").write_bytes(os.urandom(2000))
    (f / "empty.obj").write_text("")
    (f / "point.stl").write_text("solid x\nendsolid x\n")
    (f / "cal.bin").write_bytes(os.urandom(3000))
    (f / "cal_list.yaml").write_text("[1, 2, 3]\n")
    (f / "dup.yaml").write_text("survey:\n  lines: 2\n  lines: 3\n")
    (f / "dup_top.yaml").write_text("survey: {lines: 2}\nsurvey: {points: 3}\n")
    (f / "scen.bin").write_bytes(os.urandom(500))
    os.mkfifo(f / "pipe.yaml")
    (f / "model_big.json").write_text(json.dumps({"format": "x", "rates_hz": {"min": 1e308,
                                                                             "max": 1e308}}))
    (f / "model_list.json").write_text("[]")
    out = str(base / "f_out")
    cases = []
    for name in ("binary", "empty", "header", "nan", "inf", "dup_header", "big", "pipe", "dir"):
        for method in ("gp", "thesis-highest"):
            cases.append(Case("files", f"estimate {name}.csv {method}",
                              ["estimate", str(f / f"{name}.csv"), "--method", method,
                               "--out", out], timeout=120))
    cases.append(Case("files", "estimate nan.csv", ["estimate", str(f / "nan.csv"), "--out", out],
                      expect="any"))
    for mesh in ("degen", "flat", "garbage", "empty"):
        cases.append(Case("files", f"simulate --surface-mesh {mesh}.obj",
                          ["simulate", "--surface-mesh", str(f / f"{mesh}.obj"), "--dry-run",
                           "--out", out]))
    cases.append(Case("files", "simulate --surface-mesh point.stl",
                      ["simulate", "--surface-mesh", str(f / "point.stl"), "--dry-run",
                       "--out", out]))
    for cal in ("cal.bin", "cal_list.yaml", "pipe.yaml", "dir.csv"):
        cases.append(Case("files", f"simulate --calibration {cal}",
                          ["simulate", "--calibration", str(f / cal), "--dry-run", "--out", out]))
    for scen in ("dup.yaml", "dup_top.yaml", "scen.bin", "pipe.yaml", "dir.csv", "empty.csv"):
        expect = "succeed" if scen == "empty.csv" else "refuse"
        cases.append(Case("files", f"simulate --scenario {scen}",
                          ["simulate", "--scenario", str(f / scen), "--dry-run", "--out",
                           str(base / f"scenario_out_{scen}")],  # not another case's outputs
                          expect=expect))
    for model in ("model_big.json", "model_list.json", "binary.csv", "pipe.csv"):
        cases.append(Case("files", f"texture classify {model}",
                          ["texture", "classify", str(f / model), str(base / "imu.csv")]))
    for p in ("pipe.csv", "binary.csv", "dir.csv"):
        cases.append(Case("files", f"fuse {p}", ["fuse", str(f / p), "--rate", "100"]))
    long = "a" * 300
    for argv in (["simulate", "--dry-run", "--out", str(base / long / "x")],
                 ["simulate", "--dry-run", "--out", "~nosuchuser/x"],
                 ["estimate", str(base / "c.csv"), "--out", "~nosuchuser/x"],
                 ["fuse", str(base / "imu.csv"), "--rate", "100", "--out", "~nosuchuser/q.csv"],
                 ["fuse", str(base / "imu.csv"), "--rate", "100", "--out",
                  str(base / (long + ".csv"))],
                 ["texture", "generate", "--trials", "1", "--out", str(base / long)],
                 ["calibrate", "--simulated", "--out", str(base / long / "c.yaml")]):
        cases.append(Case("files", " ".join(argv[:2]) + " " + argv[-1][-30:], argv))
    lockdir = base / "lockdir"
    (lockdir / ".palpate.lock").mkdir(parents=True, exist_ok=True)
    cases.append(Case("files", "simulate into DIR whose .palpate.lock is a directory",
                      ["simulate", "--grid", "2x2", "--out", str(lockdir)]))
    cases.append(Case("files", "texture record --survey <a simulate>",
                      ["texture", "record", "--survey", str(base / "simulate"), "--label", "A",
                       "--arm-port", "/dev/null", "--sensor-port", "/dev/null", "--out",
                       str(base / "rec")]))
    return cases


def sweep_cases(base: Path) -> list[Case]:
    s = base / "specs"
    s.mkdir(exist_ok=True)
    specs = {
        "seeds_100k": "seeds: [" + ",".join(map(str, range(100_000))) + "]\n",
        "cases_20k": "seeds: [" + ",".join(map(str, range(200))) + "]\ngrids: ["
                     + ",".join(f"2x{k + 2}" for k in range(100)) + "]\n",
        "dup": "seeds: [0]\nseeds: [1]\n",
        "negative_seed": "seeds: [-1]\n", "huge_grid": "grids: [99999999999999999999999x2]\n",
        "no_grid": "grids: []\n", "bad_method": "methods: [nosuch]\n",
        "not_mapping": "[1, 2]\n", "bad_key": "nosuch: 1\n",
        "huge_budget": "adaptive_budgets: [99999999999]\n",
        "vary_big": "vary: {survey.dwell_s: [" + ",".join(str(0.1 + k * 1e-4)
                                                         for k in range(20_000)) + "]}\n",
        "reserved": "overrides: {survey.lines: 3}\n",
        "binary": None,
    }
    cases = []
    for name, text in specs.items():
        p = s / f"{name}.yaml"
        if text is None:
            p.write_bytes(os.urandom(400))
        else:
            p.write_text(text)
        cases.append(Case("sweeps", f"sweep {name}", ["sweep", str(p), "--workers", "0",
                                                      "--out", str(base / "sweep_out" / name)],
                          timeout=240))
    return cases


def signal_cases(base: Path) -> list[Case]:
    cases = []
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        for at in (0.2, 0.3, 0.45, 0.6, 0.8, 1.0, 1.3, 1.7, 2.2, 3.0):
            cases.append(Case("signals", f"simulate --dry-run {sig.name} at {at}s",
                              ["simulate", "--grid", "2x2", "--dry-run", "--out",
                               str(base / "sig" / f"{sig.name}{at}")], expect="stop",
                              signal_at=(int(sig), at)))
        for at in (0.3, 0.8, 1.5, 2.5, 4.0):
            cases.append(Case("signals", f"estimate {sig.name} at {at}s",
                              ["estimate", str(base / "c.csv"), "--out",
                               str(base / "sig" / f"e{sig.name}{at}")], expect="stop",
                              signal_at=(int(sig), at)))
    return cases


def device_cases(base: Path, pty_port: str) -> list[Case]:
    envs = [{}, {"TMPDIR": "/var/tmp"}, {"PALPATE_PORT_LOCKS": str(base / "locks")},
            {"TMPDIR": str(base), "PALPATE_PORT_LOCKS": "/nonexistent"},
            {"TMP": "/var/tmp", "TEMP": "/var/tmp", "TMPDIR": "/var/tmp"}]
    cases = [Case("devices", f"module check on a held port, env {env}",
                  ["module", "check", "--sensor-port", pty_port, "--seconds", "0.5"],
                  env=env, timeout=60) for env in envs]
    cases += [Case("devices", f"arm scan on a held port, env {env}",
                   ["arm", "scan", "--arm-port", pty_port], env=env, timeout=60)
              for env in envs[:3]]
    stale = base / "stale_lock"
    stale.mkdir(exist_ok=True)
    (stale / ".palpate.lock").write_text(f"{os.getppid()} palpate deploy\n")  # live, unrelated
    cases.append(Case("devices", "estimate into a folder whose lock names a live unrelated pid",
                      ["estimate", str(base / "c.csv"), "--out", str(stale)], expect="succeed"))
    return cases


# -- running -----------------------------------------------------------------------------------

def run_case(case: Case, protected: list[Path]) -> dict:
    before = {str(p): _snapshot(p) for p in protected}
    env = {**os.environ, "PYTHONUNBUFFERED": "1", **case.env}
    env.pop("PALPATE_TRACEBACK", None)
    t0 = time.monotonic()
    child = subprocess.Popen(PALPATE + case.argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True, env=env, cwd=str(ROOT), start_new_session=True)
    if case.signal_at is not None:
        time.sleep(case.signal_at[1])
        try:
            child.send_signal(case.signal_at[0])
        except ProcessLookupError:
            pass
    try:
        out, err = child.communicate(timeout=case.timeout)
        rc = child.returncode
    except subprocess.TimeoutExpired:
        os.killpg(child.pid, signal.SIGKILL)
        out, err = child.communicate()
        rc = None
    wall = time.monotonic() - t0
    changed = [p for p in protected if _snapshot(p) != before[str(p)]]
    litter = [x for p in protected for x in _litter(p)]
    last = err.strip().splitlines()[-1] if err.strip() else ""
    if rc is None:
        outcome = "hang"
    elif rc == 70 or "internal error" in err:
        outcome = "exit70"
    elif "Traceback" in err:
        outcome = "traceback"
    elif changed or litter:
        outcome = "data_lost"
    elif case.expect == "refuse":
        outcome = ("ok" if rc == 2 and "error" in last else
                   "nonsense" if rc == 0 else f"exit{rc}")
    elif case.expect == "succeed":
        outcome = "ok" if rc == 0 else f"exit{rc}"
    elif case.expect == "stop":
        sig = case.signal_at[0]
        outcome = "ok" if rc in (0, 128 + sig) else f"exit{rc}"
    else:
        outcome = "ok" if rc in (0, 2) else f"exit{rc}"
    return {"category": case.category, "name": case.name, "argv": case.argv, "rc": rc,
            "outcome": outcome, "wall_s": round(wall, 2), "last": last[-300:],
            "changed": [str(p) for p in changed], "litter": litter}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--only", default="", help="comma list of categories")
    ap.add_argument("--json", default="", help="write every case's outcome here")
    args = ap.parse_args()
    base = Path(tempfile.mkdtemp(prefix="palpate-adversarial."))
    (base / "imu.csv").write_text(IMU)
    (base / "c.csv").write_text(CONTACTS)
    (base / "set" / "A").mkdir(parents=True)
    _survey(base / "deploy", "palpate deploy")
    _survey(base / "simulate", "palpate simulate")
    protected = [base / "deploy", base / "simulate"]
    master, slave = os.openpty()
    port = os.ttyname(slave)
    holder = subprocess.Popen(
        [sys.executable, "-c", "import time; from palpate.ports import acquire_port; "
         f"acquire_port({port!r}); print('held', flush=True); time.sleep(3600)"],
        env={**os.environ, "TMPDIR": "/tmp", "PALPATE_PORT_LOCKS": str(base / "theirs")},
        stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "held"
    makers = {"outputs": output_cases, "numbers": number_cases, "files": file_cases,
              "sweeps": sweep_cases, "signals": signal_cases,
              "devices": lambda b: device_cases(b, port)}
    only = {c for c in args.only.split(",") if c}
    cases = [c for name, make in makers.items() if not only or name in only for c in make(base)]
    print(f"{len(cases)} cases in {base}", flush=True)
    results = []
    try:
        with concurrent.futures.ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
            futures = [pool.submit(run_case, c, protected) for c in cases]
            for k, fut in enumerate(concurrent.futures.as_completed(futures), 1):
                r = fut.result()
                results.append(r)
                if r["outcome"] != "ok":
                    print(f"[{k}/{len(cases)}] {r['outcome']}: {r['category']} {r['name']}: "
                          f"rc {r['rc']}: {r['last']}", flush=True)
    finally:
        holder.kill()
        holder.wait()
        os.close(master)
        os.close(slave)
    table = collections.Counter((r["category"], r["outcome"]) for r in results)
    cats = sorted({r["category"] for r in results})
    outs = sorted({r["outcome"] for r in results})
    print("\ncategory   " + " ".join(f"{o:>10}" for o in outs) + "      total")
    for c in cats:
        print(f"{c:10} " + " ".join(f"{table[(c, o)]:>10}" for o in outs)
              + f" {sum(table[(c, o)] for o in outs):>10}")
    totals = collections.Counter(r["outcome"] for r in results)
    print(f"{'all':10} " + " ".join(f"{totals[o]:>10}" for o in outs) + f" {len(results):>10}")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1) + "\n")
    shutil.rmtree(base, ignore_errors=True)
    bad = sum(v for k, v in totals.items() if k != "ok")
    return 0 if bad == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
