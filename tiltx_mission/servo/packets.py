"""dynamixel-sdk's Protocol 2.0 packet handler with its two per-byte Python loops replaced.

:class:`FastPacketHandler` is the SDK's ``Protocol2PacketHandler`` (every instruction, every
status check is the SDK's) with:

* ``updateCRC``: the SDK builds its 256-entry table as a new list on every call and runs a
  byte-wise loop; here :func:`~tiltx_mission.servo.protocol.crc16` (two bytes per step) over the
  same bytes — the same CRC (``tests/servo/test_protocol.py`` checks them against each other);
* ``addStuffing``: the SDK allocates a 1024-entry list and copies the packet through it byte by
  byte for every packet it sends, also when there is nothing to stuff; here a packet whose
  instruction and parameters hold no ``FF FF FD`` is left as it is (what the SDK's loop leaves),
  and any other packet goes through the SDK's own ``addStuffing``, so the bytes on the line are
  the SDK's in every case.

At 100 Hz (a goal sync write and a state read request per servo tick, the fast sync read's
reply checked) these two were most of the bus thread's Python work
(``benchmarks/bench_servo_loop.py``, docs/pi_budget.md)."""

from __future__ import annotations

from typing import Any

from dynamixel_sdk.protocol2_packet_handler import PKT_INSTRUCTION, PKT_LENGTH_H, PKT_LENGTH_L, Protocol2PacketHandler

from tiltx_mission.servo import protocol as proto

_STUFF_PATTERN = b"\xff\xff\xfd"


class FastPacketHandler(Protocol2PacketHandler):
    """The SDK's Protocol 2.0 packet handler, its CRC and its stuffing check done without a
    per-byte Python loop (see the module docstring)."""

    def updateCRC(self, crc_accum: int, data_blk_ptr: Any, data_blk_size: int) -> int:
        return proto.crc16(bytes(data_blk_ptr[:data_blk_size]), crc_accum)

    def addStuffing(self, packet: list[int]) -> list[int]:
        length = packet[PKT_LENGTH_L] | packet[PKT_LENGTH_H] << 8
        # the SDK looks for FF FF FD ending at each byte from the instruction to the last one
        # before the CRC, the two bytes before it included (the length's)
        body = bytes(packet[PKT_INSTRUCTION - 2 : PKT_INSTRUCTION + length - 2])
        if _STUFF_PATTERN not in body:
            return packet
        return super().addStuffing(packet)
