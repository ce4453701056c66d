"""Protocol 2.0 framing: our CRC, stuffing and packets agree with dynamixel-sdk byte for byte."""

from __future__ import annotations

import os
import tty

import dynamixel_sdk as sdk
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tiltx_mission.servo import protocol as p

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute

PH = sdk.PacketHandler(2.0)


def test_crc_known_vector_ping() -> None:
    # e-manual: PING to ID 1 is FF FF FD 00 01 03 00 01 19 4E
    assert p.build_packet(1, p.INST_PING) == bytes.fromhex("FFFFFD000103000119 4E".replace(" ", ""))


@given(st.binary(max_size=200))
def test_crc_matches_sdk(data: bytes) -> None:
    assert p.crc16(data) == PH.updateCRC(0, list(data), len(data))


@given(st.binary(max_size=120), st.binary(max_size=120), st.integers(0, 0xFFFF))
def test_crc_continues_a_running_crc_like_the_sdk(a: bytes, b: bytes, start: int) -> None:
    # the driver checks a fast sync read's segments as one running CRC, in pieces of any length
    assert p.crc16(b, p.crc16(a, start)) == p.crc16(a + b, start) == PH.updateCRC(start, list(a + b), len(a + b))
    assert p.crc16(memoryview(a + b)[len(a) :], p.crc16(a)) == p.crc16(a + b)


def _sdk_stuffed(params: bytes) -> bytes:
    body = bytes([p.INST_WRITE]) + params
    n = len(body) + 2
    pkt = [0xFF, 0xFF, 0xFD, 0x00, 1, n & 0xFF, n >> 8, *body, 0, 0]
    out = PH.addStuffing(pkt)
    m = out[5] | out[6] << 8
    return bytes(out[7 : 7 + m - 2])


@given(st.binary(max_size=60).map(lambda b: b.replace(b"\xfd", b"\xff\xff\xfd")))
def test_stuffing_matches_sdk_and_round_trips(params: bytes) -> None:
    body = bytes([p.INST_WRITE]) + params
    assert p.stuff(body) == _sdk_stuffed(params)
    assert p.unstuff(p.stuff(body)) == body


def test_stuffing_inserts_fd_after_header_pattern() -> None:
    assert p.stuff(b"\x03\xff\xff\xfd\x01") == b"\x03\xff\xff\xfd\xfd\x01"


def test_packets_equal_what_the_sdk_sends() -> None:
    master, slave = os.openpty()
    tty.setraw(slave)
    try:
        port = sdk.PortHandler(os.ttyname(slave))
        assert port.openPort()
        PH.write1ByteTxOnly(port, 3, 64, 1)
        assert os.read(master, 100) == p.build_packet(3, p.INST_WRITE, bytes([64, 0, 1]))
        # A goal of -131073 ticks is FF FF FD FF on the wire. dynamixel-sdk 4.1.0 does not stuff
        # instruction packets (txPacket drops addStuffing's result when the length changes), so
        # it sends the plain packet; we frame it the same way without stuffing.
        params = bytes([116, 0]) + (-131073 & 0xFFFFFFFF).to_bytes(4, "little")
        PH.write4ByteTxOnly(port, 3, 116, -131073 & 0xFFFFFFFF)
        sent = os.read(master, 100)
        assert sent == p.build_packet(3, p.INST_WRITE, params, stuffing=False)
        # our parser (the emulator's) accepts the unstuffed form and the stuffed one alike
        stuffed = p.build_packet(3, p.INST_WRITE, params)
        assert b"\xff\xff\xfd\xfd" in stuffed
        for raw in (sent, stuffed):
            assert p.PacketParser().feed(raw)[0].params == params
        port.closePort()
    finally:
        os.close(master)
        os.close(slave)


@pytest.mark.parametrize("chunk", [1, 3, 64])
def test_parser_reassembles_chunks_and_skips_garbage(chunk: int) -> None:
    a = p.build_status(1, 0, b"\x01\x02")
    b = p.build_packet(2, p.INST_READ, b"\x84\x00\x04\x00")
    bad = bytearray(p.build_status(3, 0, b"\x07"))
    bad[-1] ^= 0xFF
    stream = b"\x00\x13" + a + bytes(bad) + b
    parser = p.PacketParser()
    got = []
    for k in range(0, len(stream), chunk):
        got += parser.feed(stream[k : k + chunk])
    assert [(q.id, q.instruction) for q in got] == [(1, p.INST_STATUS), (2, p.INST_READ)]
    assert got[0].error == 0 and got[0].params[1:] == b"\x01\x02"
    assert parser.crc_errors == 1


def test_the_fast_packet_handler_puts_the_sdks_bytes_on_the_line() -> None:
    # FastPacketHandler replaces the SDK's CRC and stuffing loops: the same CRC, and the same
    # packet after stuffing (untouched without FF FF FD, the SDK's own stuffing with it).
    import copy
    import random

    from dynamixel_sdk.protocol2_packet_handler import Protocol2PacketHandler

    from tiltx_mission.servo.packets import FastPacketHandler

    sdk_h, fast = Protocol2PacketHandler(), FastPacketHandler()
    rnd = random.Random(26)
    stuffed = 0
    for _ in range(3000):
        data = [rnd.choice([0xFF, 0xFD, 0x00, rnd.randrange(256)]) for _ in range(rnd.randrange(1, 80))]
        crc0 = rnd.randrange(65536)
        n = rnd.randrange(len(data) + 1)
        assert fast.updateCRC(crc0, data, n) == sdk_h.updateCRC(crc0, data, n)
        params = [rnd.choice([0xFF, 0xFD, 0x00, rnd.randrange(256)]) for _ in range(rnd.randrange(0, 40))]
        length = len(params) + 3
        pkt = [0xFF, 0xFF, 0xFD, 0x00, rnd.choice([1, 0xFE]), length & 0xFF, length >> 8, 0x83, *params, 0, 0]
        a, b = copy.copy(pkt), copy.copy(pkt)
        assert fast.addStuffing(a) == sdk_h.addStuffing(b)
        assert a == b
        stuffed += bytes([0xFF, 0xFF, 0xFD]) in bytes(pkt[5:-2])
    assert stuffed > 50  # both branches were exercised
