"""Dynamixel Protocol 2.0 packets: CRC-16, byte stuffing, encoding and a resynchronising parser.

Written from the public protocol description (ROBOTIS e-Manual, "Protocol 2.0"); no SDK code.

A packet on the wire::

    FF FF FD 00 | ID | LEN_L LEN_H | INST | PARAM ... | CRC_L CRC_H

- ``LEN`` counts the bytes after itself: instruction, (stuffed) parameters and the CRC.
- Status packets use instruction 0x55 and carry an error byte before their parameters.
- Byte stuffing: inside instruction+parameters, every ``FF FF FD`` is sent as ``FF FF FD FD``
  so that a header can never appear inside a packet.
- CRC-16 with polynomial 0x8005, initial value 0, no reflection, no final XOR, computed over the
  transmitted (stuffed) bytes from the first header byte to the last parameter.

This module is pure (bytes in, bytes/objects out); the emulator and the tests use it, the arm
interface itself talks through dynamixel-sdk.
"""

from __future__ import annotations

import dataclasses

from palpate.hardware.crc import crc16_table, crc16_update
from palpate.hardware.framing import seek_marker

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
MAX_ID = 252

# Instructions.
PING = 0x01
READ = 0x02
WRITE = 0x03
REG_WRITE = 0x04
ACTION = 0x05
FACTORY_RESET = 0x06
REBOOT = 0x08
CLEAR = 0x10
STATUS = 0x55
SYNC_READ = 0x82
SYNC_WRITE = 0x83
FAST_SYNC_READ = 0x8A
BULK_READ = 0x92
BULK_WRITE = 0x93

# Error field of a status packet: bit 7 is the hardware alert, bits 0-6 the error number.
ERR_RESULT_FAIL = 0x01
ERR_INSTRUCTION = 0x02
ERR_CRC = 0x03
ERR_DATA_RANGE = 0x04
ERR_DATA_LENGTH = 0x05
ERR_DATA_LIMIT = 0x06
ERR_ACCESS = 0x07
ERR_ALERT = 0x80


_CRC_TABLE = crc16_table(0x8005)


def crc16(data: bytes | bytearray, crc: int = 0) -> int:
    """CRC-16 of Protocol 2.0 (polynomial 0x8005, MSB first, init 0), as an int 0..65535."""
    return crc16_update(_CRC_TABLE, data, crc)


def stuff(body: bytes) -> bytes:
    """Insert a 0xFD after every ``FF FF FD`` in ``body`` (instruction and parameters)."""
    out = bytearray()
    for byte in body:
        out.append(byte)
        if byte == 0xFD and len(out) >= 3 and out[-3] == 0xFF and out[-2] == 0xFF:
            # Only count an FF FF FD made of original bytes, not one ending in a stuffed FD.
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes) -> bytes:
    """Remove the 0xFD that :func:`stuff` inserted after each ``FF FF FD``."""
    out = bytearray()
    i = 0
    n = len(body)
    while i < n:
        out.append(body[i])
        if (body[i] == 0xFD and len(out) >= 3 and out[-3] == 0xFF and out[-2] == 0xFF
                and i + 1 < n and body[i + 1] == 0xFD):
            i += 1  # skip the stuffed byte
        i += 1
    return bytes(out)


def encode(dxl_id: int, instruction: int, params: bytes = b"") -> bytes:
    """A complete packet (header, stuffing, length, CRC) for ``dxl_id`` and ``instruction``."""
    if not 0 <= dxl_id <= 0xFE:
        raise ValueError(f"Dynamixel ID {dxl_id} is outside 0..254")
    body = stuff(bytes([instruction]) + bytes(params))
    length = len(body) + 2
    packet = HEADER + bytes([dxl_id, length & 0xFF, length >> 8]) + body
    crc = crc16(packet)
    return packet + bytes([crc & 0xFF, crc >> 8])


def encode_status(dxl_id: int, error: int, params: bytes = b"") -> bytes:
    """A status (reply) packet: instruction 0x55, the error byte, then the parameters."""
    return encode(dxl_id, STATUS, bytes([error & 0xFF]) + bytes(params))


@dataclasses.dataclass(frozen=True)
class Packet:
    """A decoded packet: the ID, the instruction and the unstuffed parameters.

    For a status packet (instruction 0x55), ``error`` is the error byte and ``params`` follow it.
    """

    dxl_id: int
    instruction: int
    params: bytes
    error: int = 0


class PacketParser:
    """Turn a byte stream into packets; resynchronise on the header after garbage.

    ``feed(data)`` returns the packets completed by ``data``. A packet whose CRC fails is counted
    in ``crc_errors`` and dropped; bytes that cannot start a packet are counted in ``discarded``.
    Nothing is ever returned that did not pass its CRC.
    """

    # Longest packet we accept (the SDK's limit for received packets is 1024 bytes of LEN).
    MAX_LENGTH = 1024

    def __init__(self):
        self._buf = bytearray()
        self.crc_errors = 0
        self.discarded = 0
        self.packets = 0

    def feed(self, data: bytes) -> list[Packet]:
        self._buf.extend(data)
        out: list[Packet] = []
        buf = self._buf
        while True:
            # At the next header (or a partial one, at most two bytes: wait for more).
            self.discarded += seek_marker(buf, HEADER[:3])
            if len(buf) < 7:
                break
            length = buf[5] | (buf[6] << 8)
            if buf[3] != 0x00 or buf[4] > 0xFE or length < 3 or length > self.MAX_LENGTH:
                self.discarded += 1
                del buf[0]
                continue
            total = 7 + length
            if len(buf) < total:
                break
            frame = bytes(buf[:total])
            crc = frame[-2] | (frame[-1] << 8)
            if crc16(frame[:-2]) != crc:
                self.crc_errors += 1
                del buf[0]  # resynchronise: the next header may start inside this one
                continue
            del buf[:total]
            body = unstuff(frame[7:-2])
            instruction = body[0]
            if instruction == STATUS:
                if len(body) < 2:
                    self.discarded += total
                    continue
                out.append(Packet(frame[4], instruction, body[2:], error=body[1]))
            else:
                out.append(Packet(frame[4], instruction, body[1:]))
            self.packets += 1
        return out


def u16(value: int) -> bytes:
    return int(value & 0xFFFF).to_bytes(2, "little")


def u32(value: int) -> bytes:
    return int(value & 0xFFFFFFFF).to_bytes(4, "little")
