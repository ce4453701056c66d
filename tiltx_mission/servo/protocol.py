"""Dynamixel Protocol 2.0 framing: CRC-16, byte stuffing, instruction and status packets.

Used by the emulator (which must speak the protocol itself) and by the driver's own status-packet
parsing. The driver sends and receives through dynamixel-sdk; this module is an independent
implementation, and the tests check the two agree byte for byte.

Packet layout (ROBOTIS e-manual, Protocol 2.0)::

    FF FF FD 00 | ID | LEN_L LEN_H | INST | PARAM... | CRC_L CRC_H

``LEN`` counts the bytes after itself (instruction + parameters + CRC). The CRC is CRC-16 with
polynomial 0x8005 (not reflected, initial value 0) over everything before it, computed on the
stuffed packet. Byte stuffing: wherever ``FF FF FD`` appears from the instruction on, an extra
``FD`` is inserted (and counted in ``LEN``), so the header pattern never appears inside a packet.
A status packet has ``INST = 0x55`` and an error byte before its parameters: bit 7 is the alert
(a hardware error is pending, see register 70), bits 0..6 the error number of this instruction.
"""

from __future__ import annotations

import array
import struct
from dataclasses import dataclass

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
MAX_ID = 0xFC

INST_PING = 0x01
INST_READ = 0x02
INST_WRITE = 0x03
INST_REG_WRITE = 0x04
INST_ACTION = 0x05
INST_FACTORY_RESET = 0x06
INST_REBOOT = 0x08
INST_CLEAR = 0x10
INST_STATUS = 0x55
INST_SYNC_READ = 0x82
INST_SYNC_WRITE = 0x83
INST_FAST_SYNC_READ = 0x8A
INST_BULK_READ = 0x92
INST_BULK_WRITE = 0x93
INST_FAST_BULK_READ = 0x9A

# Error numbers (bits 0..6 of a status packet's error byte)
ERR_NONE = 0
ERR_RESULT_FAIL = 1
ERR_INSTRUCTION = 2
ERR_CRC = 3
ERR_DATA_RANGE = 4
ERR_DATA_LENGTH = 5
ERR_DATA_LIMIT = 6
ERR_ACCESS = 7
ERR_ALERT = 0x80

ERROR_NAMES = {
    ERR_RESULT_FAIL: "result fail",
    ERR_INSTRUCTION: "instruction error",
    ERR_CRC: "CRC error",
    ERR_DATA_RANGE: "data range error",
    ERR_DATA_LENGTH: "data length error",
    ERR_DATA_LIMIT: "data limit error",
    ERR_ACCESS: "access error",
}


def _make_crc_table() -> list[int]:
    table = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return table


CRC_TABLE = _make_crc_table()


def _make_crc_table16() -> tuple[int, ...]:
    """The CRC after feeding a big-endian 16-bit word ``w`` into a zero register: the register
    is 16 bits wide, so ``crc' = TABLE16[crc ^ w]`` takes two bytes per step. A tuple (about
    2.4 MB of int objects), not an ``array('H')`` (128 KiB): indexing an array makes a new int
    each time, and the lookup is the inner loop of every packet's CRC (about 40 % faster)."""
    out = array.array("H")
    for hi in range(256):
        a = CRC_TABLE[hi]
        base, row = (a << 8) & 0xFF00, a >> 8
        out.extend([base ^ CRC_TABLE[row ^ lo] for lo in range(256)])
    return tuple(out)


CRC_TABLE16 = _make_crc_table16()


def crc16(data: bytes | bytearray | memoryview, crc: int = 0) -> int:
    """CRC-16/BUYPASS (poly 0x8005, init 0, no reflection), as Protocol 2.0 uses; ``crc``
    continues a running CRC. Two bytes per step (:data:`CRC_TABLE16`): about six times faster
    than a byte-wise loop in pure Python. It runs on every packet the emulator hears and sends,
    and on each segment of the driver's fast sync reads."""
    if len(data) & 1:
        crc = ((crc << 8) & 0xFF00) ^ CRC_TABLE[(crc >> 8) ^ data[0]]
        data = data[1:]
    table = CRC_TABLE16
    for w in struct.unpack(f">{len(data) >> 1}H", data):
        crc = table[crc ^ w]
    return crc


def stuff(body: bytes | bytearray) -> bytes:
    """Insert an ``FD`` after every ``FF FF FD`` in ``body`` (instruction + parameters)."""
    out = bytearray()
    for b in body:
        out.append(b)
        if b == 0xFD and len(out) >= 3 and out[-2] == 0xFF and out[-3] == 0xFF:
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes | bytearray) -> bytes:
    """Remove the ``FD`` inserted after each ``FF FF FD``."""
    out = bytearray()
    i = 0
    n = len(body)
    while i < n:
        b = body[i]
        out.append(b)
        if b == 0xFD and len(out) >= 3 and out[-2] == 0xFF and out[-3] == 0xFF and i + 1 < n and body[i + 1] == 0xFD:
            i += 1  # skip the stuffed FD
        i += 1
    return bytes(out)


def build_packet(dxl_id: int, instruction: int, params: bytes | bytearray = b"", *, stuffing: bool = True) -> bytes:
    """A complete packet (header, id, length, instruction, stuffed parameters, CRC)."""
    body = bytes([instruction]) + bytes(params)
    if stuffing:
        # The pattern may span the id/length bytes and the instruction in theory; like the SDK we
        # stuff from the instruction on, which is where parameters can create it.
        body = stuff(body)
    length = len(body) + 2
    head = HEADER + bytes([dxl_id, length & 0xFF, length >> 8])
    pkt = head + body
    crc = crc16(pkt)
    return pkt + bytes([crc & 0xFF, crc >> 8])


def build_status(dxl_id: int, error: int, params: bytes | bytearray = b"") -> bytes:
    return build_packet(dxl_id, INST_STATUS, bytes([error & 0xFF]) + bytes(params))


@dataclass(frozen=True)
class Packet:
    id: int
    instruction: int
    params: bytes  # unstuffed parameters (for a status packet: error byte first)
    raw: bytes

    @property
    def error(self) -> int:
        return self.params[0] if self.instruction == INST_STATUS and self.params else 0


class PacketParser:
    """Incremental parser: feed bytes, get whole packets. Bad CRCs are counted and skipped
    (a real servo ignores a packet whose CRC does not match)."""

    def __init__(self) -> None:
        self.buf = bytearray()
        self.crc_errors = 0

    def feed(self, data: bytes) -> list[Packet]:
        self.buf.extend(data)
        out: list[Packet] = []
        buf = self.buf
        while True:
            start = buf.find(HEADER[:3])
            if start < 0:
                # keep a possible partial header at the end
                keep = 2 if buf.endswith(b"\xff\xff") else (1 if buf.endswith(b"\xff") else 0)
                del buf[: len(buf) - keep]
                return out
            if start:
                del buf[:start]
            if len(buf) < 7:
                return out
            if buf[3] != 0x00:  # FF FF FD FD ... is a stuffed sequence, not a header
                del buf[:1]
                continue
            length = buf[5] | (buf[6] << 8)
            if length < 3 or length > 1024:
                del buf[:1]
                continue
            total = 7 + length
            if len(buf) < total:
                return out
            pkt = bytes(buf[:total])
            crc = pkt[-2] | (pkt[-1] << 8)
            if crc16(pkt[:-2]) != crc:
                self.crc_errors += 1
                del buf[:1]
                continue
            del buf[:total]
            body = unstuff(pkt[7:-2])
            out.append(Packet(id=pkt[4], instruction=body[0], params=body[1:], raw=pkt))
