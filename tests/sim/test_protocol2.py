"""Protocol 2.0 framing: checked against the real dynamixel_sdk and thrown random bytes."""

from __future__ import annotations

import dynamixel_sdk as sdk
from hypothesis import given
from hypothesis import strategies as st

from sim.protocol2 import (
    HEADER,
    BadPacket,
    Packet,
    PacketParser,
    build_packet,
    crc16,
    stuff,
    unstuff,
)

PH = sdk.PacketHandler(2.0)
# bytes biased towards the ones that make headers and stuffing
wire_bytes = st.lists(
    st.sampled_from([0xFF, 0xFD, 0x00, 0xFE, 0x55, 0x01, 0x07]) | st.integers(0, 255)
)


def sdk_packet(servo_id: int, instruction: int, params: bytes) -> bytes:
    """The packet the SDK's own txPacket path would put on the wire."""
    length = len(params) + 3
    packet = [0xFF, 0xFF, 0xFD, 0x00, servo_id, length & 0xFF, length >> 8, instruction, *params]
    packet += [0, 0]
    packet = PH.addStuffing(packet)
    total = (packet[5] | packet[6] << 8) + 7
    crc = PH.updateCRC(0, packet, total - 2)
    packet[total - 2 : total] = [crc & 0xFF, crc >> 8]
    return bytes(packet[:total])


def test_crc_matches_the_manuals_example() -> None:
    # e-Manual: PING to ID 1 is FF FF FD 00 01 03 00 01 19 4E
    assert build_packet(1, 0x01) == bytes.fromhex("FFFFFD0001030001194E")
    assert crc16(bytes.fromhex("FFFFFD00010300 01".replace(" ", ""))) == 0x4E19


@given(st.binary(max_size=200))
def test_crc_agrees_with_the_sdk(data: bytes) -> None:
    assert crc16(data) == PH.updateCRC(0, list(data), len(data))


@given(st.integers(0, 253), st.integers(0, 255), st.lists(st.sampled_from([0xFF, 0xFD, 0, 7])))
def test_packets_are_byte_for_byte_the_sdks(
    servo_id: int, instruction: int, params: list[int]
) -> None:
    assert build_packet(servo_id, instruction, bytes(params)) == sdk_packet(
        servo_id, instruction, bytes(params)
    )


def test_stuffing_inserts_fd_after_every_header_pattern() -> None:
    assert stuff(b"\x55\xff\xff\xfd\x01") == b"\x55\xff\xff\xfd\xfd\x01"
    assert stuff(b"\xff\xff\xfd\xff\xff\xfd") == b"\xff\xff\xfd\xfd\xff\xff\xfd\xfd"
    packet = build_packet(2, 0x55, b"\x00\xff\xff\xfd\x00")
    assert HEADER not in packet[4:]  # no header can appear inside a packet


@given(wire_bytes)
def test_unstuff_inverts_stuff(body: list[int]) -> None:
    assert unstuff(stuff(bytes(body))) == bytes(body)


@given(st.integers(0, 252), wire_bytes, wire_bytes, wire_bytes)
def test_parser_finds_a_packet_inside_garbage(
    servo_id: int, params: list[int], before: list[int], after: list[int]
) -> None:
    packet = build_packet(servo_id, 0x03, bytes(params))
    parser = PacketParser()
    found = parser.feed(bytes(before) + packet + bytes(after))
    found += parser.expire() + parser.expire()
    while parser.pending:
        found += parser.expire()
    assert Packet(servo_id, 0x03, bytes(params)) in found


@given(st.lists(st.binary(max_size=64), max_size=20))
def test_parser_never_raises_and_never_holds_more_than_one_packet(chunks: list[bytes]) -> None:
    parser = PacketParser()
    for chunk in chunks:
        for item in parser.feed(chunk):
            assert isinstance(item, Packet | BadPacket)
        assert parser.pending <= 1024
    drained = 0
    while parser.pending:
        parser.expire()
        drained += 1
        assert drained <= 2048  # expire always makes progress


@given(st.integers(1, 9))
def test_truncated_packet_is_dropped_on_expire_and_the_next_one_parses(cut: int) -> None:
    first = build_packet(1, 0x02, b"\x84\x00\x04\x00")
    second = build_packet(2, 0x01)
    parser = PacketParser()
    assert parser.feed(first[:-cut]) == []
    assert parser.pending == len(first) - cut
    found = parser.feed(second)  # the stale header may swallow part of it: then CRC fails
    assert all(isinstance(item, BadPacket) for item in found if item.servo_id == 1)
    while parser.pending:
        found += parser.expire()
    assert Packet(2, 0x01, b"") in found


def test_corrupt_crc_is_reported_with_the_claimed_id() -> None:
    packet = bytearray(build_packet(3, 0x02, b"\x84\x00\x04\x00"))
    packet[-1] ^= 0x01
    parser = PacketParser()
    assert parser.feed(bytes(packet)) == [BadPacket(3, 0x02)]
    assert parser.bad == 1
