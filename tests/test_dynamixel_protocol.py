"""Dynamixel Protocol 2.0 packets: CRC against published packets and the SDK, stuffing, parser.

Property-based (hypothesis): the parser never crashes on any bytes and never accepts a packet
with a corrupted byte; it resynchronises on the next valid packet.
"""

from __future__ import annotations

import dynamixel_sdk
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from palpate.hardware import dynamixel_protocol as dxp


def test_crc_matches_published_packets():
    # ROBOTIS e-Manual, Protocol 2.0 examples: PING to ID 1, and READ of Present Position
    # (address 132, 4 bytes) from ID 1.
    ping = bytes.fromhex("FFFFFD0001030001194E")
    assert dxp.encode(1, dxp.PING) == ping
    read = bytes.fromhex("FFFFFD0001070002840004001D15")
    assert dxp.encode(1, dxp.READ, dxp.u16(132) + dxp.u16(4)) == read


@given(st.binary(max_size=300))
def test_crc_matches_the_sdk_reference(data):
    sdk = dynamixel_sdk.PacketHandler(2.0)
    assert dxp.crc16(data) == sdk.updateCRC(0, list(data), len(data))


@given(st.binary(max_size=200))
def test_stuffing_round_trips_and_hides_every_header(body):
    stuffed = dxp.stuff(body)
    assert dxp.unstuff(stuffed) == body
    # Every FF FF FD in the stuffed body is followed by the stuffing FD: no header can appear.
    i = stuffed.find(b"\xff\xff\xfd")
    while i >= 0:
        assert stuffed[i + 3:i + 4] == b"\xfd"
        i = stuffed.find(b"\xff\xff\xfd", i + 4)


def test_stuffing_of_a_header_inside_the_parameters():
    packet = dxp.encode(1, dxp.WRITE, bytes([0x74, 0x00, 0xFF, 0xFF, 0xFD, 0x00]))
    # LEN counts the inserted FD: instruction 1 + params 6 + stuffing 1 + CRC 2 = 10.
    assert packet[5] | packet[6] << 8 == 10
    assert b"\xff\xff\xfd\xfd" in packet[7:]
    [decoded] = dxp.PacketParser().feed(packet)
    assert decoded.params == bytes([0x74, 0x00, 0xFF, 0xFF, 0xFD, 0x00])


ids = st.integers(0, 0xFD)
instructions = st.sampled_from([dxp.PING, dxp.READ, dxp.WRITE, dxp.REBOOT, dxp.SYNC_READ,
                                dxp.SYNC_WRITE])


@given(ids, instructions, st.binary(max_size=64), st.binary(max_size=40))
def test_parser_finds_a_packet_after_garbage(dxl_id, inst, params, garbage):
    packet = dxp.encode(dxl_id, inst, params)
    parser = dxp.PacketParser()
    # Garbage may end in a partial header or a bogus length; the stream then goes on with zeros.
    out = parser.feed(garbage + packet) + parser.feed(bytes(1100))
    # (40 random bytes forming a CRC-valid packet of their own has odds below 2^-16.)
    assert out == [dxp.Packet(dxl_id, inst, params)]


@given(ids, st.binary(max_size=32), st.integers(0, 10_000), st.integers(1, 255))
def test_parser_never_accepts_a_corrupted_packet(dxl_id, params, where, flip):
    packet = bytearray(dxp.encode_status(dxl_id, 0, params))
    i = where % len(packet)
    packet[i] ^= flip
    good = dxp.encode_status(7, 0, b"\x01\x02")
    parser = dxp.PacketParser()
    out = parser.feed(bytes(packet)) + parser.feed(good) + parser.feed(bytes(1100))
    # Only the valid packet that follows comes out: the corrupted one is dropped, not "repaired".
    assert out == [dxp.Packet(7, dxp.STATUS, b"\x01\x02", error=0)]


@settings(max_examples=300)
@given(st.lists(st.binary(max_size=64), max_size=8))
def test_parser_never_crashes_and_only_returns_crc_valid_packets(chunks):
    parser = dxp.PacketParser()
    for chunk in chunks:
        for packet in parser.feed(chunk):
            # Re-encoding reproduces a CRC-valid packet with the same content.
            if packet.instruction == dxp.STATUS:
                again = dxp.encode_status(packet.dxl_id, packet.error, packet.params)
            else:
                again = dxp.encode(packet.dxl_id, packet.instruction, packet.params)
            assert dxp.PacketParser().feed(again) == [packet]


def test_status_packet_layout():
    packet = dxp.encode_status(12, dxp.ERR_ALERT | dxp.ERR_DATA_LIMIT, b"\xaa")
    assert packet[:4] == dxp.HEADER and packet[4] == 12 and packet[7] == dxp.STATUS
    assert packet[8] == 0x86 and packet[9] == 0xAA
    assert packet[5] | packet[6] << 8 == len(packet) - 7


def test_encode_rejects_an_id_out_of_range():
    with pytest.raises(ValueError, match="300"):
        dxp.encode(300, dxp.PING)


def test_seek_marker_keeps_only_what_may_start_a_marker():
    from palpate.hardware.framing import seek_marker

    marker = b"\xff\xff\xfd"
    buf = bytearray(b"\x01\x02\xff\xff\xfd\x00")
    assert seek_marker(buf, marker) == 2 and buf == bytearray(b"\xff\xff\xfd\x00")
    buf = bytearray(b"\x01\xff\xff")        # a partial header at the end waits for more
    assert seek_marker(buf, marker) == 1 and buf == bytearray(b"\xff\xff")
    buf = bytearray(b"\x01\xff\x02\xff")
    assert seek_marker(buf, marker) == 3 and buf == bytearray(b"\xff")
    buf = bytearray(b"\x01\x02\xfd")         # nothing of a header: all dropped
    assert seek_marker(buf, marker) == 3 and buf == bytearray()
