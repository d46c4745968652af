"""Bring-up of the arm's Dynamixel bus: which servos answer, at which ID and bit rate
(``palpate arm scan``).

:func:`scan_arm` sends one broadcast PING (Protocol 2.0, dynamixel-sdk ``broadcastPing``: every
servo at that rate answers with its model number and firmware version, so IDs 0-252 cost one
packet and at most about 0.8 s plus the reply time per rate) at each standard bit rate of the
XM430-W350's Baud Rate register, the expected 1 Mbit/s first. It reports every servo found,
names its model, and says what to change so that the OpenMANIPULATOR-X's IDs 11-14 (joints
1-4, from the base) and 15 (gripper) answer at 1 Mbit/s, the setting ``palpate deploy``
expects. It also reads the FTDI latency timer of a U2D2 (Linux sysfs) and says when it is not
1 ms.

Facts (ROBOTIS e-Manual, XM430-W350; OpenMANIPULATOR-X): Baud Rate (address 8) 0 = 9600,
1 = 57600 (factory), 2 = 115200, 3 = 1M, 4 = 2M, 5 = 3M, 6 = 4M, 7 = 4.5M; ID (address 7),
factory 1; both in EEPROM (written with the torque off).
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import dynamixel_sdk

from palpate.errors import SafetyStop
from palpate.hardware.xm430 import MODEL as XM430_MODEL
from palpate.ports import hold_port

# Baud Rate register values (address 8) and their rates; scanned in this order.
BAUD_REGISTER = {1_000_000: 3, 57_600: 1, 115_200: 2, 2_000_000: 4, 3_000_000: 5,
                 4_000_000: 6, 9_600: 0, 4_500_000: 7}
STANDARD_BAUDS = tuple(BAUD_REGISTER)
EXPECTED_IDS = {11: "joint1", 12: "joint2", 13: "joint3", 14: "joint4", 15: "gripper"}
EXPECTED_BAUD = 1_000_000
# Model numbers of Protocol 2.0 servos (ROBOTIS e-Manual, each model's control table).
MODEL_NAMES = {XM430_MODEL: "XM430-W350", 1030: "XM430-W210", 1000: "XH430-W350",
               1010: "XH430-W210", 1060: "XL430-W250", 1090: "2XL430-W250",
               1070: "XC430-W150", 1080: "XC430-W240", 1120: "XM540-W270",
               1130: "XM540-W150", 1190: "XL330-M077", 1200: "XL330-M288"}
SYSFS_USB_SERIAL = Path("/sys/bus/usb-serial/devices")


@dataclasses.dataclass(frozen=True)
class FoundServo:
    baud: int
    dxl_id: int
    model: int
    firmware: int

    @property
    def model_name(self) -> str:
        return MODEL_NAMES.get(self.model, f"unknown model {self.model}")


@dataclasses.dataclass
class ArmScan:
    port: str
    servos: list = dataclasses.field(default_factory=list)
    bauds_scanned: list = dataclasses.field(default_factory=list)
    bauds_unsupported: list = dataclasses.field(default_factory=list)
    corrupt_bauds: list = dataclasses.field(default_factory=list)
    latency_timer_ms: int | None = None
    advice: list = dataclasses.field(default_factory=list)
    notes: list = dataclasses.field(default_factory=list)

    @property
    def ready(self) -> bool:
        """IDs 11-15 all at 1 Mbit/s, nothing else on the bus, nothing to fix."""
        return not self.advice


def latency_timer_ms(port: str, sysfs: Path = SYSFS_USB_SERIAL) -> int | None:
    """The FTDI latency timer [ms] of a USB serial port (Linux), None when there is none."""
    name = Path(os.path.realpath(port)).name
    path = Path(sysfs) / name / "latency_timer"
    try:
        return int(path.read_text().strip())
    except (OSError, ValueError):
        return None


def scan_arm(port: str, *, bauds=STANDARD_BAUDS, sysfs: Path = SYSFS_USB_SERIAL) -> ArmScan:
    """Broadcast-ping every rate in ``bauds`` on ``port``; the servos found and the advice."""

    with hold_port(port, what="the Dynamixel bus"):  # never beside a running deploy
        return _scan(dynamixel_sdk, port, bauds, sysfs)


def _scan(dynamixel_sdk, port: str, bauds, sysfs: Path) -> ArmScan:
    result = ArmScan(port=port, latency_timer_ms=latency_timer_ms(port, sysfs))
    handler = dynamixel_sdk.PortHandler(port)
    try:
        opened = handler.openPort()
    except Exception as error:  # pyserial: SerialException (an OSError) or ValueError
        raise SafetyStop(f"cannot open the Dynamixel port {port}: {error}; check --arm-port "
                         "(a U2D2 is /dev/ttyUSB*, `ls /dev/serial/by-id` names it) and that "
                         "you may use it (the dialout group)") from error
    if not opened:
        raise SafetyStop(f"cannot open the Dynamixel port {port}; check --arm-port")
    packet = dynamixel_sdk.PacketHandler(2.0)
    try:
        for baud in bauds:
            try:
                ok = handler.setBaudRate(baud)
            except Exception:  # a rate the adapter (or pty) refuses
                ok = False
            if not ok:
                result.bauds_unsupported.append(baud)
                continue
            result.bauds_scanned.append(baud)
            found, comm = packet.broadcastPing(handler)
            for dxl_id, (model, firmware) in sorted(found.items()):
                result.servos.append(FoundServo(baud, int(dxl_id), int(model), int(firmware)))
            if comm == dynamixel_sdk.COMM_RX_CORRUPT:
                result.corrupt_bauds.append(baud)
    finally:
        handler.closePort()
    result.notes = notes(result)
    result.advice = advise(result)
    return result


def rate_blind(scan: ArmScan) -> bool:
    """Whether the same servos (ID and model) answered at every rate scanned (more than one):
    a real bus cannot (a servo hears one rate only), a port that ignores the bit rate can (a
    pseudo-terminal or an emulator that does not check it)."""
    found = [{(s.dxl_id, s.model) for s in scan.servos if s.baud == b} for b in scan.bauds_scanned]
    return len(found) > 1 and bool(found[0]) and all(f == found[0] for f in found)


def _judged_servos(scan: ArmScan) -> list:
    """The servos the advice judges: all of them, or on a rate-blind port only those found at
    the expected rate (else at the first rate scanned), each once."""
    if not rate_blind(scan):
        return scan.servos
    rate = EXPECTED_BAUD if EXPECTED_BAUD in scan.bauds_scanned else scan.bauds_scanned[0]
    return [s for s in scan.servos if s.baud == rate]


def notes(scan: ArmScan) -> list[str]:
    """What the scan found that needs no change, as sentences."""
    if not rate_blind(scan):
        return []
    ids = sorted({s.dxl_id for s in scan.servos})
    rate = EXPECTED_BAUD if EXPECTED_BAUD in scan.bauds_scanned else scan.bauds_scanned[0]
    return [f"the same servos (IDs {', '.join(map(str, ids))}) answered at every rate scanned, "
            "which servos on a real bus cannot (each hears one rate): this port ignores the bit "
            "rate (a pseudo-terminal or an emulator, not a U2D2), so the scan is judged at "
            f"{rate:,} bit/s only."]


def advise(scan: ArmScan) -> list[str]:
    """What to change, as sentences (empty: the arm is set up as palpate deploy expects)."""
    out = []
    servos = _judged_servos(scan)
    if not servos:
        out.append(f"no servo answered on {scan.port} at any of "
                   f"{', '.join(f'{b:,}' for b in scan.bauds_scanned)} bit/s. Likely causes: no "
                   "power (the servos need 12 V through the U2D2 Power Hub; USB powers only the "
                   "U2D2, and each servo's LED flashes once at power-on), the cable not in the "
                   "U2D2's 3-pin TTL connector, or not the U2D2's port.")
    right = {s.dxl_id: s for s in servos if s.baud == EXPECTED_BAUD and s.dxl_id in EXPECTED_IDS}
    for dxl_id, name in EXPECTED_IDS.items():
        s = right.get(dxl_id)
        if s is not None and s.model != XM430_MODEL:
            out.append(f"ID {dxl_id} ({name}) is a {s.model_name}, the OpenMANIPULATOR-X has "
                       f"{MODEL_NAMES[XM430_MODEL]} (model {XM430_MODEL}); set "
                       "hardware.model_number in the scenario if this is intended.")
    strays = [s for s in servos if s.baud != EXPECTED_BAUD or s.dxl_id not in EXPECTED_IDS]
    for s in strays:
        factory = " (the factory setting)" if (s.dxl_id, s.baud) == (1, 57_600) else ""
        out.append(f"ID {s.dxl_id} at {s.baud:,} bit/s{factory}: {s.model_name}, firmware "
                   f"v{s.firmware}; it must be one of IDs 11-15 at 1,000,000 bit/s.")
    missing = [i for i in EXPECTED_IDS if i not in right]
    if missing and servos:
        out.append("missing at 1,000,000 bit/s: " + ", ".join(
            f"ID {i} ({EXPECTED_IDS[i]})" for i in missing) + ".")
    if strays or (missing and servos):
        out.append("To set a servo: connect it alone to the U2D2 (one servo on the bus, so IDs "
                   "cannot clash), open DYNAMIXEL Wizard 2.0 (or dynamixel-sdk), torque off, "
                   "write ID (address 7) = 11..14 for joint1..joint4 from the base, 15 for the "
                   "gripper, then Baud Rate (address 8) = 3 (1 Mbit/s); reconnect the chain "
                   "and run this scan again.")
    for baud in scan.corrupt_bauds:
        out.append(f"replies at {baud:,} bit/s were corrupt: two servos may share an ID "
                   "(connect them one at a time), or the cable is poor.")
    if scan.latency_timer_ms is not None and scan.latency_timer_ms > 1:
        out.append(f"the U2D2's FTDI latency timer is {scan.latency_timer_ms} ms, so every reply "
                   "waits up to that long: set 1 ms (echo 1 | sudo tee /sys/bus/usb-serial/"
                   f"devices/{Path(os.path.realpath(scan.port)).name}/latency_timer; ROBOTIS's "
                   "udev rule makes it permanent).")
    return out


def format_scan(scan: ArmScan) -> str:
    lines = [f"Dynamixel bus on {scan.port}: scanned "
             f"{', '.join(f'{b:,}' for b in scan.bauds_scanned)} bit/s (broadcast PING, "
             "IDs 0-252)"]
    if scan.bauds_unsupported:
        lines.append("  not settable on this port: "
                     + ", ".join(f"{b:,}" for b in scan.bauds_unsupported) + " bit/s")
    for s in scan.servos:
        role = EXPECTED_IDS.get(s.dxl_id, "")
        lines.append(f"  ID {s.dxl_id:3d} at {s.baud:>9,} bit/s: {s.model_name} (model "
                     f"{s.model}), firmware v{s.firmware}" + (f"  [{role}]" if role else ""))
    if scan.latency_timer_ms is not None:
        lines.append(f"  FTDI latency timer: {scan.latency_timer_ms} ms")
    if scan.ready:
        lines.append("ready: IDs 11-15 answer at 1,000,000 bit/s; next: palpate deploy "
                     f"--arm-port {scan.port} --sensor-port PORT --dry-run")
    lines += [f"note: {n}" for n in scan.notes]
    lines += [f"to do: {a}" for a in scan.advice]
    return "\n".join(lines)
