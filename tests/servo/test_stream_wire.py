"""The stream's own packets (the goal sync write and the state read's request of every cycle,
built by ``protocol.build_packet`` instead of the SDK's list-by-list code) are byte for byte what
dynamixel-sdk sends; the fast sync read's reply is taken in one piece when it is whole, and left
to the SDK's ``rxPacket`` otherwise."""

from __future__ import annotations

import os
import random
import struct
import tty

import dynamixel_sdk as sdk
from dynamixel_sdk.protocol2_packet_handler import Protocol2PacketHandler

from tiltx_mission.profile import HardwareProfile
from tiltx_mission.servo import control_table as ct
from tiltx_mission.servo.dynamixel_transport import Transport
from tiltx_mission.servo.port import SelectPortHandler
from tiltx_mission.servo.sim import EmulatedBus


def _read_all(fd: int) -> bytes:
    import select

    out = b""
    wait = 1.0  # for the packet, then for the rest of it
    while select.select([fd], [], [], wait)[0]:
        out += os.read(fd, 4096)
        wait = 0.005
    return out


async def test_the_streams_packets_are_the_sdks_bytes() -> None:
    master, slave = os.openpty()
    tty.setraw(slave)
    name = os.ttyname(slave)
    ids = (1, 2, 3, 4, 5)
    t = Transport(name, 1_000_000, ids, {}, latency_timer_ms=1)
    await t.open()
    ref = sdk.PortHandler(name)
    assert ref.openPort()
    ph = Protocol2PacketHandler()
    try:
        rnd = random.Random(26)
        # goals over the servos' whole ±256 turns, with some whose bytes make FF FF FD (which
        # dynamixel-sdk does not stuff in an instruction packet: neither do we)
        special = [-131073, -3, 0xFDFFFF, -1]
        for k in range(200):
            goals = [special[k % 4] if k % 5 == 0 else rnd.randint(-1_048_575, 1_048_575) for _ in ids]
            param = b"".join(struct.pack("<Bi", i, g) for i, g in zip(ids, goals, strict=True))
            t.call_sync(t.sync_write, ct.ADDR_GOAL_POSITION, 4, param, "goal sync write")
            ours = _read_all(master)
            ref.is_using = False
            assert ph.syncWriteTxOnly(ref, ct.ADDR_GOAL_POSITION, 4, list(param), len(param)) == sdk.COMM_SUCCESS
            assert ours == _read_all(master), goals
        for fast in (True, False):
            for sub in (list(ids), [2, 4]):
                t.call_sync(t.group_read_request, sub, fast)
                ours = _read_all(master)
                ref.is_using = False
                assert ph.syncReadTx(ref, ct.STATE_BLOCK_ADDRESS, ct.STATE_BLOCK_SIZE, sub, len(sub), fast) == 0
                assert ours == _read_all(master)
    finally:
        ref.closePort()
        await t.close()
        os.close(master)
        os.close(slave)


def test_peek_leaves_what_it_saw_for_the_sdk() -> None:
    master, slave = os.openpty()
    tty.setraw(slave)
    port = SelectPortHandler(os.ttyname(slave), latency_timer_ms=1)
    assert port.openPort()
    try:
        os.write(master, b"\x01\x02\x03\x04\x05")
        port.setPacketTimeout(10)
        assert port.peek(3) == b"\x01\x02\x03"
        assert port.peek(8) == b"\x01\x02\x03\x04\x05"  # fewer: the deadline passed
        assert port.readPort(2) == b"\x01\x02"  # nothing was taken
        port.consume(1)
        assert port.readPort(5) == b"\x04\x05"
    finally:
        port.closePort()
        os.close(master)
        os.close(slave)


async def test_a_whole_fast_reply_is_taken_in_one_piece_and_any_other_is_left_to_the_sdk(
    profile: HardwareProfile,
) -> None:
    b = EmulatedBus(profile, wire_model=False, read_mode="fast", retries=0)
    async with b:
        ids = list(profile.servos.ids)
        first = b.call_sync(b.reader.read_blocks, ids)
        assert b.stats.get("fast_replies_by_sdk", 0) == 0  # the emulator's reply, whole, taken as it is
        port = b.transport.port_handler
        real_peek = port.peek
        glitches = [1]

        def peek(n: int) -> bytes:
            # what the stream's parse sees does not start with the header it must have (a line
            # glitch): it leaves the bytes where they are, and the SDK's rxPacket reads them
            raw = real_peek(n)
            return (b"\x00" + raw[1:]) if glitches and glitches.pop() else raw

        port.peek = peek
        again = b.call_sync(b.reader.read_blocks, ids)
        assert not glitches and b.stats["fast_replies_by_sdk"] == 1
        pos = slice(ct.OFS_POSITION, ct.OFS_POSITION + 4)  # the servos stand still: the same positions
        assert {i: again[i][0][pos] for i in ids} == {i: first[i][0][pos] for i in ids}
        b.call_sync(b.reader.read_blocks, ids)
        assert b.stats["fast_replies_by_sdk"] == 1  # and the next reply is taken whole again
