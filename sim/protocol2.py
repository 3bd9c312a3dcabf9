"""Dynamixel Protocol 2.0 framing, from the servo's side of the wire.

Packet layout (ROBOTIS e-Manual, Protocol 2.0)::

    FF FF FD 00 | ID | LEN_L LEN_H | INST | PARAM ... | CRC_L CRC_H

``LEN`` counts the bytes after itself (instruction, stuffed parameters, CRC).
The CRC is CRC-16 with polynomial 0x8005 (no reflection, initial value 0),
computed over everything before it as transmitted, that is after byte
stuffing.  Stuffing: wherever ``FF FF FD`` appears from the instruction byte
on, an extra ``FD`` follows it on the wire, so a header can never appear inside
a packet.  A status packet is ``INST = 0x55`` with the error byte as its first
parameter.

:class:`PacketParser` turns a byte stream into packets.  It never raises and
never waits: garbage before a header is skipped (and counted), a packet whose
CRC fails or whose length is impossible is reported as a :class:`BadPacket` and
the parser resynchronises one byte later, and a truncated packet waits in the
buffer until :meth:`PacketParser.expire` discards it (the emulator calls that
when the line has been quiet for a while, as the servo firmware's own packet
timeout does).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "BROADCAST_ID",
    "HEADER",
    "BadPacket",
    "Packet",
    "PacketParser",
    "build_packet",
    "crc16",
    "stuff",
    "unstuff",
]

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
STATUS = 0x55
#: Largest packet accepted (the SDK's TXPACKET_MAX_LEN); a longer LEN is garbage.
MAX_PACKET = 1024


def _crc_table() -> tuple[int, ...]:
    table = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


_TABLE = _crc_table()


def crc16(data: bytes | bytearray, crc: int = 0) -> int:
    """CRC-16 (poly 0x8005, MSB first, initial ``crc``) of ``data``."""
    for byte in data:
        crc = ((crc << 8) ^ _TABLE[((crc >> 8) ^ byte) & 0xFF]) & 0xFFFF
    return crc


def stuff(body: bytes | bytearray) -> bytes:
    """``body`` (instruction and parameters) as sent: ``FD`` after every ``FF FF FD``."""
    out = bytearray()
    for byte in body:
        out.append(byte)
        if byte == 0xFD and out[-3:-1] == b"\xff\xff":
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes | bytearray) -> bytes:
    """Inverse of :func:`stuff`: drop the ``FD`` that follows each ``FF FF FD``."""
    out = bytearray()
    i = 0
    while i < len(body):
        out.append(body[i])
        stuffed = body[i] == 0xFD and out[-3:-1] == b"\xff\xff"
        if stuffed and i + 1 < len(body) and body[i + 1] == 0xFD:
            i += 1  # skip the stuffing byte
        i += 1
    return bytes(out)


def build_packet(servo_id: int, instruction: int, params: bytes | bytearray = b"") -> bytes:
    """A complete packet on the wire: header, ID, length, stuffed body, CRC."""
    body = stuff(bytes([instruction]) + bytes(params))
    length = len(body) + 2
    head = HEADER + bytes([servo_id, length & 0xFF, length >> 8])
    crc = crc16(head + body)
    return head + body + bytes([crc & 0xFF, crc >> 8])


@dataclass(frozen=True)
class Packet:
    """A packet that arrived whole with a good CRC (parameters unstuffed)."""

    servo_id: int
    instruction: int
    params: bytes


@dataclass(frozen=True)
class BadPacket:
    """A framed packet that failed its CRC: the ID and instruction it claimed."""

    servo_id: int
    instruction: int


class PacketParser:
    """Incremental Protocol 2.0 parser: bytes in, packets out, never an exception."""

    def __init__(self) -> None:
        self._buf = bytearray()
        #: Bytes skipped while looking for a header.
        self.skipped = 0
        #: Packets that failed their CRC or claimed an impossible length.
        self.bad = 0

    @property
    def pending(self) -> int:
        """Bytes held back waiting for the rest of a packet."""
        return len(self._buf)

    def feed(self, data: bytes | bytearray) -> list[Packet | BadPacket]:
        """Add bytes from the line; return the packets they complete, in order."""
        self._buf += data
        out: list[Packet | BadPacket] = []
        buf = self._buf
        while True:
            start = buf.find(HEADER)
            if start < 0:
                # keep a possible partial header at the end
                keep = 0
                for k in (3, 2, 1):
                    if len(buf) >= k and buf[-k:] == HEADER[:k]:
                        keep = k
                        break
                self.skipped += len(buf) - keep
                del buf[: len(buf) - keep]
                break
            if start:
                self.skipped += start
                del buf[:start]
            if len(buf) < 7:
                break
            length = buf[5] | (buf[6] << 8)
            total = 7 + length
            if length < 3 or total > MAX_PACKET:
                self.bad += 1
                del buf[:1]
                continue
            if len(buf) < total:
                break
            raw = bytes(buf[:total])
            crc = raw[-2] | (raw[-1] << 8)
            if crc16(raw[:-2]) != crc:
                self.bad += 1
                out.append(BadPacket(raw[4], raw[7]))
                del buf[:1]
                continue
            body = unstuff(raw[7:-2])
            out.append(Packet(raw[4], body[0], body[1:]))
            del buf[:total]
        return out

    def expire(self) -> list[Packet | BadPacket]:
        """Give up on a truncated packet at the front of the buffer.

        Drops its first byte and parses on from there, so a whole packet that
        arrived behind the truncated one is still found; returns what that yields.
        """
        if not self._buf:
            return []
        del self._buf[:1]
        self.skipped += 1
        return self.feed(b"")
