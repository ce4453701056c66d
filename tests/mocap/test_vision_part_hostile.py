"""Hostile NatNet streams against the vehicle's external-vision part, end to end (issue #24): a
generated Motive stream on 127.0.0.1 → our NatNet client → the vehicle's ExternalVision → MAVSDK's
Mocap plugin (real MAVSDK core over UDP) → the simulated PX4, which counts every EV message it
receives. For each hostile case PX4 receives nothing while it lasts (no bad pose, no repeat of
the last one), the bridge says why, and good frames after it go to PX4 again. (The cases one by
one at the client and the gate: test_natnet_client.py, test_bridge.py.)"""

from __future__ import annotations

import asyncio
import math
import socket
import struct
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass

import pytest

from tiltx_mission.mocap.config import BodyMap, MocapConfig
from tiltx_mission.mocap.natnet_client import NatNetClient
from tiltx_mission.mocap.natnet_sim import FakeMotiveServer, RigidBodySample, frame_packet
from tiltx_mission.vehicle import Vehicle
from tiltx_mission.vehicle.sim import SimVehicle

EV = {"EKF2_EV_CTRL": 11, "EKF2_GPS_CTRL": 0, "EKF2_HGT_REF": 3}
NEAR_PX4 = (0.15, 0.2, 0.0)
"""Where the good vehicle is in PX4's frame (Motive y up: x forward, z = -y, y = -z... to the right)."""
GOOD = RigidBodySample(1, (0.10, 0.0, 0.20), (1.0, 0.0, 0.0, 0.0), True, "TiltX_UAV", 0.0004)


@dataclass
class Rig:
    sim: SimVehicle
    srv: FakeMotiveServer
    vehicle: Vehicle
    k: int = 0

    def received(self) -> int:
        return self.sim.positioning.ev_received

    def sent(self) -> int:
        st = self.vehicle.vision_status()
        assert st is not None
        return st.sent

    async def stream(self, seconds: float, bodies: Callable[[int], list[RigidBodySample]] | None = None) -> None:
        """Frames at 100 Hz for ``seconds`` (``bodies(k)``: the frame's bodies; default a good,
        slowly moving vehicle)."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.k += 1
            b = bodies(self.k) if bodies else [_moved(self.k)]
            self.srv.send_frame(b, timestamp_s=self.k * 0.01)
            await asyncio.sleep(0.01)  # wall clock on purpose: Motive's pace

    async def good_again(self) -> None:
        n = self.received()
        await self.stream(0.5)
        await _until(lambda: self.received() > n + 10)
        assert self.vehicle.vision_status().state == "tracking"  # type: ignore[union-attr]

    def refused(self, reason: str) -> int:
        st = self.vehicle.vision_status()
        assert st is not None
        return st.refused.get(reason, 0)


def _moved(k: int) -> RigidBodySample:
    x = 0.10 + 0.001 * (k % 100)  # moving by a millimetre a frame: never frozen, never a jump
    return RigidBodySample(1, (x, 0.0, 0.20), (1.0, 0.0, 0.0, 0.0), True, "TiltX_UAV", 0.0004)


async def _until(cond: Callable[[], bool], timeout: float = 5.0, what: str = "the condition") -> None:
    end = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < end, f"timed out after {timeout:g} s waiting for {what}"
        await asyncio.sleep(0.02)


@pytest.fixture
async def rig(udp_port: int) -> AsyncIterator[Rig]:
    sim = SimVehicle([f"udpout://127.0.0.1:{udp_port}"], system_id=41, params=EV, heartbeat_hz=5)
    with sim, FakeMotiveServer([GOOD], version=(4, 1)) as srv:
        cfg = MocapConfig(
            server_address="127.0.0.1", local_address="127.0.0.1", use_multicast=False,
            command_port=srv.command_port, bodies=[BodyMap(frame="U", name="TiltX_UAV")],
        )  # fmt: skip
        client = NatNetClient(cfg)
        await asyncio.to_thread(client.start, 5.0)
        v = await Vehicle.connect(f"udpin://127.0.0.1:{udp_port}", system_id=41, vision=(client, cfg))
        try:
            assert client.descriptions_received.wait(5.0)
            r = Rig(sim, srv, v)
            await r.good_again()
            yield r
        finally:
            await v.close()
            client.stop()


async def _nothing_reaches_px4(rig: Rig, hostile: Callable[[], Awaitable[object]]) -> None:
    """While ``hostile()`` runs PX4 receives no EV message (after the one in flight)."""
    await _until(lambda: rig.received() >= rig.sent(), what="PX4 to receive every estimate sent before")
    n = rig.received()
    await hostile()
    await asyncio.sleep(0.2)  # wall clock on purpose: the time a late message would take to come
    assert rig.received() <= n + 1, (n, rig.received())
    ev = rig.sim.positioning.ev
    assert ev is not None and all(math.isfinite(c) for c in ev.position_m) and math.dist(ev.position_m, NEAR_PX4) < 0.2


async def test_malformed_and_truncated_packets(rig: Rig) -> None:
    good = frame_packet(99_999, [GOOD], (4, 1))

    def hostile() -> None:
        for _ in range(20):
            for h in (good[:20], struct.pack("<HH", 7, 10) + b"\xff" * 10, b"\x00", good[:-3]):
                rig.srv.send_raw(h)
            time.sleep(0.02)  # wall clock on purpose: the hostile stream's pace

    await _nothing_reaches_px4(rig, lambda: asyncio.to_thread(hostile))
    client_stats = rig.vehicle.vision_status()
    assert client_stats is not None
    await rig.good_again()  # the client's thread goes on


async def test_nan_and_absurd_poses(rig: Rig) -> None:
    nan = math.nan
    bad = [
        RigidBodySample(1, (nan, 0.0, 0.2), (1.0, 0.0, 0.0, 0.0), True, "TiltX_UAV", 0.0004),
        RigidBodySample(1, (0.1, 0.0, 0.2), (nan, 0.0, 0.0, 0.0), True, "TiltX_UAV", 0.0004),
        RigidBodySample(1, (1e6, 0.0, 0.2), (1.0, 0.0, 0.0, 0.0), True, "TiltX_UAV", 0.0004),
        RigidBodySample(1, (0.1, 0.0, 0.2), (0.0, 0.0, 0.0, 0.0), True, "TiltX_UAV", 0.0004),
        RigidBodySample(1, (25.0, 0.0, 0.2), (1.0, 0.0, 0.0, 0.0), True, "TiltX_UAV", 0.0004),  # 25 m away: a jump
    ]
    await _nothing_reaches_px4(rig, lambda: rig.stream(0.6, lambda k: [bad[k % len(bad)]]))
    for reason in ("not_finite", "out_of_range", "bad_quaternion", "jump"):
        assert rig.refused(reason) > 0, (reason, rig.vehicle.vision_status())
    await rig.good_again()


async def test_a_frozen_stream(rig: Rig) -> None:
    frozen = RigidBodySample(1, (0.12, 0.0, 0.2), (1.0, 0.0, 0.0, 0.0), True, "TiltX_UAV", 0.0004)
    await rig.stream(0.1, lambda k: [frozen])
    n = rig.received()
    await rig.stream(1.6, lambda k: [frozen])  # the same pose bit for bit: frozen after 1 s
    assert rig.refused("frozen") > 0
    assert rig.received() < n + 130  # sent for the first second only (100 Hz), then nothing
    assert rig.vehicle.vision_status().state == "lost"  # type: ignore[union-attr]
    n = rig.received()
    await rig.stream(0.3, lambda k: [frozen])
    assert rig.received() <= n + 1
    await rig.good_again()


async def test_a_wrong_rigid_body_name(rig: Rig) -> None:
    other = RigidBodySample(2, (0.1, 0.0, 0.2), (1.0, 0.0, 0.0, 0.0), True, "Wand", 0.0004)
    rig.srv.bodies = [other]  # Motive now describes only another body (the vehicle's renamed)
    rig.srv.send_raw(struct.pack("<HH", 7, 0))  # (a malformed packet; the client asks for descriptions anew)
    await _nothing_reaches_px4(rig, lambda: rig.stream(0.6, lambda k: [other]))
    st = rig.vehicle.vision_status()
    assert st is not None and st.state == "lost"


async def test_a_second_motive_server(rig: Rig) -> None:
    rogue = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rogue.bind(("127.0.0.2", 0))
    try:
        assert rig.srv.client is not None
        far = [RigidBodySample(1, (9.0, 9.0, 9.0), (1.0, 0.0, 0.0, 0.0), True, "TiltX_UAV", 0.0004)]

        def hostile() -> None:
            for n in range(200_000, 200_060):
                rogue.sendto(frame_packet(n, far, (4, 1)), rig.srv.client)  # type: ignore[arg-type]
                time.sleep(0.01)  # wall clock on purpose: the rogue's pace

        await _nothing_reaches_px4(rig, lambda: asyncio.to_thread(hostile))
    finally:
        rogue.close()
    await rig.good_again()
    ev = rig.sim.positioning.ev
    assert ev is not None and math.dist(ev.position_m, NEAR_PX4) < 0.2  # never the rogue's 9 m
