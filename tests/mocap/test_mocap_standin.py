"""The ground-truth mocap stand-in closes the loop on the simulated vehicle: its truth
(HIL_STATE_QUATERNION, as SIH streams it) → NatNet → our client → the vision bridge → MAVSDK →
the vehicle's EKF2-like estimate; then an occlusion stops the feed and the vehicle's position
times out as PX4's does."""

from __future__ import annotations

import asyncio
import math
import time

import pytest

from tiltx_mission.mocap.bridge import MavsdkVisionSink, TrackingState, VisionBridge
from tiltx_mission.mocap.config import BodyMap, MocapConfig
from tiltx_mission.mocap.natnet_client import NatNetClient
from tiltx_mission.mocap.standin import GroundTruthMotive
from tiltx_mission.vehicle.sim import SimVehicle

EV = {"EKF2_EV_CTRL": 11, "EKF2_GPS_CTRL": 0, "EKF2_HGT_REF": 3, "EKF2_NOAID_TOUT": 1_000_000}


async def wait_for(cond, timeout: float = 10.0) -> None:  # type: ignore[no-untyped-def]
    end = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < end, "timed out"
        await asyncio.sleep(0.02)


@pytest.mark.parametrize(("up", "fwd"), [("y", "+x"), ("z", "-y")])
async def test_ground_truth_to_px4_and_back(udp_port: int, up: str, fwd: str) -> None:
    import socket

    from tiltx_mission.vehicle import Vehicle

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:  # a second free port
        s.bind(("127.0.0.1", 0))
        truth_port = int(s.getsockname()[1])
    sim = SimVehicle(
        [f"udpout://127.0.0.1:{udp_port}", f"udpout://127.0.0.1:{truth_port}"], system_id=221 if up == "y" else 222,
        params=EV, heartbeat_hz=5, gust_accel_m_s2=0.0,
    )  # fmt: skip
    config = MocapConfig(
        up_axis=up, forward_axis=fwd, server_address="127.0.0.1", local_address="127.0.0.1",  # type: ignore[arg-type]
        use_multicast=False, bodies=[BodyMap(frame="U", name="TiltX_UAV", id=3)],
    )  # fmt: skip
    with sim, GroundTruthMotive(config, sim.home, truth_port=truth_port, noise_m=0.0005) as motive:
        config = config.model_copy(update={"command_port": motive.command_port})
        v = await Vehicle.connect(f"udpin://127.0.0.1:{udp_port}", system_id=sim.system_id)
        client = NatNetClient(config)
        states: list[str] = []
        bridge = VisionBridge(config, MavsdkVisionSink(v.connection.system), on_state=lambda s, r: states.append(s))
        bridge.attach(client)
        try:
            await asyncio.to_thread(client.start, 5.0)
            await wait_for(lambda: sim.position_valid and sim.positioning.ev_fused > 20)
            await asyncio.sleep(1.0)  # wall clock on purpose: the bridge's rate is over its last second (a full window)
            st = bridge.status()
            assert st.state == TrackingState.tracking and st.rate_hz > 20, st
            est, truth = sim.estimated_position_ned_m, sim.position_ned_m
            # the mocap's noise plus HIL_STATE_QUATERNION's 1e-7° (1.1 cm) latitude steps
            assert math.dist(est, truth) < 0.015, (est, truth)
            assert motive.last_truth_ned_m == pytest.approx(truth, abs=0.02)
            assert st.latency_ms_p50 is not None and st.latency_ms_p50 >= 4.0  # the stand-in's 4 ms, and ours
            resets = bridge.status().reset_counter  # (a loaded machine's gaps can lose and regain it already)
            motive.occlude()  # the markers hidden: the bridge stops, PX4's estimate times out
            await wait_for(lambda: states[-1] == TrackingState.lost, 3.0)
            sent = bridge.status().sent
            await wait_for(lambda: not sim.position_valid, 5.0)
            assert bridge.status().sent == sent and bridge.status().refused["untracked"] > 10
            motive.occlude(False)
            await wait_for(lambda: sim.position_valid, 5.0)
            assert states[-1] == TrackingState.tracking and bridge.status().reset_counter > resets
        finally:
            client.stop()
            await v.close()


def test_mocap_standin_cli(udp_port: int, capsys: pytest.CaptureFixture[str]) -> None:
    from tiltx_mission.cli import main

    sim = SimVehicle([f"udpout://127.0.0.1:{udp_port}"], system_id=223)
    with sim:
        args = ["mocap", "standin", "--origin", "47.397742,8.545594,488", "--truth-port", str(udp_port)]
        assert main([*args, "--natnet-port", "0", "--duration-s", "2.2"]) == 0
        assert main([*args, "--rate-hz", "0"]) == 2
    out = capsys.readouterr()
    assert "ground truth (HIL_STATE_QUATERNION) on UDP" in out.out
    last = [line for line in out.out.splitlines() if line.startswith("truth samples")][-1]
    assert int(last.split()[2].rstrip(",")) > 10  # it asked the vehicle for the stream, and got it
    assert "--rate-hz must be positive" in out.err


def test_the_standins_body_pose_is_the_frames_modules_inverse() -> None:
    """The stand-in's scalar transform against frames.frame_to_body (a pivot offset and an explicit
    body-to-frame rotation, every axes setup)."""
    import numpy as np

    from tiltx_mission.analysis import quaternion as qt
    from tiltx_mission.mocap.bridge import FRD_FROM_FLU, local_from_mocap
    from tiltx_mission.mocap.frames import frame_to_body

    rng = np.random.default_rng(5)
    for up, fwd, u_axes in (("y", "+x", "flu"), ("z", "-y", "frd"), ("y", "-z", "frd")):
        body = BodyMap(frame="U", id=2, name="V", offset_m=(0.02, 0.01, -0.03), q_body_frame=(0.9, 0.1, 0.3, 0.2))
        config = MocapConfig(up_axis=up, forward_axis=fwd, u_axes=u_axes, bodies=[body])  # type: ignore[arg-type]
        motive = GroundTruthMotive(config, (47.0, 8.0, 400.0), truth_port=0)
        try:
            r_lm = local_from_mocap(config)
            r_ub = FRD_FROM_FLU if u_axes == "flu" else np.eye(3)
            for _ in range(10):
                ned, q_lb = rng.uniform(-4, 4, 3), qt.normalize(rng.normal(size=4))
                pb, qb = motive.body_pose(ned, q_lb)
                want_p, want_q = frame_to_body(
                    config, body, r_lm.T @ ned, qt.from_matrix(r_lm.T @ qt.to_matrix(q_lb) @ r_ub.T)
                )
                assert pb == pytest.approx(want_p, abs=1e-12)
                assert qt.angle_between_rad(qb, want_q) < 1e-9
        finally:
            motive.stop()
