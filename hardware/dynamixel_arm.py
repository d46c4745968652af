"""The OpenMANIPULATOR-X's four joint servos over dynamixel-sdk, and the LeafSystem around them.

Facts (ROBOTIS e-Manual, OpenMANIPULATOR-X and XM430-W350): Protocol 2.0, joint IDs 11-14,
model number 1020; q = (ticks - 2048) * 2 pi / 4096 rad, no sign flips or offsets on joints 1-4;
joint limits from :mod:`palpate.models.arm` (joint1 +-pi, joint2 +-1.5, joint3 -1.5/+1.4,
joint4 -1.7/+1.97 rad).

- Pure functions: :func:`rad_to_ticks`, :func:`ticks_to_rad`, :func:`clamp_goals`,
  :func:`describe_hardware_error`.
- :class:`DynamixelArm`: the bus session. :meth:`~DynamixelArm.open` pings every ID and checks
  its model number and Hardware Error Status, then (torque off) writes the servo position limits,
  the operating mode (position control), THEN the profiles (writing the mode resets them) and the
  gains, then turns the torque on. A servo already holding with the right mode and limits (a
  reconnection, ``--resume``) keeps its torque on: only the profiles and gains are rewritten.
  Each control period :meth:`~DynamixelArm.write_goals`
  (GroupSyncWrite of Goal Position, clamped to the joint limits) and
  :meth:`~DynamixelArm.read_positions` (GroupSyncRead of Present Position); at the slower status
  rate :meth:`~DynamixelArm.read_status` (Present Current, Hardware Error Status).
- Faults (no reply, a corrupt or CRC-failed reply, a hardware error bit, a missing ID or a wrong
  model) raise :class:`ArmFault` naming the servo, its joint and the fault, after stopping the
  arm as :attr:`HardwareConfig.on_fault` says: ``"hold"`` (goal = last present position, torque
  kept) or ``"torque_off"``. The stop uses SYNC_WRITE, which needs no reply, so it reaches every
  servo still listening even when one is dead.
- :class:`DynamixelArmSystem`: input ``arm_position_command`` (4,) [rad], output
  ``arm_position_measured`` (4,) [rad], a periodic update at ``control_period_s``; an optional
  ``stop_request`` input (1,) stops the arm safely and raises :class:`~palpate.errors.SafetyStop`.
"""

from __future__ import annotations

import dataclasses
import select
import termios

import numpy as np

import dynamixel_sdk
import dynamixel_sdk.port_handler as _sdk_port
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem

from palpate.errors import SafetyStop
from palpate.hardware import xm430 as table
from palpate.hardware.config import HardwareConfig
from palpate.models import arm as arm_model
from palpate.ports import acquire_port, release_port

#: What a vanished or failed serial port raises through pyserial and the SDK (EIO, a hung-up tty,
#: a closed descriptor): a named fault of the port, never a traceback.
PORT_ERRORS = (OSError, termios.error, ValueError)

TICKS_PER_REV = table.TICKS_PER_REV
CENTER_TICKS = table.CENTER_TICKS
JOINT_NAMES = tuple(arm_model.JOINT_NAMES)
# Joint limits of the OpenMANIPULATOR-X description [rad] (joint1..joint4), from the arm model.
JOINT_LOWER = np.asarray(arm_model.Q_LOWER, dtype=float)
JOINT_UPPER = np.asarray(arm_model.Q_UPPER, dtype=float)

# The tick conversion of the XM430 (q = (ticks - 2048) * 2 pi / 4096), one definition.
rad_to_ticks = table.rad_to_ticks
ticks_to_rad = table.ticks_to_rad
describe_hardware_error = table.describe_hardware_error


def clamp_goals(q, lower=JOINT_LOWER, upper=JOINT_UPPER) -> np.ndarray:
    """Goals [rad] clamped to the joint limits (NaN goals are refused, not clamped)."""
    q = np.asarray(q, dtype=float).reshape(len(lower))
    if not np.all(np.isfinite(q)):
        raise SafetyStop(f"arm goal {q.tolist()} is not finite; the arm holds its position")
    return np.clip(q, lower, upper)


def limit_ticks(lower=JOINT_LOWER, upper=JOINT_UPPER) -> tuple[np.ndarray, np.ndarray]:
    """Servo Min/Max Position Limit registers [ticks] for the joint limits, inside 0..4095."""
    return (np.clip(rad_to_ticks(lower), 0, TICKS_PER_REV - 1),
            np.clip(rad_to_ticks(upper), 0, TICKS_PER_REV - 1))


class ArmFault(SafetyStop):
    """A fault of one servo (or of the bus); the arm has been stopped before this is raised."""

    def __init__(self, message: str, *, dxl_id: int | None = None, fault: str = ""):
        super().__init__(message)
        self.dxl_id = dxl_id
        self.fault = fault


@dataclasses.dataclass
class ArmStatus:
    """Slow-rate servo status, joint1..joint4."""

    current_A: np.ndarray  # Present Current [A] (2.69 mA per unit, signed)
    hardware_error: np.ndarray  # Hardware Error Status bits


class DynamixelArm:
    """A session with the joint servos over dynamixel-sdk (see the module docstring).

    Args:
        config: bus and servo settings (port, baud rate, IDs, model, profiles, gains, on_fault).
        port: serial device overriding ``config.arm_port`` (e.g. an emulator's pty).
        lower, upper: joint limits [rad], joint1..joint4.
        latency_timer_ms: overrides ``config.latency_timer_ms``, the SDK's LATENCY_TIMER (its
            reply timeout is 2x this + 2 ms + wire time). The U2D2's FTDI chip is set to 1 ms
            by ROBOTIS's udev rule; the SDK's default 16 is conservative. It is a module-level
            setting of the SDK, so it applies to every port of this process.
        retries: overrides ``config.read_retries``, extra attempts of a read after a failed one
            before it is a fault (a single noisy packet on a long cable, or a reply delayed past
            the timeout on a loaded host, is not worth stopping a survey; a dead servo still
            faults within (1 + retries) timeouts, about 0.1 s, while the servos hold their last
            goal).
    """

    def __init__(self, config: HardwareConfig, *, port: str | None = None,
                 lower=JOINT_LOWER, upper=JOINT_UPPER, latency_timer_ms: int | None = None,
                 retries: int | None = None):
        if config.on_fault not in ("hold", "torque_off"):
            raise SafetyStop(f"HardwareConfig.on_fault is {config.on_fault!r}; use 'hold' or "
                             "'torque_off'")
        self.config = config
        self.ids = list(config.joint_ids)
        if len(self.ids) != len(JOINT_NAMES):
            raise SafetyStop(f"HardwareConfig.joint_ids has {len(self.ids)} IDs {self.ids}; the "
                             "OpenMANIPULATOR-X needs 4 (joint1..joint4)")
        self.lower = np.asarray(lower, dtype=float)
        self.upper = np.asarray(upper, dtype=float)
        self.port_name = port or config.arm_port
        self.latency_timer_ms = (config.latency_timer_ms if latency_timer_ms is None
                                 else latency_timer_ms)
        self.retries = config.read_retries if retries is None else retries
        self.port = None
        self.packet = dynamixel_sdk.PacketHandler(2.0)
        self.q_measured: np.ndarray | None = None
        self.last_goal: np.ndarray | None = None
        self.stopped = False
        self.port_error: str | None = None  # set when the port itself failed (unplugged)

    # -- naming ---------------------------------------------------------------------------------
    def name(self, dxl_id: int) -> str:
        if dxl_id in self.ids:
            return f"servo ID {dxl_id} ({JOINT_NAMES[self.ids.index(dxl_id)]})"
        return f"servo ID {dxl_id}"

    def _comm_text(self, result: int) -> str:
        if result == dynamixel_sdk.COMM_RX_TIMEOUT:
            return "no reply (timeout)"
        if result == dynamixel_sdk.COMM_RX_CORRUPT:
            return "corrupt reply (CRC or framing check failed)"
        return self.packet.getTxRxResult(result).replace("[TxRxResult] ", "")

    def _fault(self, dxl_id: int | None, fault: str, during: str) -> ArmFault:
        """Stop the arm, then return the ArmFault to raise."""
        action = self.stop()
        who = self.name(dxl_id) if dxl_id is not None else f"the Dynamixel bus on {self.port_name}"
        return ArmFault(f"{who}: {fault} during {during}; the arm was stopped ({action}). Check "
                        "the servo's cable and power, then restart (a hardware error needs a "
                        "REBOOT or a power cycle of the servo).", dxl_id=dxl_id, fault=fault)

    # -- session --------------------------------------------------------------------------------
    def connect(self) -> None:
        """Open the port at the configured baud rate (no packet is sent)."""
        _sdk_port.LATENCY_TIMER = self.latency_timer_ms
        if self.port is not None:
            self.close()
        # One palpate process per bus: "PORT is in use by palpate (pid N)" before any packet.
        acquire_port(self.port_name, what="the Dynamixel bus")
        self.port = dynamixel_sdk.PortHandler(self.port_name)
        try:
            opened = self.port.openPort()
        except Exception as error:  # pyserial raises SerialException (an OSError) or ValueError
            self.port = None
            release_port(self.port_name)
            raise SafetyStop(f"cannot open the Dynamixel port {self.port_name}: {error}; check "
                             "--arm-port and that the U2D2 is plugged in") from error
        if not opened or not self.port.setBaudRate(self.config.arm_baudrate):
            self.close()                    # the port and this process's hold on it
            raise SafetyStop(f"cannot open the Dynamixel port {self.port_name} at "
                             f"{self.config.arm_baudrate} bit/s; check --arm-port and arm_baudrate")

    def open(self) -> np.ndarray:
        """Connect, check and configure every servo, turn the torque on; returns q [rad]. On
        any failure nothing stays open: a preflight fault closes the port (and its hold), one
        after the configuration first stops the arm as ``on_fault`` says (``with arm:`` never
        reaches ``__exit__`` when ``open`` raises)."""
        self.connect()
        try:
            self.preflight()
        except BaseException:
            self.close()
            raise
        try:
            self._configure()
            self.q_measured = self.read_positions()
            self.last_goal = self.q_measured.copy()
            self.write_goals(self.q_measured)
        except BaseException:
            try:
                self.stop()
            except Exception:       # the fault that got us here is the one to report
                pass
            self.close()
            raise
        self.stopped = False
        return self.q_measured.copy()

    def preflight(self) -> None:
        """Ping every joint ID: it must answer, with the configured model and no hardware error."""
        for dxl_id in self.ids:
            model, result, error = self._retry(lambda i=dxl_id: self.packet.ping(self.port, i))
            if result != dynamixel_sdk.COMM_SUCCESS:
                raise self._fault(dxl_id, f"missing: {self._comm_text(result)} to PING on "
                                  f"{self.port_name} at {self.config.arm_baudrate} bit/s (likely "
                                  "causes: its 12 V power or cable, another ID or bit rate: "
                                  f"find it with `palpate arm scan --arm-port {self.port_name}`; "
                                  "on a loaded host, the reply timeout: raise "
                                  "hardware.latency_timer_ms)", "preflight")
            if model != self.config.model_number:
                raise self._fault(dxl_id, f"model number {model}, expected "
                                  f"{self.config.model_number} (XM430-W350) on "
                                  f"{self.port_name}: another "
                                  "servo has this ID (run `palpate arm scan`) or "
                                  "hardware.model_number is wrong", "preflight")
            bits = self._read(dxl_id, table.HARDWARE_ERROR_STATUS, "preflight")
            if bits:
                raise self._fault(dxl_id, f"hardware error ({describe_hardware_error(bits)})",
                                  "preflight")

    def _configure(self) -> None:
        lo_ticks, hi_ticks = limit_ticks(self.lower, self.upper)
        c = self.config
        for k, dxl_id in enumerate(self.ids):
            holding = (self._read(dxl_id, table.TORQUE_ENABLE, "configuration") == 1
                       and self._read(dxl_id, table.OPERATING_MODE, "configuration")
                       == table.POSITION_CONTROL_MODE
                       and self._read(dxl_id, table.MIN_POSITION_LIMIT, "configuration")
                       == lo_ticks[k]
                       and self._read(dxl_id, table.MAX_POSITION_LIMIT, "configuration")
                       == hi_ticks[k])
            if not holding:
                # The EEPROM area (limits, mode) needs the torque off. A servo already holding
                # with these settings (a resumed session) keeps its torque: the arm must not
                # go limp while it reconnects.
                self._write(dxl_id, table.TORQUE_ENABLE, 0)
                self._write(dxl_id, table.MIN_POSITION_LIMIT, int(lo_ticks[k]))
                self._write(dxl_id, table.MAX_POSITION_LIMIT, int(hi_ticks[k]))
                self._write(dxl_id, table.OPERATING_MODE, table.POSITION_CONTROL_MODE)
            # The profiles after the mode: writing the operating mode resets them.
            self._write(dxl_id, table.PROFILE_ACCELERATION, c.profile_acceleration)
            self._write(dxl_id, table.PROFILE_VELOCITY, c.profile_velocity)
            self._write(dxl_id, table.POSITION_P_GAIN, c.position_p_gain)
            self._write(dxl_id, table.POSITION_I_GAIN, c.position_i_gain)
            self._write(dxl_id, table.POSITION_D_GAIN, c.position_d_gain)
        # Goal = present before the torque comes on, so nothing moves when it does.
        q = self.read_positions()
        self._sync_write(table.GOAL_POSITION, np.clip(rad_to_ticks(q), lo_ticks, hi_ticks))
        for dxl_id in self.ids:
            if self._read(dxl_id, table.TORQUE_ENABLE, "configuration") != 1:
                self._write(dxl_id, table.TORQUE_ENABLE, 1)

    def _port_lost(self, error: BaseException | None, during: str) -> ArmFault:
        """The port itself failed (the U2D2 unplugged or without power): stop, name the port."""
        if error is not None:
            self.port_error = f"{type(error).__name__}: {error}"
        return self._fault(None, f"the port failed ({self.port_error}; unplugged or without "
                           "power?)", during)

    def _check_port(self, during: str) -> None:
        """A port that failed once stays failed: every later call is the same named fault."""
        if self.port_error is not None:
            raise self._port_lost(None, during)

    def _retry(self, call, during: str = "a read"):
        self._check_port(during)
        try:
            for _attempt in range(self.retries + 1):
                out = call()
                if out[-2] == dynamixel_sdk.COMM_SUCCESS:
                    return out
        except PORT_ERRORS as error:
            raise self._port_lost(error, during) from error
        return out

    def _read(self, dxl_id: int, field, during: str) -> int:
        address, size = field
        reader = {1: self.packet.read1ByteTxRx, 2: self.packet.read2ByteTxRx,
                  4: self.packet.read4ByteTxRx}[size]
        value, result, error = self._retry(lambda: reader(self.port, dxl_id, address), during)
        if result != dynamixel_sdk.COMM_SUCCESS:
            raise self._fault(dxl_id, self._comm_text(result), f"{during} (read of address "
                              f"{address})")
        return value

    def _write(self, dxl_id: int, field, value: int) -> None:
        address, size = field
        writer = {1: self.packet.write1ByteTxRx, 2: self.packet.write2ByteTxRx,
                  4: self.packet.write4ByteTxRx}[size]
        result, error = self._retry(lambda: writer(self.port, dxl_id, address,
                                                   int(value) & ((1 << 8 * size) - 1)),
                                    "configuration")
        if result != dynamixel_sdk.COMM_SUCCESS:
            raise self._fault(dxl_id, self._comm_text(result), f"configuration (write of address "
                              f"{address})")
        if error & 0x7F:
            raise self._fault(dxl_id, f"refused the write of {value} at address {address}: "
                              f"{self.packet.getRxPacketError(error & 0x7F)}", "configuration")

    def _sync_write(self, field, values) -> bool:
        address, size = field
        self._check_port(f"a write of address {address}")
        group = dynamixel_sdk.GroupSyncWrite(self.port, self.packet, address, size)
        for dxl_id, value in zip(self.ids, values):
            group.addParam(dxl_id, list(int(value).to_bytes(size, "little", signed=value < 0)))
        try:
            return group.txPacket() == dynamixel_sdk.COMM_SUCCESS
        except PORT_ERRORS as error:
            raise self._port_lost(error, f"a write of address {address}") from error

    def _sync_read(self, field, during: str, *, signed: bool) -> np.ndarray:
        address, size = field
        self._check_port(during)
        group = dynamixel_sdk.GroupSyncRead(self.port, self.packet, address, size)
        for dxl_id in self.ids:
            group.addParam(dxl_id)
        for _attempt in range(self.retries + 1):
            try:
                result = group.txPacket()
                if result == dynamixel_sdk.COMM_SUCCESS:
                    self._wait_for_reply()
                    result = group.rxPacket()
            except PORT_ERRORS as error:
                raise self._port_lost(error, during) from error
            if result == dynamixel_sdk.COMM_SUCCESS:
                return np.array([int.from_bytes(bytes(group.data_dict[i]), "little",
                                                signed=signed) for i in self.ids])
        # The SDK reads the replies in ID order and stops at the first failure.
        failed = next((i for i in self.ids if len(group.data_dict[i]) != size), None)
        raise self._fault(failed, self._comm_text(result), during)

    def _wait_for_reply(self) -> None:
        """Sleep in select() until the first reply byte arrives or the SDK's packet timeout ends.

        dynamixel-sdk polls the port in a busy loop while it waits; sleeping here first frees
        the CPU (on a 2-core machine shared with a simulation that matters) and leaves the SDK
        to spin only while the bytes of the replies stream in.
        """
        port = self.port
        remaining_ms = port.packet_timeout - port.getTimeSinceStart()
        if remaining_ms > 0 and port.getBytesAvailable() == 0:
            select.select([port.ser.fileno()], [], [], remaining_ms / 1000.0)

    # -- the control loop -----------------------------------------------------------------------
    def write_goals(self, q) -> np.ndarray:
        """GroupSyncWrite Goal Position for joint1..joint4 [rad], clamped; returns the goals."""
        if self.stopped:
            raise SafetyStop("the arm is stopped after a fault; restart the session to move it")
        try:
            goal = clamp_goals(q, self.lower, self.upper)
        except SafetyStop:
            self.stop()
            raise
        lo_ticks, hi_ticks = limit_ticks(self.lower, self.upper)
        if not self._sync_write(table.GOAL_POSITION,
                                np.clip(rad_to_ticks(goal), lo_ticks, hi_ticks)):
            raise self._fault(None, "the goal-position write did not go out", "the control loop")
        self.last_goal = goal
        return goal

    def read_positions(self) -> np.ndarray:
        """GroupSyncRead Present Position of joint1..joint4 -> q [rad], quantised to 4096/turn."""
        ticks = self._sync_read(table.PRESENT_POSITION, "the present-position read", signed=True)
        self.q_measured = ticks_to_rad(ticks)
        return self.q_measured.copy()

    def read_status(self) -> ArmStatus:
        """Present Current and Hardware Error Status; a set error bit is a fault."""
        bits = self._sync_read(table.HARDWARE_ERROR_STATUS, "the status read", signed=False)
        for dxl_id, b in zip(self.ids, bits):
            if b:
                raise self._fault(int(dxl_id),
                                  f"hardware error ({describe_hardware_error(int(b))})",
                                  "the status read")
        current = self._sync_read(table.PRESENT_CURRENT, "the status read", signed=True)
        return ArmStatus(current_A=current * table.AMPERE_PER_UNIT, hardware_error=bits)

    # -- stopping -------------------------------------------------------------------------------
    def stop(self) -> str:
        """Stop the arm as ``config.on_fault`` says; never raises. Returns what was done."""
        self.stopped = True
        if self.port is None or not self.port.is_open:
            return "the port was not open"
        if self.port_error is not None:
            return ("the port failed, so no stop could be sent: the servos hold their last goal "
                    "on their own while powered")
        try:
            self.port.is_using = False  # an interrupted SDK call leaves the port marked busy
            if self.config.on_fault == "torque_off":
                ok = self._sync_write_raw(table.TORQUE_ENABLE, [0] * len(self.ids))
                return "torque off" if ok else "torque-off write failed"
            q = self.q_measured if self.q_measured is not None else None
            if q is None:
                return "holding (no position known yet, goals unchanged)"
            lo_ticks, hi_ticks = limit_ticks(self.lower, self.upper)
            ok = self._sync_write_raw(table.GOAL_POSITION,
                                      np.clip(rad_to_ticks(q), lo_ticks, hi_ticks))
            return "holding at the last measured position" if ok else "hold write failed"
        except Exception as error:  # the port vanished mid-stop: report, never raise
            self.port_error = f"{type(error).__name__}: {error}"
            return (f"the stop could not be sent ({self.port_error}): the servos hold their last "
                    "goal on their own while powered")

    def _sync_write_raw(self, field, values) -> bool:
        """GroupSyncWrite without the fault path (for :meth:`stop`); may raise a port error."""
        address, size = field
        group = dynamixel_sdk.GroupSyncWrite(self.port, self.packet, address, size)
        for dxl_id, value in zip(self.ids, values):
            group.addParam(dxl_id, list(int(value).to_bytes(size, "little", signed=value < 0)))
        return group.txPacket() == dynamixel_sdk.COMM_SUCCESS

    def close(self, *, torque_off: bool = False) -> None:
        """Close the port; with ``torque_off`` the servos go limp first (the arm may fall)."""
        if self.port is None:
            return
        try:
            if self.port.is_open:
                self.port.is_using = False
                if torque_off and self.port_error is None:
                    self._sync_write_raw(table.TORQUE_ENABLE, [0] * len(self.ids))
                self.port.closePort()
        except Exception as error:  # a vanished port: nothing more to say to it
            self.port_error = self.port_error or f"{type(error).__name__}: {error}"
        self.port = None
        release_port(self.port_name)

    def __enter__(self) -> "DynamixelArm":
        self.open()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        # Any exception, KeyboardInterrupt included, stops the arm before the port closes.
        if exc_type is not None:
            self.stop()
        self.close()


class DynamixelArmSystem(LeafSystem):
    """Drake shell over an opened :class:`DynamixelArm`.

    Ports: input ``arm_position_command`` (4,) joint1..joint4 goals [rad]; optional input
    ``stop_request`` (1,) (> 0.5 stops the arm and raises SafetyStop, e.g. from the sensor
    watchdog) and optional abstract input ``stop_reason`` (str, why ``stop_request`` was raised,
    for the message); output ``arm_position_measured`` (4,) present positions [rad], quantised
    to 4096 ticks per turn, held between updates. Every ``control_period_s`` the goals are
    written and the positions read; every ``status_period_s`` current and hardware errors are
    checked.

    Discrete state (all of it in the Context): ``arm_position_measured`` (4,); the update
    count (1,); the last status, [current_A (4), hardware_error (4)] (NaN before the first
    read; :meth:`last_status`). The bus session ``arm`` is the device, not state.
    """

    def __init__(self, arm: DynamixelArm, *, control_period_s: float | None = None,
                 status_period_s: float | None = None):
        super().__init__()
        if arm.q_measured is None:
            raise SafetyStop("DynamixelArmSystem needs an opened DynamixelArm (call open())")
        self.arm = arm
        n = len(arm.ids)
        period = control_period_s or arm.config.control_period_s
        status = status_period_s or arm.config.status_period_s
        self._status_every = max(1, int(round(status / period)))
        self.DeclareVectorInputPort("arm_position_command", 4)
        self._stop_port = self.DeclareVectorInputPort("stop_request", 1)
        self._why_port = self.DeclareAbstractInputPort("stop_reason", AbstractValue.Make(""))
        self._state = self.DeclareDiscreteState(BasicVector(arm.q_measured.copy()))
        self._count = self.DeclareDiscreteState(1)
        self._status = self.DeclareDiscreteState(np.full(2 * n, np.nan))
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclareStateOutputPort("arm_position_measured", self._state)

    def last_status(self, context) -> ArmStatus | None:
        """The newest slow-rate status read in this system's ``context`` (None before one)."""
        v = context.get_discrete_state(self._status).value()
        if np.isnan(v[0]):
            return None
        n = len(v) // 2
        return ArmStatus(current_A=v[:n].copy(), hardware_error=v[n:].astype(np.int64))

    def _update(self, context, discrete_state):
        arm = self.arm
        if self._stop_port.HasValue(context) and self._stop_port.Eval(context)[0] > 0.5:
            action = arm.stop()
            why = self._why_port.Eval(context) if self._why_port.HasValue(context) else ""
            raise SafetyStop(f"the tactile sensor stream failed its watchdog"
                             f"{why and f' ({why})'}; the arm was stopped ({action}). Check "
                             "the module's cable and power, then resume")
        command = self.get_input_port(0).Eval(context)
        count = int(context.get_discrete_state(self._count).value()[0])
        try:
            arm.write_goals(command)
            q = arm.read_positions()
            status = arm.read_status() if count % self._status_every == 0 else None
        except BaseException:  # KeyboardInterrupt too: stop before it propagates
            arm.stop()
            raise
        discrete_state.get_mutable_vector(self._state).SetFromVector(q)
        discrete_state.get_mutable_vector(self._count).SetFromVector([count + 1])
        if status is not None:
            discrete_state.get_mutable_vector(self._status).SetFromVector(
                np.concatenate([status.current_A, status.hardware_error]))
