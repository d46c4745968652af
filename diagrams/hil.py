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
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import DiagramBuilder, EventStatus, LeafSystem

from palpate.checks import require_in_range
from palpate.diagrams.contract import (ARM_POSITION_COMMAND, ARM_POSITION_MEASURED,
                                       IMU_ACCEL, IMU_GYRO, IMU_MAG, PRESSURE)
from palpate.diagrams.runner import make_simulator, run_until_done
from palpate.diagrams.scenario import scenario_from_yaml, scenario_to_yaml
from palpate.diagrams.station import make_station
from palpate.hardware.child_process import ChildServer, next_command
from palpate.hardware.dynamixel_emulator import EmulatedDynamixelBus
from palpate.hardware.module_sim import FirmwareModule
from palpate.hardware.tactile_emulator import EmulatedTactileModule
from palpate.hardware.xm430 import BAUD_RATES, rad_to_ticks, ticks_to_rad

HIL_SENSOR_NOISE = 0.25
"""Extra sensor noise of the stream [fraction of the emulator's default]: the simulation adds the
sensors' own noise; this little more keeps consecutive frames distinct when the bridge is
descheduled for a moment, as a real sensor's frames always are."""
TICK_S = 0.01
"""Bridge period [s]: the control period and the IMU's output period (100 Hz)."""


class CatchUpPacer:
    """The bridge's wall clock (the runner's pacer): ``wait(t)`` sleeps until the wall clock
    reaches ``t / time_scale`` past the start; a bridge that fell behind does not sleep (the
    physics runs flat out until it caught up) and counts a ``late`` tick when it is more than
    one tick behind. While behind, :meth:`exchange_due` lets the bridge talk to the emulators
    once per wall-clock tick only, so catching up costs physics, not pipe round trips."""

    def __init__(self, time_scale: float, tick_s: float):
        self.time_scale, self.tick_s = float(time_scale), float(tick_s)
        self.late = 0
        self._wall0, self._sim0 = time.monotonic(), 0.0
        self._behind = False
        self._last_exchange = -float("inf")

    def start(self, t0: float) -> None:
        self._wall0, self._sim0 = time.monotonic(), float(t0)

    def wait(self, t: float) -> None:
        wait = (t - self._sim0) / self.time_scale - (time.monotonic() - self._wall0)
        self._behind = wait < -self.tick_s
        if wait > 0:
            time.sleep(wait)
        elif self._behind:
            self.late += 1

    def exchange_due(self) -> bool:
        """Whether the bridge exchanges with the emulators at this tick: always on schedule;
        when behind, once a wall-clock tick has passed since the last exchange."""
        now = time.monotonic()
        if self._behind and now - self._last_exchange < self.tick_s / self.time_scale:
            return False
        self._last_exchange = now
        return True


def _bridge_system(bus, module, conn, ids, q0, pacer: CatchUpPacer, tick_s: float):
    """The LeafSystem between the station and the emulators (built in the bridge process).

    Inputs: the station's contract outputs and its ``sim_X_WF_true``, ``sim_pad_force_N``,
    ``sim_q_true`` (for :meth:`HardwareInTheLoop.truth`). Output ``arm_position_command``
    (4,) [rad]: the goals the host wrote over the bus. Every ``tick_s`` (a periodic unrestricted
    update): answer the parent's requests (fault injection, truth, close: the run then ends by
    ``EventStatus.ReachedTermination``), write the station's readings into the sensor stream
    and its measured positions as Present Position, and take the goals of the servos with their
    torque on (one with its torque off keeps its last goal: the simulated arm holds rather than
    falls, a simplification). Discrete state: [goal (4), ticks done, 1 once the host has
    turned a joint's torque on]."""

    class Bridge(LeafSystem):
        def __init__(self):
            super().__init__()
            self.inputs = {n: self.DeclareVectorInputPort(n, k) for n, k in (
                (ARM_POSITION_MEASURED, 4), (IMU_ACCEL, 3), (IMU_GYRO, 3), (IMU_MAG, 3),
                (PRESSURE, 1), ("sim_pad_force_N", 3), ("sim_q_true", 4))}
            self.X_WF = self.DeclareAbstractInputPort(
                "sim_X_WF_true", AbstractValue.Make(RigidTransform()))
            self.state = self.DeclareDiscreteState(np.concatenate([q0, [0.0, 0.0]]))
            self.DeclarePeriodicUnrestrictedUpdateEvent(tick_s, 0.0, self.tick)
            self.DeclareVectorOutputPort(
                ARM_POSITION_COMMAND, 4,
                lambda c, o: o.SetFromVector(c.get_discrete_state(self.state).value()[:4]),
                prerequisites_of_calc={self.xd_ticket()})

        def read(self, context, name):
            return self.inputs[name].Eval(context)

        def requests(self, context, steps: int) -> bool:
            """Answer the parent's requests; False once it asked to close (or went away)."""
            while conn.poll():
                received = next_command(conn)  # None: the host closed or went away
                if received is None:
                    return False
                command_name, args = received
                if command_name == "fault":
                    target, kind, *rest = args
                    if target == "arm" and kind == "hardware_error":
                        bus.set_hardware_error(*rest)
                    elif kind == "unplug":
                        unplug = getattr(bus if target == "arm" else module, "unplug", None)
                        if unplug is None:
                            conn.send(ValueError("the firmware module cannot be unplugged; "
                                                 "use the stream emulator"))
                            continue
                        unplug()
                    elif target == "arm":
                        bus.set_fault(rest[0], kind, *rest[1:])
                    else:
                        module.inject(kind, *rest)
                    conn.send(None)
                elif command_name == "truth":
                    conn.send({
                        "t": context.get_time(),
                        "p_WF": self.X_WF.Eval(context).translation().tolist(),
                        "pad_force_N": self.read(context, "sim_pad_force_N").tolist(),
                        "q_true": self.read(context, "sim_q_true").tolist(),
                        "torque_on": bool(context.get_discrete_state(self.state).value()[5]),
                        "steps": steps, "late": pacer.late})
                else:
                    conn.send(ValueError(f"unknown command {command_name!r}"))
            return True

        def tick(self, context, state):
            x = context.get_discrete_state(self.state).value().copy()
            steps = int(x[4])
            if not self.requests(context, steps):
                return EventStatus.ReachedTermination(self, "hardware in the loop closed")
            if not pacer.exchange_due():
                x[4] = steps + 1
                state.get_mutable_discrete_state(self.state).SetFromVector(x)
                return EventStatus.Succeeded()
            if steps > 0:  # the physics has advanced a tick since the last reading
                module.set_reading(accel_S=self.read(context, IMU_ACCEL),
                                   gyro_S=self.read(context, IMU_GYRO),
                                   mag_S=self.read(context, IMU_MAG),
                                   pressure_kPa=float(self.read(context, PRESSURE)[0]))
            present = rad_to_ticks(self.read(context, ARM_POSITION_MEASURED))
            goals = bus.exchange({i: float(t) for i, t in zip(ids, present)})
            for k, dxl_id in enumerate(ids):
                goal_ticks, torque = goals[dxl_id]
                if torque:
                    x[k] = float(ticks_to_rad(goal_ticks))
                    x[5] = 1.0
            x[4] = steps + 1
            state.get_mutable_discrete_state(self.state).SetFromVector(x)
            return EventStatus.Succeeded()

    return Bridge()


def _bridge(conn, scenario_yaml: str, tick_s: float, seed: int, time_scale: float,
            sensor: str = "emulator", gripper_id: int | None = 15):
    # The physics is the real-time part of the loop: raise its priority (and its emulators',
    # which inherit it) when allowed, so other load on the machine delays it less.
    try:
        os.nice(-5)
    except OSError:
        pass
    scenario = scenario_from_yaml(scenario_yaml, where="hardware-in-the-loop scenario")
    ids = list(scenario.hardware.joint_ids)
    q0 = np.asarray(scenario.servo.q0, dtype=float)
    station = make_station(scenario)
    # The servos start where the simulated arm's encoders read at q0.
    probe = station.CreateDefaultContext()
    station.GetInputPort(ARM_POSITION_COMMAND).FixValue(probe, q0)
    ticks0 = {i: int(t) for i, t in zip(ids, rad_to_ticks(
        station.GetOutputPort(ARM_POSITION_MEASURED).Eval(probe)))}
    # The sensor side: the stream emulator, or the module's own firmware (firmware/code.py
    # under CPython, Adafruit's drivers, register-level chip fakes) fed the same physics.
    Module = FirmwareModule if sensor == "firmware" else EmulatedTactileModule
    # The bus as on the arm: the joints and the gripper (it holds the module and is not driven:
    # it keeps its position), every servo answering only at the scenario's bit rate.
    register = {rate: code for code, rate in BAUD_RATES.items()}.get(
        int(scenario.hardware.arm_baudrate), 3)
    bus_ids = ids + ([gripper_id] if gripper_id is not None and gripper_id not in ids else [])
    with EmulatedDynamixelBus(bus_ids, ticks=ticks0, seed=seed, check_baud=True,
                              bauds={i: register for i in bus_ids}) as bus, \
            Module(seed=seed + 1, noise=HIL_SENSOR_NOISE,
                   rate_hz=scenario.accelerometer.rate_hz) as module:
        bus.set_external(True)
        pacer = CatchUpPacer(time_scale, tick_s)
        builder = DiagramBuilder()
        builder.AddNamedSystem("station", station)
        bridge = builder.AddNamedSystem("bridge", _bridge_system(
            bus, module, conn, ids, q0, pacer, tick_s))
        for i in range(bridge.num_input_ports()):
            name = bridge.get_input_port(i).get_name()
            builder.Connect(station.GetOutputPort(name), bridge.get_input_port(i))
        builder.Connect(bridge.GetOutputPort(ARM_POSITION_COMMAND),
                        station.GetInputPort(ARM_POSITION_COMMAND))
        simulator = make_simulator(builder.Build())
        conn.send((bus.port, module.port))
        # The one runner, paced by the wall clock; the bridge ends the run when closed.
        run_until_done(simulator, end_time_s=float("inf"), step_s=tick_s, pacer=pacer)


#: Slowest pacing of a run against the wall clock (``--real-time-rate``): hardware in the loop on
#: a loaded machine needs a few times slower than real time; at 0.01 a one-minute survey already
#: takes 100 minutes of wall clock, and 1e-9 would never end.
MIN_REAL_TIME_RATE = 0.01


def check_real_time_rate(rate: float, *, where: str = "--real-time-rate") -> float:
    """``rate`` if it is within [MIN_REAL_TIME_RATE, 1], else an InputError with the fix."""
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
                 time_scale: float = 1.0, sensor: str = "emulator", gripper_id: int | None = 15):
        """``time_scale``: simulated seconds per wall-clock second (1: real time). Below 1 the
        physics runs slower than the wall clock, for machines too slow (or too busy) to
        simulate in real time; the host must then pace its own Simulator at the same rate
        (``palpate deploy --real-time-rate``). ``gripper_id``: the gripper's servo on the bus
        (answers, never moves; None: joints only). Every servo answers only when the host's
        port runs at ``scenario.hardware.arm_baudrate`` (1 Mbit/s), as on the arm."""
        # Not a daemon: the bridge runs its own emulator children.
        super().__init__(_bridge, (scenario_to_yaml(scenario), tick_s, seed, float(time_scale),
                                   sensor, gripper_id),
                         name="hardware-in-the-loop bridge", daemon=False,
                         start_timeout_s=120.0, close_timeout_s=10.0)
        self.arm_port, self.sensor_port = self.hello

    def fault(self, target: str, kind: str, *args) -> None:
        """``fault("arm", "no_reply", 12)``, ``fault("arm", "hardware_error", 12, bits)``,
        ``fault("sensor", "stale", 0.5)``, ``fault("arm" | "sensor", "unplug")`` (the port
        hangs up for good): the emulators' fault injection."""
        self._call("fault", target, kind, *args)

    def truth(self) -> dict:
        """Simulated time, the true pad-face position p_WF [m], pad force [N], true q [rad],
        whether the host has turned a joint's torque on (``torque_on``)."""
        return self._call("truth")

