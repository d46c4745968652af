"""Hardware in the loop: the emulated bus and sensor stream driven by the simulated station.

:class:`HardwareInTheLoop` starts one child process that owns an :class:`EmulatedDynamixelBus`
(in external mode: the servos do not move by themselves) and an :class:`EmulatedTactileModule`
(a quarter of its noise: the simulation adds the sensors' own; or, with ``sensor="firmware"``,
the module's firmware over simulated chips), builds ``make_station(scenario)``
(the simulated physics) and, every ``tick_s`` of wall time:

1. reads the Goal Position and Torque Enable that the host wrote over the bus and applies the
   goals as the station's ``arm_position_command`` (a servo with its torque off keeps its last
   commanded goal: the simulated arm then holds rather than falls, a simplification);
2. advances the simulation to the wall-clock time (times ``time_scale``, 1 by default);
3. writes the station's ``arm_position_measured`` back as Present Position (ticks) and its
   ``imu_accel_S``, ``imu_gyro_S``, ``imu_mag_S``, ``pressure_kPa`` into the sensor stream.

So a host (``palpate deploy``, the hardware station) talking to :attr:`arm_port` and
:attr:`sensor_port` through dynamixel-sdk and the frame parser drives the simulated arm as it
would the real one. Fault injection goes through :meth:`fault`. The truth (``sim_X_WF_true``,
``sim_pad_force_N``) is available through :meth:`truth` for tests and reports.
"""

from __future__ import annotations

import os
import time

import numpy as np

from palpate.hardware.child_process import ChildServer

HIL_SENSOR_NOISE = 0.25
"""Extra sensor noise of the stream [fraction of the emulator's default]: the simulation adds the
sensors' own noise; this little more keeps consecutive frames distinct when the bridge is
descheduled for a moment, as a real sensor's frames always are."""
TICK_S = 0.01
"""Bridge period [s]: the control period and the IMU's output period (100 Hz)."""


def _bridge(conn, scenario_yaml: str, tick_s: float, seed: int, time_scale: float,
            sensor: str = "emulator"):
    from pydrake.systems.analysis import Simulator

    from palpate.diagrams.scenario import scenario_from_yaml
    from palpate.diagrams.station import make_station
    from palpate.hardware.dynamixel_arm import rad_to_ticks, ticks_to_rad
    from palpate.hardware.dynamixel_emulator import EmulatedDynamixelBus
    from palpate.hardware.module_sim import FirmwareModule
    from palpate.hardware.tactile_emulator import EmulatedTactileModule

    # The physics is the real-time part of the loop: raise its priority (and its emulators',
    # which inherit it) when allowed, so other load on the machine delays it less.
    try:
        os.nice(-5)
    except OSError:
        pass
    scenario = scenario_from_yaml(scenario_yaml, where="hardware-in-the-loop scenario")
    ids = list(scenario.hardware.joint_ids)
    station = make_station(scenario)
    simulator = Simulator(station)
    context = simulator.get_mutable_context()
    command = station.GetInputPort("arm_position_command")
    q0 = np.asarray(scenario.servo.q0, dtype=float)
    command.FixValue(context, q0)
    simulator.Initialize()
    ports = {n: station.GetOutputPort(n) for n in ("arm_position_measured", "imu_accel_S",
                                                   "imu_gyro_S", "imu_mag_S", "pressure_kPa")}
    q_meas = ports["arm_position_measured"].Eval(context)
    ticks0 = {i: int(t) for i, t in zip(ids, rad_to_ticks(q_meas))}
    # The sensor side: the stream emulator, or the module's own firmware (firmware/code.py
    # under CPython, Adafruit's drivers, register-level chip fakes) fed the same physics.
    Module = FirmwareModule if sensor == "firmware" else EmulatedTactileModule
    with EmulatedDynamixelBus(ids, ticks=ticks0, seed=seed) as bus, \
            Module(seed=seed + 1, noise=HIL_SENSOR_NOISE,
                   rate_hz=scenario.accelerometer.rate_hz) as module:
        bus.set_external(True)
        conn.send((bus.port, module.port))
        goal = q0.copy()
        t0 = time.monotonic()
        steps = 0
        late = 0
        while True:
            if conn.poll():
                try:
                    command_name, args = conn.recv()
                except EOFError:  # the host went away: stop, closing both emulators
                    return
                if command_name == "close":
                    conn.send(None)
                    return
                if command_name == "fault":
                    target, kind, *rest = args
                    if target == "arm" and kind == "hardware_error":
                        bus.set_hardware_error(*rest)
                    elif target == "arm":
                        bus.set_fault(rest[0], kind, *rest[1:])
                    else:
                        module.inject(kind, *rest)
                    conn.send(None)
                elif command_name == "truth":
                    conn.send({
                        "t": context.get_time(),
                        "p_WF": station.GetOutputPort("sim_X_WF_true").Eval(context)
                        .translation().tolist(),
                        "pad_force_N": station.GetOutputPort("sim_pad_force_N").Eval(context)
                        .tolist(),
                        "q_true": station.GetOutputPort("sim_q_true").Eval(context).tolist(),
                        "steps": steps, "late": late})
                else:
                    conn.send(ValueError(f"unknown command {command_name!r}"))
            present = rad_to_ticks(ports["arm_position_measured"].Eval(context))
            goals = bus.exchange({i: float(t) for i, t in zip(ids, present)})
            for k, dxl_id in enumerate(ids):
                goal_ticks, torque = goals[dxl_id]
                if torque:
                    goal[k] = float(ticks_to_rad(goal_ticks))
            command.FixValue(context, goal)
            now = time_scale * (time.monotonic() - t0)
            target_t = max(now, context.get_time() + tick_s)
            simulator.AdvanceTo(target_t)
            module.set_reading(accel_S=ports["imu_accel_S"].Eval(context),
                               gyro_S=ports["imu_gyro_S"].Eval(context),
                               mag_S=ports["imu_mag_S"].Eval(context),
                               pressure_kPa=float(ports["pressure_kPa"].Eval(context)[0]))
            steps += 1
            wait = context.get_time() / time_scale - (time.monotonic() - t0)
            if wait > 0:
                time.sleep(wait)
            elif wait < -tick_s:
                late += 1


#: Slowest pacing of a run against the wall clock (``--real-time-rate``): hardware in the loop on
#: a loaded machine needs a few times slower than real time; at 0.01 a one-minute survey already
#: takes 100 minutes of wall clock, and 1e-9 would never end.
MIN_REAL_TIME_RATE = 0.01


def check_real_time_rate(rate: float, *, where: str = "--real-time-rate") -> float:
    """``rate`` if it is within [MIN_REAL_TIME_RATE, 1], else an InputError with the fix."""
    from palpate.errors import require_in_range

    return require_in_range(rate, MIN_REAL_TIME_RATE, 1.0, field="--real-time-rate",
                            where=where, why=f"1 on the real arm; below {MIN_REAL_TIME_RATE:g} a "
                            "one-minute survey would take over 100 minutes",
                            fix=f"give a rate from {MIN_REAL_TIME_RATE:g} to 1 (1 on the real "
                                "arm; lower only for hardware in the loop on a slow machine)")


class HardwareInTheLoop(ChildServer):
    """Emulated arm and sensor ports driven by the simulated station of ``scenario``.

    Example::

        with HardwareInTheLoop(scenario) as hil:
            scenario.hardware.arm_port = hil.arm_port
            scenario.hardware.sensor_port = hil.sensor_port
            station = make_station(scenario, hardware=True)
    """

    def __init__(self, scenario, *, tick_s: float = TICK_S, seed: int = 0,
                 time_scale: float = 1.0, sensor: str = "emulator"):
        """``time_scale``: simulated seconds per wall-clock second (1: real time). Below 1 the
        physics runs slower than the wall clock, for machines too slow (or too busy) to
        simulate in real time; the host must then pace its own Simulator at the same rate
        (``palpate deploy --real-time-rate``)."""
        from palpate.diagrams.scenario import scenario_to_yaml

        # Not a daemon: the bridge runs its own emulator children.
        super().__init__(_bridge, (scenario_to_yaml(scenario), tick_s, seed, float(time_scale),
                                   sensor),
                         name="hardware-in-the-loop bridge", daemon=False,
                         start_timeout_s=120.0, close_timeout_s=10.0)
        self.arm_port, self.sensor_port = self.hello

    def fault(self, target: str, kind: str, *args) -> None:
        """``fault("arm", "no_reply", 12)``, ``fault("arm", "hardware_error", 12, bits)``,
        ``fault("sensor", "stale", 0.5)``: the emulators' fault injection."""
        self._call("fault", target, kind, *args)

    def truth(self) -> dict:
        """Simulated time, the true pad-face position p_WF [m], pad force [N], true q [rad]."""
        return self._call("truth")

