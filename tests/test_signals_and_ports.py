"""Issue 24: a deploy stopped by SIGTERM, SIGHUP or SIGINT leaves the arm limp (``on_fault:
torque_off``), its status and streams written and its locks released; while it runs, its ports
are its own (arm scan, module check, a dry run on its directory are refused naming its pid).

Against the project's emulators on pseudo-terminals (hardware/dynamixel_emulator.py,
hardware/tactile_emulator.py); the torque is read back over dynamixel-sdk after the deploy has
exited, as a user's own tool would."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from palpate.cli import main
from palpate.diagrams.scenario import Scenario, scenario_to_yaml
from palpate.hardware import dynamixel_emulator as emu
from palpate.hardware.tactile_emulator import EmulatedTactileModule

IDS = (11, 12, 13, 14)


def _torque_over_sdk(port: str, baud: int) -> list[int]:
    """TORQUE_ENABLE of every servo, read with dynamixel-sdk (protocol 2.0) on ``port``."""
    import dynamixel_sdk

    handler = dynamixel_sdk.PortHandler(port)
    assert handler.openPort() and handler.setBaudRate(baud)
    packet = dynamixel_sdk.PacketHandler(2.0)
    try:
        values = []
        for dxl_id in IDS:
            for _ in range(5):
                value, comm, err = packet.read1ByteTxRx(handler, dxl_id, emu.TORQUE_ENABLE[0])
                if comm == dynamixel_sdk.COMM_SUCCESS:
                    break
            assert comm == dynamixel_sdk.COMM_SUCCESS, packet.getTxRxResult(comm)
            values.append(int(value))
        return values
    finally:
        handler.closePort()


@pytest.mark.slow
@pytest.mark.realtime
@pytest.mark.parametrize("signum, phase", [
    (signal.SIGTERM, "survey"), (signal.SIGHUP, "survey"), (signal.SIGINT, "survey"),
    (signal.SIGTERM, "start"), (signal.SIGINT, "adaptive")],
    ids=["SIGTERM", "SIGHUP", "SIGINT", "SIGTERM-before-survey", "SIGINT-adaptive"])
def test_a_signal_turns_the_torque_off_and_writes_everything(tmp_path, signum, phase,
                                                             monkeypatch, capsys):
    """``start``: the moment the torque comes on (the lift-off, the survey diagram being
    built: no session holds the bus); ``survey``: the survey loop is commanding the servos."""
    scenario = Scenario()
    scenario.survey.lines, scenario.survey.points = 2, 2
    scenario.hardware.on_fault = "torque_off"
    scenario.hardware.latency_timer_ms = 32  # a loaded host delays the emulator's replies
    scenario.hardware.read_retries = 3
    if phase == "adaptive":  # its stop message must not offer a --resume that is refused
        scenario.survey.adaptive.enabled = True
        scenario.survey.adaptive.budget = 6
        scenario.survey.adaptive.seed_grid = [2, 2]
    (tmp_path / "scenario.yaml").write_text(scenario_to_yaml(scenario))
    out = tmp_path / "deploy"
    locks = tmp_path / "locks"
    monkeypatch.setenv("PALPATE_PORT_LOCKS", str(locks))  # this process and the deploy agree
    env = dict(os.environ, PYTHONUNBUFFERED="1", PALPATE_PORT_LOCKS=str(locks))
    with emu.EmulatedDynamixelBus(list(IDS), seed=3) as bus, \
            EmulatedTactileModule(seed=4) as module:
        argv = [sys.executable, "-m", "palpate", "deploy", "--arm-port", bus.port,
                "--sensor-port", module.port, "--scenario", str(tmp_path / "scenario.yaml"),
                "--out", str(out)]
        proc = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
        try:
            deadline = time.monotonic() + 120
            while not all(bus.read(i, emu.TORQUE_ENABLE) == 1 for i in IDS):
                assert proc.poll() is None, proc.communicate()
                assert time.monotonic() < deadline, "the deploy never turned the torque on"
                time.sleep(0.2)
            if phase in ("survey", "adaptive"):
                # The survey loop sends goals every control period: 2 s of steady traffic
                # (the servos' configuration is one burst).
                busy = 0
                while busy < 4:
                    n0 = bus.stats()["requests"]
                    time.sleep(0.5)
                    busy = busy + 1 if bus.stats()["requests"] - n0 > 20 else 0
                    assert proc.poll() is None, proc.communicate()
                    assert time.monotonic() < deadline, "the survey never started"
            assert proc.poll() is None
            # While it runs, its devices are its own: refused before a packet is sent.
            held = f"is in use by palpate (pid {proc.pid})"
            if phase == "survey" and signum == signal.SIGTERM:  # once: the same lock for all
                from palpate.ports import port_holder

                assert proc.poll() is None
                assert port_holder(bus.port) == port_holder(module.port) == proc.pid
                assert main(["arm", "scan", "--arm-port", bus.port, "--baud", "1000000"]) == 2
                assert f"{bus.port} {held}" in capsys.readouterr().err
                assert main(["module", "check", "--sensor-port", module.port, "--seconds", "0.5",
                             "--plot", str(tmp_path / "m.png")]) == 2
                assert f"{module.port} {held}" in capsys.readouterr().err
                assert main(["deploy", "--arm-port", bus.port, "--sensor-port", module.port,
                             "--resume", str(out), "--dry-run"]) == 2
                assert held in capsys.readouterr().err
            proc.send_signal(signum)
            stdout, stderr = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
        assert proc.returncode == (130 if signum == signal.SIGINT else 128 + signum), stderr
        text = stdout + stderr
        assert "Traceback" not in text
        if signum == signal.SIGINT:
            assert "interrupted; the arm was stopped (torque off)" in text, text
        else:
            name = signal.Signals(signum).name
            assert f"palpate deploy: stopped by {name}; the arm was stopped (torque off)" in \
                stderr, stderr
        if phase == "adaptive":
            assert "--resume" not in text and "an adaptive survey cannot be resumed" in text
            assert f"palpate estimate {out}/contacts.csv reads what was recorded" in text
            assert main(["deploy", "--arm-port", bus.port, "--sensor-port", module.port,
                         "--resume", str(out)]) == 2  # indeed refused
            assert "resuming an adaptive survey is not supported" in capsys.readouterr().err
        else:
            assert f"continue with: palpate deploy --resume {out}" in text
        assert _torque_over_sdk(bus.port, scenario.hardware.arm_baudrate) == [0, 0, 0, 0]
    status = json.loads((out / "deploy.json").read_text())
    assert status["result"] == "stopped" and status["arm_action"] == "torque off"
    if phase in ("survey", "adaptive"):
        assert "streams_error" not in status and "mcap_error" not in status, status
        assert (out / "streams" / "arm.csv").is_file() and (out / "survey.mcap").is_file()
    assert not (out / ".palpate.lock").exists()
    assert not [p for p in out.iterdir() if p.name.startswith(".palpate-tmp")]
    manifest = json.loads((out / ".palpate-outputs").read_text())
    assert manifest["command"] == "palpate deploy"


def test_a_port_held_by_another_process_is_refused_naming_it_and_freed_by_its_death(
        tmp_path, monkeypatch):
    """The lock is the kernel's (flock): refused while the holder lives, with its pid; free the
    moment it dies, however (kill -9); re-entrant within one process."""
    from palpate.errors import SafetyStop
    from palpate.ports import acquire_port, hold_port, port_holder, release_port

    monkeypatch.setenv("PALPATE_PORT_LOCKS", str(tmp_path / "locks"))
    master, slave = os.openpty()
    port = os.ttyname(slave)
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from palpate.ports import acquire_port; "
         f"acquire_port({port!r}); print('held', flush=True); time.sleep(60)"],
        env=dict(os.environ), stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        assert port_holder(port) == holder.pid
        with pytest.raises(SafetyStop, match=rf"{port} is in use by palpate \(pid {holder.pid}\)"):
            acquire_port(port, what="the Dynamixel bus")
        holder.send_signal(signal.SIGKILL)
        holder.wait()
        assert port_holder(port) is None
        with hold_port(port), hold_port(port):  # nested in one process: one lock
            assert port_holder(port) == os.getpid()
        assert port_holder(port) is None
        acquire_port(port)
        release_port(port)
        assert acquire_port("/dev/null") == "/dev/null" and port_holder("/dev/null") is None
    finally:
        if holder.poll() is None:
            holder.kill()
        os.close(master)
        os.close(slave)
