"""The vision bridge end to end on the real MAVSDK core: a generated Motive stream (NatNet 4.1 on
127.0.0.1) → our NatNet client → the bridge → MAVSDK's Mocap plugin → MAVLink on UDP, read off
the wire by a minimal PX4-like peer (heartbeats as PX4, records what arrives). Checks what MAVSDK
4.1 really sends for each call, which the bridge's docstring relies on."""

from __future__ import annotations

import asyncio
import math
import socket
import threading
import time
from collections.abc import Iterator

import pytest
from pymavlink.dialects.v20 import common as mav

from tiltx_mission.mocap.bridge import MavsdkVisionSink, VisionBridge
from tiltx_mission.mocap.config import BodyMap, MocapConfig
from tiltx_mission.mocap.natnet_client import NatNetClient
from tiltx_mission.mocap.natnet_sim import FakeMotiveServer, RigidBodySample, frame_packet


class Px4Peer:
    """Heartbeats as PX4 (system 1, component 1) to MAVSDK's udpin port and keeps the messages."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.mav = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        self.got: list[tuple[float, mav.MAVLink_message]] = []
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        nxt = 0.0
        while not self.stop.is_set():
            if time.monotonic() > nxt:
                nxt = time.monotonic() + 0.2
                hb = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, 1, 0, 3, 3)
                self.sock.sendto(hb.pack(self.mav), ("127.0.0.1", self.port))
            try:
                data, _ = self.sock.recvfrom(65536)
            except OSError:
                continue
            for m in self.mav.parse_buffer(data) or []:
                with self.lock:
                    self.got.append((time.monotonic(), m))

    def of(self, kind: str) -> list[mav.MAVLink_message]:
        with self.lock:
            return [m for _, m in self.got if m.get_type() == kind]

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=2)
        self.sock.close()


@pytest.fixture
def mavsdk_system(udp_port: int) -> Iterator[tuple[object, Px4Peer]]:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

    peer = Px4Peer(udp_port)
    loop = asyncio.new_event_loop()
    md = Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))

    async def connect() -> object:
        await md.add_any_connection(f"udpin://127.0.0.1:{udp_port}")
        return await md.first_autopilot(10.0)

    system = loop.run_until_complete(connect())
    assert system is not None
    try:
        yield system, peer
    finally:
        md.destroy()
        loop.close()
        peer.close()


def wait_for(cond, timeout: float = 5.0) -> None:  # type: ignore[no-untyped-def]
    end = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < end, "timed out"
        time.sleep(0.01)


@pytest.mark.parametrize("message", ["vision_position_estimate", "odometry"])
def test_frames_reach_px4_as_messages_that_ekf2_fuses(mavsdk_system: tuple[object, Px4Peer], message: str) -> None:
    system, peer = mavsdk_system
    name = message.upper()
    bodies = [RigidBodySample(1, (1.0, 2.0, 3.0), (1.0, 0.0, 0.0, 0.0), True, "TiltX_UAV", 0.004)]
    with FakeMotiveServer(bodies, version=(4, 1)) as srv:
        config = MocapConfig(
            server_address="127.0.0.1", local_address="127.0.0.1", use_multicast=False,
            command_port=srv.command_port, bodies=[BodyMap(frame="U", name="TiltX_UAV")],
        )  # fmt: skip
        client = NatNetClient(config)
        bridge = VisionBridge(config, MavsdkVisionSink(system, message))
        bridge.attach(client)
        client.start(timeout_s=5.0)
        try:
            assert client.descriptions_received.wait(5.0)
            srv.send_frame(latency_s=0.003)
            srv.send_raw(frame_packet(2, bodies, (4, 1))[:-3])  # truncated: never reaches PX4
            nan_body = [RigidBodySample(1, (math.nan, 2.0, 3.0), (1.0, 0.0, 0.0, 0.0), True, "TiltX_UAV")]
            srv.send_frame(nan_body)
            srv.send_frame(latency_s=0.003)
            srv.send_frame(frame_number=3)  # the same number again: frozen, not sent twice
            wait_for(lambda: len(peer.of(name)) >= 2)
            time.sleep(0.2)  # wall clock on purpose: the frames PX4 must not get would come meanwhile
        finally:
            client.stop()
    other = "ODOMETRY" if name == "VISION_POSITION_ESTIMATE" else "VISION_POSITION_ESTIMATE"
    got = peer.of(name)
    assert len(got) == 2 and not peer.of(other) and not peer.of("ATT_POS_MOCAP")
    st = bridge.status()
    assert st.sent == 2 and st.refused == {"not_finite": 1} and client.stats.malformed["size_mismatch"] == 1
    assert client.stats.repeated == 1
    if name == "VISION_POSITION_ESTIMATE":  # a NED pose: EKF2 aligns its heading to it
        v = got[0]
        assert (v.x, v.y, v.z) == pytest.approx((1.0, 3.0, -2.0), abs=1e-6)  # y-up Motive → x fwd, z down
        assert (v.roll, v.pitch, v.yaw) == pytest.approx((0.0, 0.0, 0.0), abs=1e-6)
        assert [v.covariance[i] for i in (0, 6, 11)] == pytest.approx([0.004**2] * 3, rel=1e-5)
        assert [v.covariance[i] for i in (15, 18, 20)] == pytest.approx([0.04**2] * 3, rel=1e-5)
        assert v.reset_counter == 0 and abs(v.usec / 1e6 - time.time()) < 5.0
        return
    o = got[0]
    # PX4's mavlink_receiver: LOCAL_FRD is read (frame 14, MOCAP_NED, would leave the position NaN);
    # estimator VISION goes to vehicle_visual_odometry, the topic EKF2 fuses (MOCAP would not)
    assert o.frame_id == mav.MAV_FRAME_LOCAL_FRD and o.child_frame_id == mav.MAV_FRAME_BODY_FRD
    assert o.estimator_type == mav.MAV_ESTIMATOR_TYPE_VISION
    assert (o.x, o.y, o.z) == pytest.approx((1.0, 3.0, -2.0), abs=1e-6)  # y-up Motive → FRD, z down
    assert list(o.q) == pytest.approx([1.0, 0.0, 0.0, 0.0], abs=1e-6)
    assert [o.pose_covariance[i] for i in (0, 6, 11)] == pytest.approx([0.004**2] * 3, rel=1e-5)
    assert [o.pose_covariance[i] for i in (15, 18, 20)] == pytest.approx([0.04**2] * 3, rel=1e-5)
    assert all(math.isnan(v) for v in (o.vx, o.vy, o.vz)) and math.isnan(o.velocity_covariance[0])
    assert o.quality == 60 and o.reset_counter == 0
    # MAVSDK 4.1 runs no timesync: time_usec arrives as the capture time we gave (Unix µs)
    assert abs(o.time_usec / 1e6 - time.time()) < 5.0


def test_mavsdk_sends_what_the_bridge_docstring_says(mavsdk_system: tuple[object, Px4Peer]) -> None:
    """The MAVSDK facts behind the choice of ODOMETRY/LOCAL_FRD/VISION (MAVSDK 4.1)."""
    from mavsdk.plugins.mocap import (
        AngleBody,
        AngularVelocityBody,
        Covariance,
        Mocap,
        Odometry,
        PositionBody,
        Quaternion,
        SpeedBody,
        VisionPositionEstimate,
    )

    system, peer = mavsdk_system
    plugin = Mocap(system._system)  # type: ignore[attr-defined]
    nan = math.nan
    od = Odometry(
        time_usec=123_456, frame_id=Odometry.MavFrame.MOCAP_NED, position_body=PositionBody(1, 2, 3),
        q=Quaternion(1, 0, 0, 0), speed_body=SpeedBody(nan, nan, nan),
        angular_velocity_body=AngularVelocityBody(nan, nan, nan), pose_covariance=Covariance([nan]),
        velocity_covariance=Covariance([nan]), reset_counter=7, estimator_type=Odometry.MavEstimatorType.MOCAP,
        quality_percent=50,
    )  # fmt: skip
    plugin.set_odometry(od)
    plugin.set_vision_position_estimate(
        VisionPositionEstimate(time_usec=0, position_body=PositionBody(1, 2, 3), angle_body=AngleBody(0, 0, 0),
                               pose_covariance=Covariance([nan]), reset_counter=4)
    )  # fmt: skip
    wait_for(lambda: peer.of("ODOMETRY") and peer.of("VISION_POSITION_ESTIMATE"))
    o = peer.of("ODOMETRY")[0]
    assert o.frame_id == 14 and o.estimator_type == mav.MAV_ESTIMATOR_TYPE_MOCAP  # what PX4 does not fuse
    assert o.time_usec == 123_456 and o.reset_counter == 7 and o.quality == 50
    v = peer.of("VISION_POSITION_ESTIMATE")[0]
    assert v.reset_counter == 4
    assert abs(v.usec / 1e6 - time.time()) < 5.0  # time_usec 0: "now" on the system clock, Unix µs
    assert not peer.of("TIMESYNC")  # MAVSDK 4.1 starts no timesync with the autopilot


def test_euler_angles_turn_back_into_the_attitude_as_px4_does() -> None:
    """VISION_POSITION_ESTIMATE carries roll, pitch, yaw; PX4 makes Quatf(Eulerf(r, p, y)) of them."""
    from tiltx_mission.analysis import quaternion as qt
    from tiltx_mission.mocap.bridge import euler_zyx

    for axis, angle in (((0, 0, 1), 2.5), ((1, 0.3, 0), 0.4), ((0.2, 1, 0.5), -1.1), ((1, 1, 1), 3.0)):
        q = qt.canonical(qt.from_axis_angle(axis, angle))
        r, p, y = euler_zyx(tuple(q))  # type: ignore[arg-type]
        back = qt.multiply(
            qt.multiply(qt.from_axis_angle((0, 0, 1), y), qt.from_axis_angle((0, 1, 0), p)),
            qt.from_axis_angle((1, 0, 0), r),
        )
        assert qt.angle_between_rad(q, back) < 1e-9
