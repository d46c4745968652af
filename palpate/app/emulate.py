"""``palpate emulate``: the arm's Dynamixel bus and the tactile module on pseudo-terminals, driven
by the simulated physics of a scenario, until Ctrl-C (or SIGTERM).

:func:`run_emulate` starts :class:`palpate.diagrams.hil.HardwareInTheLoop` (one child process:
the simulated station, the emulated bus of servos 11-14 and the gripper 15 answering at the
scenario's bit rate only, the module's stream), prints the two ports, then watches the
simulation every :data:`POLL_S`: it counts the pad's touches (the simulated pad
force rising above :data:`TOUCH_FORCE_N`) and injects each ``--fault`` when it is due. A stop
signal closes the children, whose ptys then disappear (the "ports removed"), and the run ends
with exit status 0: Ctrl-C is how an emulator is meant to end.

Faults (:func:`parse_fault`), ``WHAT[@WHEN]``:

- ``servo-error:ID[:BITS]``: Hardware Error Status bits latched on servo ID (a number, or
  names joined by ``+`` from :data:`HW_BITS`; default ``overload``);
- ``servo-timeout:ID`` (it acts but never answers), ``servo-unplug:ID`` (it is gone: no reply, no
  effect), ``servo-crc:ID`` (replies fail their CRC), each for good;
- ``arm-unplug``, ``sensor-unplug``: the U2D2's or the module's cable pulled (the port hangs up:
  the host reads end of file, its writes fail with EIO, the path disappears);
- ``sensor-stale:SECONDS`` (no frames for that long), ``sensor-nan[:N]``, ``sensor-corrupt[:N]``,
  ``sensor-drop[:N]`` (N frames, default 1).

WHEN is ``touch:N`` (when the pad touches for the N-th time; the default ``touch:1``) or a number
of seconds after the host first turned a joint's torque on (``5``, ``5s``).
"""

from __future__ import annotations

import dataclasses
import math
import signal
import sys
import threading
import time

from palpate.app.preflight import prepare_simulation
from palpate.app.simulate_options import scenario_from_args
from palpate.diagrams.hil import HardwareInTheLoop, check_real_time_rate
from palpate.errors import input_error

#: Pad force [N] above which the simulated pad counts as touching (a probe stops at about 1-2 N,
#: the sensor's noise is far below); under :data:`RELEASE_FORCE_N` it has let go again.
TOUCH_FORCE_N = 0.3
RELEASE_FORCE_N = 0.05
#: Period [s] of the parent's watch over the simulation (touches, faults, the child alive).
POLL_S = 0.05

#: Hardware Error Status bits by name (XM430-W350, address 70).
HW_BITS = {"voltage": 1 << 0, "overheating": 1 << 2, "encoder": 1 << 3, "shock": 1 << 4,
           "overload": 1 << 5}
_SERVO_KINDS = {"servo-timeout": "no_reply", "servo-unplug": "dead", "servo-crc": "bad_crc"}
_SENSOR_COUNTED = {"sensor-nan": "nan", "sensor-corrupt": "corrupt", "sensor-drop": "drop"}
FAULT_USAGE = ("servo-error:ID[:BITS], servo-timeout:ID, servo-unplug:ID, servo-crc:ID, "
               "arm-unplug, sensor-unplug, sensor-stale:SECONDS, sensor-nan[:N], "
               "sensor-corrupt[:N] or sensor-drop[:N], then optionally @touch:N or @SECONDS "
               "(after the torque is first on), e.g. servo-error:12:overload@touch:2")


@dataclasses.dataclass(frozen=True)
class Fault:
    """One fault to inject: ``target`` "arm" or "sensor", ``kind`` and ``args`` as
    :meth:`HardwareInTheLoop.fault` takes them; due at the ``touch``-th touch or ``after_s``
    seconds after the torque was first on (exactly one of them is set)."""

    text: str
    target: str
    kind: str
    args: tuple
    touch: int | None = 1
    after_s: float | None = None

    def due(self, touches: int, torque_s: float | None) -> bool:
        if self.touch is not None:
            return touches >= self.touch
        return torque_s is not None and torque_s >= self.after_s


def _int(text: str, what: str, where: str, lo: int, hi: int) -> int:
    try:
        value = int(text, 0)
    except ValueError:
        value = None
    if value is None or not lo <= value <= hi:
        raise input_error(f"{what} {text!r} is not a whole number from {lo} to {hi}",
                          where=where, fix=f"give one, e.g. {FAULT_USAGE}")
    return value


def parse_fault(text: str, *, where: str = "--fault") -> Fault:
    """``--fault WHAT[@WHEN]`` (the module docstring) as a :class:`Fault`; an InputError naming
    the value and the forms otherwise."""
    what, _, when = text.strip().partition("@")
    name, *params = what.split(":")
    fix = f"give {FAULT_USAGE}"
    n_params = {"servo-error": (1, 2), "arm-unplug": (0, 0), "sensor-unplug": (0, 0),
                "sensor-stale": (1, 1), **{k: (1, 1) for k in _SERVO_KINDS},
                **{k: (0, 1) for k in _SENSOR_COUNTED}}
    if name not in n_params:
        raise input_error(f"{text!r} is not a fault", where=where, fix=fix)
    lo, hi = n_params[name]
    if not lo <= len(params) <= hi:
        raise input_error(f"{text!r} has {len(params)} value(s) after {name}, not "
                          f"{lo if lo == hi else f'{lo} to {hi}'}", where=where, fix=fix)
    if name == "servo-error":
        dxl_id = _int(params[0], "servo ID", where, 0, 252)
        bits = HW_BITS["overload"]
        if len(params) == 2:
            words = params[1].split("+")
            if all(w in HW_BITS for w in words):
                bits = sum(HW_BITS[w] for w in set(words))
            else:
                bits = _int(params[1], "Hardware Error Status bits", where, 1, 255)
        target, kind, args = "arm", "hardware_error", (dxl_id, bits)
    elif name in _SERVO_KINDS:
        target, kind, args = "arm", _SERVO_KINDS[name], (_int(params[0], "servo ID", where,
                                                              0, 252),)
    elif name == "arm-unplug":
        target, kind, args = "arm", "unplug", ()
    elif name == "sensor-unplug":
        target, kind, args = "sensor", "unplug", ()
    elif name == "sensor-stale":
        seconds = _seconds(params[0], where)
        target, kind, args = "sensor", "stale", (seconds,)
    else:
        count = _int(params[0], "frame count", where, 1, 100000) if params else 1
        target, kind, args = "sensor", _SENSOR_COUNTED[name], (count,)
    touch, after_s = 1, None
    if when:
        if when.startswith("touch:"):
            touch = _int(when[len("touch:"):], "touch number", where, 1, 10000)
        else:
            touch, after_s = None, _seconds(when.removesuffix("s"), where)
    return Fault(text=text, target=target, kind=kind, args=args, touch=touch, after_s=after_s)


def _seconds(text: str, where: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and 0 <= value <= 86400):
        raise input_error(f"{text!r} is not a number of seconds from 0 to 86400", where=where,
                          fix=f"give {FAULT_USAGE}")
    return value


class TouchCounter:
    """Touches of the pad from its force [N], with hysteresis: a touch starts when the force
    rises above TOUCH_FORCE_N and ends when it falls below RELEASE_FORCE_N."""

    def __init__(self):
        self.touches, self._down = 0, False

    def update(self, force_N: float) -> int:
        if not self._down and force_N > TOUCH_FORCE_N:
            self._down = True
            self.touches += 1
        elif self._down and force_N < RELEASE_FORCE_N:
            self._down = False
        return self.touches


def emulate_scenario(args):
    """The scenario of ``palpate emulate``'s options (``--scenario``, ``--surface``,
    ``--surface-mesh`` and its placement, as ``palpate simulate``), a mesh laid on the table
    where the arm reaches it; the placement's lines go to stderr. Raises InputError."""
    for name in ("grid", "region", "safe_height", "method", "adaptive", "budget", "tolerance",
                 "seed_grid", "mesh_xyz", "mesh_rpy", "mesh_scale", "place", "surface",
                 "surface_mesh"):
        if not hasattr(args, name):
            setattr(args, name, None)
    scenario = scenario_from_args(args)
    if scenario.surface.mesh:
        prepare_simulation(scenario, place=getattr(args, "place_values", None),
                           rpy_given=args.mesh_rpy is not None,
                           where_scenario=args.scenario or "scenario",
                           log=lambda line: print(line, file=sys.stderr))
    return scenario


def run_emulate(args, *, out=None, err=None) -> int:
    """The whole of ``palpate emulate``: the ports printed on ``out`` (stdout), what else there
    is to say on ``err`` (stderr), then the watch until a stop signal; 0 after a stop signal,
    2 when the emulator itself failed. Raises InputError on bad input (before anything runs)."""
    out = out or sys.stdout
    err = err or sys.stderr
    rate = check_real_time_rate(args.real_time_rate)
    faults = [parse_fault(f) for f in (args.fault or [])]
    if args.sensor == "firmware" and any(f.target == "sensor" and f.kind != "stale"
                                         for f in faults):
        raise input_error("the firmware module takes only sensor-stale faults",
                          where="--fault", fix="drop --sensor firmware for that fault")
    scenario = emulate_scenario(args)

    def say(line: str) -> None:
        print(f"palpate emulate: {line}", file=err, flush=True)

    hil = None
    # Ctrl-C is how it ends, even where SIGINT came ignored (a background job of a script).

    if threading.current_thread() is threading.main_thread():
        before = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        hil = HardwareInTheLoop(scenario, time_scale=rate, seed=int(scenario.seed),
                                sensor=args.sensor)
        # The ports are printed once the physics keeps pace: while it catches up after its
        # start it runs flat out, and a host that starts at once would meet late replies.
        settle(hil, rate)
        ids = list(scenario.hardware.joint_ids)
        print(f"arm port: {hil.arm_port}", file=out, flush=True)
        print(f"sensor port: {hil.sensor_port}", file=out, flush=True)
        surface = scenario.surface.mesh or scenario.surface.name
        rate_opt = "" if rate == 1 else f" --real-time-rate {rate:g}"
        say(f"the simulated arm (servos {', '.join(map(str, ids))} and the gripper 15 at "
            f"{scenario.hardware.arm_baudrate:,} bit/s) over {surface}, and the tactile "
            f"module ({args.sensor}), at {rate:g}x real time; try: palpate arm scan "
            f"--arm-port {hil.arm_port}, then palpate deploy --arm-port {hil.arm_port} "
            f"--sensor-port {hil.sensor_port}{rate_opt} --dry-run (docs/hardware.md); "
            "Ctrl-C ends it")
        if scenario.surface.mesh:
            r = scenario.survey.region
            say(f"the object lies under the region {','.join(f'{v:.3f}' for v in r)}: give "
                f"deploy --region {','.join(f'{v:.3f}' for v in r)} --scout")
        watch(hil, faults, say)
    except KeyboardInterrupt as stop:
        name = getattr(stop, "name", "SIGINT")
        if hil is not None:
            hil.close()
            hil = None
        say(f"stopped by {name}; the emulated ports are closed and gone")
        return 0
    except (EOFError, BrokenPipeError, ConnectionError) as error:
        say(f"error: the emulator stopped by itself ({type(error).__name__}); its ports are "
            "gone; start it again")
        return 2
    finally:
        if hil is not None:
            hil.close()
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, before)
    return 0


#: The start-up wait of :func:`settle`: the simulated time that must have passed [s], the wall
#: window over which the pace is judged [s], the share of the pace asked, the longest wait [s].
SETTLE_SIM_S, SETTLE_WINDOW_S, SETTLE_PACE, SETTLE_MAX_S = 0.5, 0.5, 0.8, 60.0


def settle(hil, rate: float) -> bool:
    """Wait until the simulation keeps pace with the wall clock (at least SETTLE_SIM_S
    simulated, and over the last SETTLE_WINDOW_S of wall time at least SETTLE_PACE of ``rate``
    x that time simulated), at most SETTLE_MAX_S; whether it did."""
    deadline = time.monotonic() + SETTLE_MAX_S
    last_t, last_wall = hil.truth()["t"], time.monotonic()
    while time.monotonic() < deadline:
        time.sleep(SETTLE_WINDOW_S)
        t, wall = hil.truth()["t"], time.monotonic()
        if t >= SETTLE_SIM_S and t - last_t >= SETTLE_PACE * rate * (wall - last_wall):
            return True
        last_t, last_wall = t, wall
    return False


def watch(hil, faults: list[Fault], say, *, poll_s: float = POLL_S) -> None:
    """Until interrupted: count the pad's touches and inject each fault when due (a line on
    ``say`` for each). Raises EOFError when the emulator process ended."""
    counter = TouchCounter()
    pending = list(faults)
    torque_since = None
    while True:
        truth = hil.truth()
        touches = counter.update(math.hypot(*truth["pad_force_N"]))
        if truth.get("torque_on") and torque_since is None:
            torque_since = time.monotonic()
        torque_s = None if torque_since is None else time.monotonic() - torque_since
        for fault in [f for f in pending if f.due(touches, torque_s)]:
            pending.remove(fault)
            hil.fault(fault.target, fault.kind, *fault.args)
            when = (f"touch {touches}" if fault.touch is not None
                    else f"{torque_s:.1f} s after the torque went on")
            say(f"fault {fault.text} injected at {when} (simulated t = {truth['t']:.2f} s)")
        time.sleep(poll_s)
