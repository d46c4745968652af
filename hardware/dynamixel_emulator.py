"""An emulated Dynamixel Protocol 2.0 bus of XM430-W350 servos on a pseudo-terminal.

Real dynamixel-sdk opens the pty's slave path as if it were the U2D2 and talks to it; this module
answers from its own implementation of the protocol (:mod:`palpate.hardware.dynamixel_protocol`).

- :class:`ServoModel`: one servo's control table (XM430-W350 addresses, model number 1020) and
  its motion: present position moves toward goal position with the trapezoidal profile set by
  Profile Velocity (0.229 rpm per unit) and Profile Acceleration (214.577 rev/min^2 per unit),
  only while torque is on and no shutdown error is latched.
- :class:`BusModel`: the instructions (PING, READ, WRITE, SYNC_READ, SYNC_WRITE, REBOOT; others
  answer an instruction error) and fault injection per ID: ``dead`` (unplugged: no reply, no
  effect), ``no_reply`` (acts but never answers: the host times out), ``bad_crc`` and
  ``corrupt`` (a reply whose CRC, or a byte after its header, is wrong: it fails its CRC),
  ``noise`` (garbage bytes before a valid reply) and
  hardware error bits (Hardware Error Status, address 70).
- :class:`EmulatedDynamixelBus`: runs a BusModel on a pty in a separate process (dynamixel-sdk
  busy-waits, a thread would starve it) and controls it over a pipe. It never sends a byte that
  was not asked for, keeps the slave end open so the host may close and reopen the port, and in
  ``external`` mode lets a physics simulation own the present positions (hardware in the loop).

Wire timing (1 Mbit/s) and the Return Delay Time are not emulated: replies are sent at once.
"""

from __future__ import annotations

import dataclasses
import fcntl
import os
import select
import struct
import time
import tty

import numpy as np

from palpate.hardware import dynamixel_protocol as dxp
from palpate.hardware.child_process import ChildServer, next_command
# The XM430-W350 control table and units live in xm430; the names the emulator uses are imported
# here so a test may read a register as ``dynamixel_emulator.GOAL_POSITION``.
from palpate.hardware.xm430 import (BAUD_RATE, BAUD_RATES, CENTER_TICKS, CURRENT_LIMIT,
                                    EEPROM_END, FIRMWARE_VERSION, GOAL_POSITION,
                                    HARDWARE_ERROR_STATUS, HW_ELECTRICAL_SHOCK, HW_OVERHEATING,
                                    HW_OVERLOAD, ID, MAX_POSITION_LIMIT, MAX_VOLTAGE_LIMIT,
                                    MIN_POSITION_LIMIT, MIN_VOLTAGE_LIMIT, MODEL_NUMBER, MOVING,
                                    OPERATING_MODE, POSITION_CONTROL_MODE, POSITION_P_GAIN,
                                    PRESENT_CURRENT, PRESENT_INPUT_VOLTAGE, PRESENT_POSITION,
                                    PRESENT_TEMPERATURE, PRESENT_VELOCITY, PROFILE_ACCELERATION,
                                    PROFILE_VELOCITY, READ_ONLY, RETURN_DELAY_TIME, SHUTDOWN,
                                    STATUS_RETURN_LEVEL, TABLE_SIZE, TEMPERATURE_LIMIT,
                                    TORQUE_ENABLE, VELOCITY_LIMIT, profile_limits_ticks,
                                    velocity_units)
from palpate.hardware.xm430 import MODEL as XM430_W350_MODEL

FAULT_KINDS = ("dead", "no_reply", "bad_crc", "corrupt", "noise")


class ServoModel:
    """One XM430-W350: its control table and position-mode motion (ticks, 4096 per turn)."""

    def __init__(self, dxl_id: int, *, model_number: int = XM430_W350_MODEL,
                 ticks: int = CENTER_TICKS):
        self.table = bytearray(TABLE_SIZE)
        self.dxl_id = dxl_id
        self._set(MODEL_NUMBER, model_number)
        self._set(FIRMWARE_VERSION, 46)
        self._set(ID, dxl_id)
        self._set(BAUD_RATE, 3)  # 1 Mbit/s
        self._set(RETURN_DELAY_TIME, 250)
        self._set(OPERATING_MODE, POSITION_CONTROL_MODE)
        self._set(TEMPERATURE_LIMIT, 80)
        self._set(MAX_VOLTAGE_LIMIT, 160)
        self._set(MIN_VOLTAGE_LIMIT, 95)
        self._set(CURRENT_LIMIT, 1193)
        self._set(VELOCITY_LIMIT, 200)
        self._set(MAX_POSITION_LIMIT, 4095)
        self._set(MIN_POSITION_LIMIT, 0)
        self._set(SHUTDOWN, HW_OVERHEATING | HW_ELECTRICAL_SHOCK | HW_OVERLOAD)
        self._set(STATUS_RETURN_LEVEL, 2)
        self._set(POSITION_P_GAIN, 800)
        self._set(PRESENT_INPUT_VOLTAGE, 120)
        self._set(PRESENT_TEMPERATURE, 30)
        self.position = float(ticks)  # [ticks]
        self.velocity = 0.0  # [ticks/s]
        self._set(GOAL_POSITION, ticks)
        self._publish()

    # -- table access -------------------------------------------------------------------------
    def get(self, field: tuple[int, int]) -> int:
        address, size = field
        return int.from_bytes(self.table[address:address + size], "little", signed=size == 4)

    def _set(self, field: tuple[int, int], value: int) -> None:
        address, size = field
        self.table[address:address + size] = int(value).to_bytes(size, "little", signed=value < 0)

    def read(self, address: int, length: int) -> tuple[int, bytes]:
        """(error number, data) of a READ."""
        if length < 1 or address < 0 or address + length > TABLE_SIZE:
            return dxp.ERR_DATA_RANGE, b""
        return 0, bytes(self.table[address:address + length])

    def write(self, address: int, data: bytes) -> int:
        """Apply a WRITE; returns the error number (0 on success), the table unchanged on error."""
        end = address + len(data)
        if not data or address < 0 or end > TABLE_SIZE:
            return dxp.ERR_DATA_RANGE
        if any(address < hi and end > lo for lo, hi in READ_ONLY):
            return dxp.ERR_ACCESS
        if address < EEPROM_END and self.get(TORQUE_ENABLE):
            return dxp.ERR_ACCESS
        new = bytearray(self.table)
        new[address:end] = data
        goal_a, goal_n = GOAL_POSITION
        if address < goal_a + goal_n and end > goal_a:
            goal = int.from_bytes(new[goal_a:goal_a + goal_n], "little", signed=True)
            (lo_a, lo_n), (hi_a, hi_n) = MIN_POSITION_LIMIT, MAX_POSITION_LIMIT
            lo = int.from_bytes(new[lo_a:lo_a + lo_n], "little", signed=True)
            hi = int.from_bytes(new[hi_a:hi_a + hi_n], "little", signed=True)
            if not lo <= goal <= hi:
                return dxp.ERR_DATA_LIMIT
        torque_a = TORQUE_ENABLE[0]
        if address <= torque_a < end and new[torque_a] and self.shutdown_latched():
            return dxp.ERR_RESULT_FAIL
        mode_written = address <= OPERATING_MODE[0] < end
        self.table = new
        if mode_written:
            # Changing the operating mode resets the profile registers (ROBOTIS e-Manual). The
            # emulator resets them on every write of the mode, so a host that writes the
            # profiles before the mode is always caught.
            self._set(PROFILE_ACCELERATION, 0)
            self._set(PROFILE_VELOCITY, 0)
        if address <= torque_a < end and new[torque_a]:
            self.velocity = 0.0
        return 0

    def shutdown_latched(self) -> bool:
        return bool(self.get(HARDWARE_ERROR_STATUS) & self.get(SHUTDOWN))

    def alert(self) -> bool:
        return self.get(HARDWARE_ERROR_STATUS) != 0

    def set_hardware_error(self, bits: int) -> None:
        """Latch Hardware Error Status bits; a bit in Shutdown turns the torque off."""
        self._set(HARDWARE_ERROR_STATUS, self.get(HARDWARE_ERROR_STATUS) | bits)
        if self.shutdown_latched():
            self._set(TORQUE_ENABLE, 0)
            self.velocity = 0.0

    def reboot(self) -> None:
        """REBOOT: clears hardware errors, torque off, goal = present (RAM area re-initialised)."""
        self._set(HARDWARE_ERROR_STATUS, 0)
        self._set(TORQUE_ENABLE, 0)
        self._set(PROFILE_ACCELERATION, 0)
        self._set(PROFILE_VELOCITY, 0)
        self.velocity = 0.0
        self._set(GOAL_POSITION, int(round(self.position)))
        self._publish()

    # -- motion ---------------------------------------------------------------------------------
    def limits(self) -> tuple[float, float]:
        """(max velocity [ticks/s], acceleration [ticks/s^2]) of the profile; 0 = unlimited."""
        return profile_limits_ticks(self.get(PROFILE_VELOCITY) or self.get(VELOCITY_LIMIT),
                                    self.get(PROFILE_ACCELERATION))

    def step(self, dt: float) -> None:
        """Advance the motion by ``dt`` seconds (trapezoidal profile toward the goal)."""
        if dt <= 0:
            return
        if self.get(TORQUE_ENABLE) and not self.shutdown_latched():
            goal = float(self.get(GOAL_POSITION))
            v_max, a = self.limits()
            error = goal - self.position
            if a > 0:
                v_des = np.sign(error) * min(v_max, np.sqrt(2.0 * a * abs(error)))
                dv = np.clip(v_des - self.velocity, -a * dt, a * dt)
                self.velocity += dv
            else:
                self.velocity = np.sign(error) * v_max
            move = self.velocity * dt
            if abs(move) >= abs(error):
                self.position = goal
                self.velocity = 0.0
            else:
                self.position += move
        else:
            self.velocity = 0.0
        self._publish()

    def set_present(self, ticks: float, velocity: float = 0.0) -> None:
        """Hardware in the loop: the simulation owns the present position [ticks]."""
        self.position = float(ticks)
        self.velocity = float(velocity)
        self._publish()

    def _publish(self) -> None:
        self._set(PRESENT_POSITION, int(round(self.position)))
        vel_units = velocity_units(self.velocity)
        self._set(PRESENT_VELOCITY, vel_units)
        # Present current: a holding current plus a term growing with speed [2.69 mA units].
        current = (12 + abs(vel_units) // 4) if self.get(TORQUE_ENABLE) else 0
        self._set(PRESENT_CURRENT, current)
        moving = abs(self.get(GOAL_POSITION) - self.position) > 0.5 and self.get(TORQUE_ENABLE)
        self._set(MOVING, 1 if moving else 0)


@dataclasses.dataclass
class _Fault:
    kind: str
    remaining: int | None  # None: persistent


class BusModel:
    """The bus: servos by ID, the instruction handler and per-ID fault injection. Pure."""

    def __init__(self, ids, *, model_number: int = XM430_W350_MODEL, ticks=None, seed: int = 0):
        ticks = ticks or {}
        self.servos = {i: ServoModel(i, model_number=model_number, ticks=ticks.get(i, CENTER_TICKS))
                       for i in sorted(ids)}
        self.faults: dict[int, _Fault] = {}
        self.rng = np.random.default_rng(seed)
        self.external = False
        self.requests = 0
        # The host port's bit rate when the emulator checks it (None: every servo hears every
        # rate). A servo at another rate hears noise: it neither acts nor answers.
        self.host_baud: int | None = None

    def set_fault(self, dxl_id: int, kind: str | None, count: int | None = None) -> None:
        if kind is None:
            self.faults.pop(dxl_id, None)
            return
        if kind not in FAULT_KINDS:
            raise ValueError(f"fault kind {kind!r} is not one of {FAULT_KINDS}")
        self.faults[dxl_id] = _Fault(kind, count)

    def step(self, dt: float) -> None:
        if not self.external:
            for servo in self.servos.values():
                servo.step(dt)

    def _present(self, dxl_id: int) -> ServoModel | None:
        fault = self.faults.get(dxl_id)
        if fault is not None and fault.kind == "dead":
            return None
        servo = self.servos.get(dxl_id)
        if servo is not None and self.host_baud is not None and \
                BAUD_RATES.get(servo.get(BAUD_RATE)) != self.host_baud:
            return None
        return servo

    def _reply(self, servo: ServoModel, error: int, params: bytes = b"") -> bytes:
        if servo.alert():
            error |= dxp.ERR_ALERT
        packet = dxp.encode_status(servo.dxl_id, error, params)
        fault = self.faults.get(servo.dxl_id)
        if fault is None:
            return packet
        if fault.remaining is not None:
            fault.remaining -= 1
            if fault.remaining <= 0:
                del self.faults[servo.dxl_id]
        if fault.kind == "no_reply":
            return b""
        if fault.kind == "bad_crc":
            return packet[:-2] + bytes([packet[-2] ^ 0x01, packet[-1]])
        if fault.kind == "corrupt":
            i = int(self.rng.integers(8, len(packet)))  # error byte, params or CRC
            return packet[:i] + bytes([packet[i] ^ 0x5A]) + packet[i + 1:]
        if fault.kind == "noise":
            return bytes(self.rng.integers(0, 256, 5, dtype=np.uint8).tolist()) + packet
        return packet

    def handle(self, packet: dxp.Packet) -> bytes:
        """The bytes the bus sends back for one instruction packet (possibly none)."""
        self.requests += 1
        inst, p, target = packet.instruction, packet.params, packet.dxl_id
        broadcast = target == dxp.BROADCAST_ID
        if inst == dxp.SYNC_READ and broadcast and len(p) >= 4:
            address, length = p[0] | p[1] << 8, p[2] | p[3] << 8
            out = b""
            for dxl_id in p[4:]:
                servo = self._present(dxl_id)
                if servo is not None:
                    err, data = servo.read(address, length)
                    out += self._reply(servo, err, data)
            return out
        if inst == dxp.SYNC_WRITE and broadcast and len(p) >= 4:
            address, length = p[0] | p[1] << 8, p[2] | p[3] << 8
            body = p[4:]
            for k in range(0, len(body) - length, length + 1):
                servo = self._present(body[k])
                if servo is not None:
                    servo.write(address, body[k + 1:k + 1 + length])
            return b""
        if inst == dxp.PING and broadcast:
            return b"".join(self._ping(s) for i, s in self.servos.items()
                            if self._present(i) is not None)
        servo = self._present(target)
        if broadcast:
            if inst == dxp.WRITE and len(p) >= 3:
                for i in self.servos:
                    if self._present(i) is not None:
                        self.servos[i].write(p[0] | p[1] << 8, p[2:])
            return b""
        if servo is None:
            return b""
        if inst == dxp.PING:
            return self._ping(servo)
        if inst == dxp.READ:
            if len(p) != 4:
                return self._reply(servo, dxp.ERR_DATA_LENGTH)
            err, data = servo.read(p[0] | p[1] << 8, p[2] | p[3] << 8)
            return self._reply(servo, err, data)
        if inst == dxp.WRITE:
            if len(p) < 3:
                return self._reply(servo, dxp.ERR_DATA_LENGTH)
            return self._reply(servo, servo.write(p[0] | p[1] << 8, p[2:]))
        if inst == dxp.REBOOT:
            reply = self._reply(servo, 0)
            servo.reboot()
            return reply
        return self._reply(servo, dxp.ERR_INSTRUCTION)

    def _ping(self, servo: ServoModel) -> bytes:
        params = dxp.u16(servo.get(MODEL_NUMBER)) + bytes([servo.get(FIRMWARE_VERSION)])
        return self._reply(servo, 0, params)


# -- the process ---------------------------------------------------------------------------------

def pty_baud(fd: int) -> int | None:
    """The bit rate the host set on a pty (Linux TCGETS2: the numeric output speed, standard
    or custom); None where it cannot be read."""
    try:
        raw = fcntl.ioctl(fd, 0x802C542A, bytes(44))  # TCGETS2, struct termios2
    except OSError:
        return None
    return struct.unpack_from("<I", raw, 40)[0]


def _serve(conn, ids, model_number, ticks, seed, step_s, check_baud=False, bauds=None):
    """Process body: a BusModel on a pty, commands from ``conn``; ends on "close" or EOF."""
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    def fresh():
        bus = BusModel(ids, model_number=model_number, ticks=ticks, seed=seed)
        for dxl_id, code in (bauds or {}).items():
            bus.servos[dxl_id]._set(BAUD_RATE, code)
        return bus

    bus = fresh()
    parser = dxp.PacketParser()
    conn.send(os.ttyname(slave))
    last = time.monotonic()
    try:
        while True:
            try:
                ready, _, _ = select.select([master, conn] if master is not None else [conn],
                                            [], [], step_s)
            except InterruptedError:
                continue
            now = time.monotonic()
            bus.step(now - last)
            last = now
            if master is not None and master in ready:
                try:
                    data = os.read(master, 4096)
                except BlockingIOError:
                    data = b""
                except OSError:  # EIO: no process has the slave open (we keep it; defensive)
                    time.sleep(step_s)
                    data = b""
                if check_baud and data:
                    bus.host_baud = pty_baud(slave)
                for packet in parser.feed(data):
                    reply = bus.handle(packet)
                    if reply:
                        _write_all(master, reply)
            if conn in ready:
                received = next_command(conn)
                if received is None:
                    return
                command, args = received
                if command == "reset":
                    bus = fresh()
                    conn.send(None)
                    continue
                if command == "unplug":
                    # The U2D2 pulled out: the pty hangs up (the host reads EOF, writes EIO)
                    # and its path disappears; the process stays to answer commands.
                    if master is not None:
                        os.close(master)
                        os.close(slave)
                        master = slave = None
                    conn.send(None)
                    continue
                conn.send(_command(bus, parser, command, args))
    finally:
        if master is not None:
            os.close(master)
            os.close(slave)


def _write_all(fd: int, data: bytes) -> None:
    while data:
        try:
            n = os.write(fd, data)
        except BlockingIOError:
            select.select([], [fd], [], 0.01)
            continue
        data = data[n:]


def _command(bus: BusModel, parser: dxp.PacketParser, command: str, args: tuple):
    try:
        if command == "fault":
            bus.set_fault(*args)
        elif command == "clear_faults":
            bus.faults.clear()
        elif command == "hardware_error":
            bus.servos[args[0]].set_hardware_error(args[1])
        elif command == "read":
            return bus.servos[args[0]].get(args[1])
        elif command == "write":
            bus.servos[args[0]]._set(args[1], args[2])
        elif command == "external":
            bus.external = bool(args[0])
        elif command == "exchange":
            # Hardware in the loop: set present positions (ticks by ID), return goals and torque.
            for dxl_id, value in args[0].items():
                bus.servos[dxl_id].set_present(value)
            return {i: (s.get(GOAL_POSITION), s.get(TORQUE_ENABLE)) for i, s in bus.servos.items()}
        elif command == "stats":
            return {"requests": bus.requests, "crc_errors": parser.crc_errors,
                    "discarded": parser.discarded}
        else:
            return ValueError(f"unknown emulator command {command!r}")
    except Exception as error:  # returned to the caller, who raises it
        return error
    return None


class EmulatedDynamixelBus(ChildServer):
    """A BusModel of XM430-W350 servos served on a pty by a child process.

    Example::

        with EmulatedDynamixelBus([11, 12, 13, 14]) as bus:
            port = dynamixel_sdk.PortHandler(bus.port)
            ...
            bus.set_fault(12, "no_reply")
    """

    def __init__(self, ids=(11, 12, 13, 14), *, model_number: int = XM430_W350_MODEL,
                 ticks: dict[int, int] | None = None, seed: int = 0, step_s: float = 0.001,
                 check_baud: bool = False, bauds: dict[int, int] | None = None):
        """``check_baud``: a servo answers only when the host's port is set to the bit rate of
        its Baud Rate register (address 8; 3 = 1 Mbit/s by default, ``bauds`` {id: register
        value} sets others, e.g. 1 = 57600, the factory setting)."""
        super().__init__(_serve, (list(ids), model_number, dict(ticks or {}), seed, step_s,
                                  bool(check_baud), dict(bauds or {})),
                         name="Dynamixel emulator")
        self.port: str = self.hello
        self.ids = sorted(ids)

    def set_fault(self, dxl_id: int, kind: str | None, count: int | None = None) -> None:
        """Inject ``kind`` (one of FAULT_KINDS; None clears) into ``dxl_id``'s next ``count``
        replies (None: until cleared)."""
        self._call("fault", dxl_id, kind, count)

    def reset(self) -> None:
        """Power-cycle every servo: factory tables, initial positions, no faults."""
        self._call("reset")

    def clear_faults(self) -> None:
        self._call("clear_faults")

    def unplug(self) -> None:
        """Pull the adapter out: the pty hangs up for good (the host's reads see EOF, its
        writes EIO, the port's path disappears), as an unplugged U2D2 or a power loss."""
        self._call("unplug")

    def set_hardware_error(self, dxl_id: int, bits: int) -> None:
        self._call("hardware_error", dxl_id, bits)

    def read(self, dxl_id: int, field: tuple[int, int]) -> int:
        return self._call("read", dxl_id, field)

    def write(self, dxl_id: int, field: tuple[int, int], value: int) -> None:
        """Set a register directly (bypassing the protocol), e.g. the position limits."""
        self._call("write", dxl_id, field, value)

    def set_external(self, external: bool) -> None:
        """In external mode the servos do not move by themselves (see :meth:`exchange`)."""
        self._call("external", external)

    def exchange(self, present_ticks: dict[int, float]) -> dict[int, tuple[int, int]]:
        """Set present positions [ticks]; return {id: (goal ticks, torque enable)}."""
        return self._call("exchange", present_ticks)

    def stats(self) -> dict:
        return self._call("stats")

