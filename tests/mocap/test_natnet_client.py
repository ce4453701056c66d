"""Our NatNet client (tiltx_mission.mocap.natnet_client) against the generated Motive stream
(tiltx_mission.mocap.natnet_sim) on 127.0.0.1: the format read the same way as the ``natnet``
package reads it, and every hostile packet dropped and counted while the stream goes on."""

from __future__ import annotations

import contextlib
import math
import socket
import struct
import threading
import time

import pytest

from tiltx_mission.mocap.config import BodyMap, MocapConfig
from tiltx_mission.mocap.natnet_client import (
    MocapFrame,
    NatNetClient,
    NatNetProtocolError,
    parse_frame,
    parse_modeldef,
    parse_server_info,
    split_packet,
)
from tiltx_mission.mocap.natnet_sim import (
    FakeMotiveServer,
    RigidBodySample,
    frame_packet,
    modeldef_packet,
    server_info_packet,
)

VERSIONS = [(3, 0), (3, 1), (4, 0), (4, 1), (4, 2)]
BODIES = [
    RigidBodySample(1, (0.25, 1.5, -0.75), (1.0, 0.0, 0.0, 0.0), True, "TiltX_UAV", 0.0004),
    RigidBodySample(5, (0.5, 1.25, -0.5), (0.5, 0.5, -0.5, 0.5), False, "TiltX_EE", 0.002),
]


def config(port: int, **kw: object) -> MocapConfig:
    return MocapConfig(
        server_address="127.0.0.1",
        local_address="127.0.0.1",
        use_multicast=False,
        command_port=port,
        bodies=[BodyMap(frame="U", name="TiltX_UAV"), BodyMap(frame="E", id=5)],
        **kw,  # type: ignore[arg-type]
    )


@pytest.mark.compute
@pytest.mark.parametrize("version", VERSIONS)
def test_packets_read_as_the_natnet_package_reads_them(version: tuple[int, int]) -> None:
    from natnet.data_frame import DataFrame
    from natnet.packet_buffer import PacketBuffer
    from natnet.version import Version

    pkt = frame_packet(
        77, BODIES, version, timestamp_s=12.5, latency_s=0.0042, marker_sets=[("TiltX_UAV", 4), ("all", 9)],
        labelled_markers=3, models_changed=True,
    )  # fmt: skip
    mid, payload = split_packet(pkt)
    ours = parse_frame(payload, version)
    buf = PacketBuffer(pkt)
    buf.read_uint16(), buf.read_uint16()
    theirs = DataFrame.read_from_buffer(buf, Version(*version))
    assert mid == 7 and ours.frame_number == theirs.prefix.frame_number == 77
    assert len(ours.rigid_bodies) == len(theirs.rigid_bodies) == 2
    for a, b in zip(ours.rigid_bodies, theirs.rigid_bodies, strict=True):
        assert a.id == b.id_num
        assert a.position_m == pytest.approx(tuple(b.pos), abs=1e-7)
        assert a.q_wxyz == pytest.approx((b.rot[3], b.rot[0], b.rot[1], b.rot[2]), abs=1e-7)
        assert a.tracking_valid == bool(b.tracking_valid)
        assert a.mean_error_m == pytest.approx(b.marker_error, abs=1e-9)
    assert ours.models_changed
    assert ours.timestamp_s == pytest.approx(12.5)
    assert (ours.stamp_transmit - ours.stamp_exposure) / 1e7 == pytest.approx(0.0042, abs=1e-6)  # type: ignore[operator]
    names, complete = parse_modeldef(split_packet(modeldef_packet(BODIES, version))[1], version)
    assert names == {1: "TiltX_UAV", 5: "TiltX_EE"} and complete
    info = parse_server_info(split_packet(server_info_packet(version, data_port=1511))[1])
    assert info.natnet_version == version and info.application == "Motive" and info.clock_hz == 10_000_000


@pytest.mark.compute
@pytest.mark.parametrize("version", VERSIONS)
def test_every_truncation_and_corruption_is_a_protocol_error_never_another_exception(version: tuple[int, int]) -> None:
    pkt = frame_packet(3, BODIES, version, marker_sets=[("m", 2)], labelled_markers=2)
    _, payload = split_packet(pkt)
    for n in range(len(payload)):  # every truncation
        if version[0] >= 4 and n == len(payload) - 8:
            # the 4.x suffix without its 8-byte precision stamp is a layout the reader accepts (the
            # SDK reads the stamp from 4.0 or from 4.1, by version); with the stamp's zero seconds
            # and fraction standing in for params and the end tag, this cut is a valid frame
            assert parse_frame(payload[:n], version).frame_number == 3
            continue
        with pytest.raises(NatNetProtocolError):
            parse_frame(payload[:n], version)
    for i in range(0, len(payload), 3):  # a flipped byte: read or refused, nothing else
        bad = bytearray(payload)
        bad[i] ^= 0xFF
        with contextlib.suppress(NatNetProtocolError):
            parse_frame(bytes(bad), version)
    with pytest.raises(NatNetProtocolError, match="size_mismatch"):
        split_packet(pkt[:-1])
    with pytest.raises(NatNetProtocolError, match="short"):
        split_packet(b"\x07\x00")
    md = split_packet(modeldef_packet(BODIES, version))[1]
    for n in range(len(md)):
        try:  # a cut-off description list reads what came before the cut, or is refused
            names, _ = parse_modeldef(md[:n], version)
            assert set(names.items()) <= {(1, "TiltX_UAV"), (5, "TiltX_EE")}
        except NatNetProtocolError:
            pass


class Frames:
    def __init__(self) -> None:
        self.frames: list[MocapFrame] = []
        self.cv = threading.Condition()

    def __call__(self, f: MocapFrame) -> None:
        with self.cv:
            self.frames.append(f)
            self.cv.notify_all()

    def wait(self, n: int, timeout: float = 5.0) -> list[MocapFrame]:
        with self.cv:
            assert self.cv.wait_for(lambda: len(self.frames) >= n, timeout), f"{len(self.frames)} of {n} frames"
            return list(self.frames)


def wait_until(cond, timeout: float = 5.0) -> None:  # type: ignore[no-untyped-def]
    end = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < end, "timed out"
        time.sleep(0.005)


def test_malformed_and_truncated_packets_do_not_stop_the_stream() -> None:
    with FakeMotiveServer(BODIES, version=(4, 1)) as srv:
        got = Frames()
        client = NatNetClient(config(srv.command_port))
        client.add_listener(on_frame=got)
        client.start(timeout_s=5.0)
        try:
            assert client.descriptions_received.wait(5.0)
            srv.send_frame()
            good = frame_packet(99, BODIES, (4, 1))
            hostile = [
                good[:20],  # truncated datagram: the header's size disagrees
                good[:4] + good[4:40],  # same
                struct.pack("<HH", 7, 10) + b"\xff" * 10,  # a frame whose sections run past its end
                struct.pack("<HH", 7, len(good) - 4) + good[4:-4] + struct.pack("<i", 5),  # bad end tag
                struct.pack("<HH", 55, 2) + b"hi",  # an unknown message id
                b"\x00",  # one byte
                b"",
                struct.pack("<HH", 5, 8) + struct.pack("<I", 1_000_000) + b"\0\0\0\0",  # descriptions claiming 1e6 sets
            ]
            for h in hostile:
                srv.send_raw(h)
            srv.send_frame()
            frames = got.wait(2)
            wait_until(lambda: sum(client.stats.malformed.values()) >= len(hostile) - 1)
            assert client.running
        finally:
            client.stop()
    st = client.stats
    assert [f.frame_number for f in frames] == [1, 2]  # both good frames, and nothing of the bad ones
    assert st.malformed["size_mismatch"] >= 2 and st.malformed["unknown_message"] == 1
    assert st.malformed["truncated"] + st.malformed["bad_count"] >= 2 and st.malformed["bad_end"] == 1
    assert client.names == {1: "TiltX_UAV", 5: "TiltX_EE"}  # the bad description list did not wipe the names


def test_frozen_stream_repeats_are_dropped_and_a_restart_is_flagged() -> None:
    with FakeMotiveServer(BODIES, version=(4, 0)) as srv:
        got = Frames()
        client = NatNetClient(config(srv.command_port), restart_after_s=0.3)
        client.add_listener(on_frame=got)
        client.start(timeout_s=5.0)
        try:
            for n in (10, 11, 11, 11, 11, 9, 12):  # a frozen number, then an out-of-order old one
                srv.send_frame(frame_number=n)
            got.wait(3)
            wait_until(lambda: client.stats.repeated == 3 and client.stats.stale == 1)
            time.sleep(0.4)  # Motive restarts: numbers start again after a gap
            srv.send_frame(frame_number=1)
            srv.send_frame(frame_number=2)
            frames = got.wait(5)
        finally:
            client.stop()
    assert [f.frame_number for f in frames] == [10, 11, 12, 1, 2]
    assert [f.restarted for f in frames] == [False, False, False, True, False]
    assert client.stats.restarts == 1


def test_a_second_motive_server_is_ignored() -> None:
    with FakeMotiveServer(BODIES, version=(4, 1)) as srv:
        got = Frames()
        client = NatNetClient(config(srv.command_port))
        client.add_listener(on_frame=got)
        client.start(timeout_s=5.0)
        other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            other.bind(("127.0.0.2", 0))  # another host on the network streaming to our port
            assert srv.client is not None
            rogue = [RigidBodySample(1, (9.0, 9.0, 9.0), (1.0, 0.0, 0.0, 0.0), True, "TiltX_UAV")]
            for n in range(1000, 1005):
                other.sendto(frame_packet(n, rogue, (4, 1)), srv.client)
                other.sendto(modeldef_packet(rogue, (4, 1)), srv.client)
            srv.send_frame()
            frames = got.wait(1)
            wait_until(lambda: client.stats.foreign == 10)
        finally:
            other.close()
            client.stop()
    assert [f.frame_number for f in frames] == [1]
    assert frames[0].rigid_bodies[0].position_m == pytest.approx((0.25, 1.5, -0.75))


def test_models_changed_asks_for_the_descriptions_again_and_latency_is_read() -> None:
    with FakeMotiveServer(BODIES, version=(3, 1)) as srv:
        got = Frames()
        client = NatNetClient(config(srv.command_port))
        client.add_listener(on_frame=got)
        client.start(timeout_s=5.0)
        try:
            assert client.descriptions_received.wait(5.0)
            srv.modeldef_requested.clear()
            srv.bodies = [*BODIES, RigidBodySample(7, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), True, "Wand")]
            srv.send_frame(models_changed=True, latency_s=0.0035, timestamp_s=100.0, marker_sets=[("x", 3)])
            frames = got.wait(1)
            assert srv.modeldef_requested.wait(5.0)
            wait_until(lambda: 7 in client.names)
        finally:
            client.stop()
    assert frames[0].motive_latency_s == pytest.approx(0.0035, abs=1e-6)
    assert math.isclose(frames[0].rx_wall_s, time.time(), abs_tol=10.0)


def test_natnet_2_is_refused_clearly() -> None:
    from tiltx_mission.errors import UserError

    with FakeMotiveServer(BODIES, version=(2, 10)) as srv, pytest.raises(UserError, match=r"NatNet 2\.10"):
        NatNetClient(config(srv.command_port)).start(timeout_s=5.0)
