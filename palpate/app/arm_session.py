"""The arm's safeties shared by every command that moves the real arm (deploy, texture record).

- :func:`device_preflight`: before any motion, every servo answers with the right model and no
  hardware error, its present position inside the joint limits, and the tactile module's stream
  is alive (frames, drops, corrupt frames counted over a short window);
- :func:`lift_path` / :func:`lift_clear`: a run stopped mid-probe leaves the pad on the surface;
  if the face is below the travel height with the end effector pointing down, it is raised
  straight up, slowly, before anything else moves;
- :class:`Pacer`: real-time pacing of a Simulator driving the real arm that never races to
  catch up.

Frames: W the arm's base, E the end effector, F the pad's face centre (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import math
import time

import numpy as np

from palpate.diagrams.survey import ArmProbeKinematics, controller_config
from palpate.errors import SafetyStop
from palpate.hardware.dynamixel_arm import JOINT_LOWER, JOINT_NAMES, JOINT_UPPER, DynamixelArm
from palpate.hardware.tactile_stream import TactileStream
from palpate.models import tactile_module as tm

STREAM_CHECK_S = 0.5  # preflight window of the sensor stream [s]


def device_preflight(scenario) -> dict:
    """Check the devices without moving: servos (ping, model, hardware error, present position
    within the joint limits) and the sensor stream (alive, counted drops/corruption)."""
    cfg = scenario.hardware
    arm = DynamixelArm(cfg)
    report = {}
    try:
        arm.connect()
        arm.preflight()
        q = arm.read_positions()
        for k in range(len(JOINT_NAMES)):
            if not JOINT_LOWER[k] - 1e-3 <= q[k] <= JOINT_UPPER[k] + 1e-3:
                raise SafetyStop(f"{arm.name(cfg.joint_ids[k])}: present position "
                                 f"{q[k]:.3f} rad is outside the limits [{JOINT_LOWER[k]:.3f}, "
                                 f"{JOINT_UPPER[k]:.3f}] rad; move the arm by hand into range")
        report["q_rad"] = [float(v) for v in q]
    finally:
        arm.stopped = False
        arm.close()
    stream = TactileStream(cfg.sensor_port, cfg.sensor_baudrate)
    try:
        stream.wait_for_sample(max(1.0, 5 * cfg.stream_timeout_s))
        t0 = time.monotonic()
        frames = 0
        while time.monotonic() - t0 < STREAM_CHECK_S:
            frames += len(stream.poll())
            time.sleep(0.005)
        rate = frames / (time.monotonic() - t0)
        p = stream.parser
        report["stream"] = {"rate_hz": rate, "dropped": p.dropped, "corrupt": p.corrupt}
        if frames == 0:
            raise SafetyStop(f"tactile module on {cfg.sensor_port}: the stream stopped during "
                             "the preflight; check the module's cable and power")
    finally:
        stream.close()
    return report


LIFT_SPEED_MPS = 0.02  # vertical speed of the lift-off before a survey [m/s]
LIFT_MARGIN_M = 0.005  # lift only when the pad face is this far below the travel height [m]


def lift_path(q, safe_z: float, *, kin, speed_mps: float = LIFT_SPEED_MPS,
              dt: float = 0.01, max_tilt_deg: float = 10.0) -> list[np.ndarray]:
    """Joint goals raising the pad face F straight up to ``safe_z`` [m] (frame W), one per ``dt``.

    Empty when the face is already within LIFT_MARGIN_M of ``safe_z`` or when the end effector
    is not pointing down (within ``max_tilt_deg`` of x_E = -z_W): then the arm is not in a
    probing posture and the survey's own first move applies.
    """
    R_WE, p_WE = kin.forward(np.asarray(q, dtype=float))
    tilt = math.degrees(math.acos(np.clip(-R_WE[2, 0], -1.0, 1.0)))
    p_WF = p_WE + R_WE @ np.asarray(tm.P_EF, dtype=float)
    rise = safe_z - p_WF[2]
    if rise <= LIFT_MARGIN_M or tilt > max_tilt_deg:
        return []
    n = max(1, math.ceil(rise / (speed_mps * dt) - 1e-9))
    path, q_near = [], np.asarray(q, dtype=float)
    for k in range(1, n + 1):
        q_near = kin.solve(p_WF + np.array([0.0, 0.0, rise * k / n]), q_near)
        path.append(q_near)
    return path


def lift_clear(scenario, *, rate: float = 1.0) -> int:
    """Before the survey: if the pad face is below the travel height with the end effector
    pointing down (a survey stopped mid-probe), raise it straight up, slowly. Returns the number
    of goals sent (0: nothing to do)."""
    arm = DynamixelArm(scenario.hardware)
    q = arm.open()
    try:
        dt = scenario.hardware.control_period_s
        path = lift_path(q, controller_config(scenario).safe_z_m, kin=ArmProbeKinematics(),
                         dt=dt)
        for goal in path:
            arm.write_goals(goal)
            arm.read_positions()
            time.sleep(dt / rate)
        if path:
            deadline = time.monotonic() + 5.0 / rate
            while np.max(np.abs(arm.read_positions() - path[-1])) > 0.01:
                if time.monotonic() > deadline:
                    raise SafetyStop("the lift-off before the survey did not reach the travel "
                                     f"height within {5.0 / rate:g} s; check the arm")
                time.sleep(dt)
            print(f"lift-off: the pad was below the travel height; raised it straight up "
                  f"({len(path)} steps)")
        return len(path)
    except BaseException:
        arm.stop()
        raise
    finally:
        arm.close()


def stop_arm(scenario) -> str:
    """Stop the arm as ``hardware.on_fault`` says over a fresh connection; never raises. For a
    stop (a fault, a signal) that arrives while no session has the bus open, e.g. between the
    lift-off and the survey, or while the estimate is written: the servos may hold with their
    torque on. Returns what was done."""
    arm = None
    try:
        arm = DynamixelArm(scenario.hardware)
        arm.connect()
        if scenario.hardware.on_fault == "hold":
            try:
                arm.q_measured = arm.read_positions()
            except Exception:
                pass
        return arm.stop()
    except BaseException as error:  # the stop path itself never raises
        return f"the stop could not be sent ({type(error).__name__}: {error})"
    finally:
        if arm is not None:
            try:
                arm.close()
            except BaseException:
                pass


class Pacer:
    """Real-time pacing that never races to catch up (pure; clock and sleep injectable).

    ``wait(t_sim)`` sleeps until the wall clock reaches ``t_sim / rate`` past the start. When
    the process fell behind by more than ``max_lag_s`` (it was descheduled), the schedule is
    shifted instead: simulated time stretches for a moment rather than running fast with stale
    sensor readings while the real arm follows commands it cannot keep up with. ``slips`` and
    ``slipped_s`` count those moments.
    """

    def __init__(self, rate: float, *, max_lag_s: float = 0.05, clock=time.monotonic,
                 sleep=time.sleep):
        self.rate, self.max_lag_s = float(rate), float(max_lag_s)
        self._clock, self._sleep = clock, sleep
        self._wall0: float | None = None
        self._sim0 = 0.0
        self.slips = 0
        self.slipped_s = 0.0

    def start(self, t_sim: float) -> None:
        self._wall0, self._sim0 = self._clock(), float(t_sim)

    def wait(self, t_sim: float) -> None:
        if self._wall0 is None:
            self.start(t_sim)
            return
        target = self._wall0 + (t_sim - self._sim0) / self.rate
        now = self._clock()
        if now < target:
            self._sleep(target - now)
        elif now - target > self.max_lag_s:
            self.slips += 1
            self.slipped_s += now - target
            self._wall0 += now - target


__all__ = ["LIFT_MARGIN_M", "LIFT_SPEED_MPS", "Pacer", "STREAM_CHECK_S", "device_preflight",
           "lift_clear", "lift_path", "stop_arm"]
