"""Live NatNet ingestion: the `natnet` client library against a generated Motive stream on 127.0.0.1.

The sender (tiltx_mission.mocap.natnet_sim) builds the packets from the published NatNet format;
the parsing is the library's, so this checks the two against each other for NatNet 3.0–4.1.
"""

from __future__ import annotations

import asyncio
import math
import threading

import numpy as np
import pytest

from tiltx_mission.analysis import quaternion as qt
from tiltx_mission.analysis.logio import iter_records
from tiltx_mission.errors import UserError
from tiltx_mission.flightlog import FlightLogWriter
from tiltx_mission.messages import MocapPose
from tiltx_mission.mocap.config import BodyMap, MocapConfig
from tiltx_mission.mocap.natnet import NatNetSource, asyncio_sink, flight_log_sink
from tiltx_mission.mocap.natnet_sim import FakeMotiveServer, RigidBodySample

Q_E = tuple(qt.normalize([0.9, 0.3, -0.2, 0.1]))
BODIES = [
    RigidBodySample(1, (0.25, 1.5, -0.75), (1.0, 0.0, 0.0, 0.0), True, "TiltX_UAV"),
    RigidBodySample(5, (0.5, 1.25, -0.5), Q_E, False, "TiltX_EE"),  # type: ignore[arg-type]
    RigidBodySample(9, (3.0, 3.0, 3.0), (1.0, 0.0, 0.0, 0.0), True, "Wand"),
]


def _config(port: int, up: str = "y") -> MocapConfig:
    return MocapConfig(
        up_axis=up,  # type: ignore[arg-type]
        server_address="127.0.0.1",
        local_address="127.0.0.1",
        use_multicast=False,
        command_port=port,
        bodies=[BodyMap(frame="U", id=1), BodyMap(frame="E", name="TiltX_EE")],  # E by name: needs the descriptions
    )


class Collector:
    def __init__(self, n: int) -> None:
        self.poses: list[MocapPose] = []
        self.n = n
        self.done = threading.Event()

    def __call__(self, pose: MocapPose) -> None:
        self.poses.append(pose)
        if len(self.poses) >= self.n:
            self.done.set()


@pytest.mark.parametrize("version", [(3, 0), (3, 1), (4, 0), (4, 1)])
def test_frames_become_frame_poses(version: tuple[int, int]) -> None:
    with FakeMotiveServer(BODIES, version=version) as srv:
        got = Collector(4)
        src = NatNetSource(_config(srv.command_port), got, lambda: 12.5)
        src.start(timeout_s=5.0)
        try:
            assert srv.connected.is_set()
            assert src.descriptions_received.wait(5.0)
            assert src.names == {1: "TiltX_UAV", 5: "TiltX_EE", 9: "Wand"}
            srv.send_frame(timestamp_s=1.0)
            srv.send_frame(timestamp_s=1.0 + 1 / 120)
            assert got.done.wait(5.0)
        finally:
            src.stop()
    assert src.protocol_version is None  # stopped
    assert [p.frame for p in got.poses] == ["U", "E", "U", "E"]  # the wand is not mapped
    u, e = got.poses[0], got.poses[1]
    assert u.t_s == 12.5 and u.source == "natnet"
    assert u.tracking_valid and not e.tracking_valid
    np.testing.assert_allclose(u.position_m, (0.25, 1.5, -0.75), atol=1e-6)  # float32 on the wire
    # y-up Motive: frame = body ⊗ R_x(−90°)
    expected_e = qt.multiply(Q_E, qt.from_axis_angle([1, 0, 0], -math.pi / 2))
    assert qt.angle_between_rad(e.q, expected_e) < 1e-6
    assert qt.angle_between_rad(u.q, qt.from_axis_angle([1, 0, 0], -math.pi / 2)) < 1e-6
    assert src.callback_errors == 0


def test_multicast_on_loopback(udp_port: int) -> None:
    with FakeMotiveServer(BODIES, version=(4, 1), multicast=("239.255.42.99", udp_port)) as srv:
        cfg = _config(srv.command_port).model_copy(update={"use_multicast": True, "data_port": udp_port})
        got = Collector(2)
        src = NatNetSource(cfg, got, lambda: 1.0)
        src.start(timeout_s=5.0)
        try:
            assert src.descriptions_received.wait(5.0)
            srv.send_frame()
            assert got.done.wait(5.0)
        finally:
            src.stop()
    assert [p.frame for p in got.poses] == ["U", "E"]


def test_drop_untracked_and_record_to_mcap(tmp_path) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path / "mocap.mcap"
    with FakeMotiveServer(BODIES, version=(4, 1)) as srv, FlightLogWriter(path) as w:
        got = Collector(3)
        to_log = flight_log_sink(w)

        def sink(p: MocapPose) -> None:
            to_log(p)  # on the library's thread: FlightLogWriter is thread-safe
            got(p)

        src = NatNetSource(_config(srv.command_port, up="z"), sink, lambda: 3.0, drop_untracked=True)
        src.start(timeout_s=5.0)
        try:
            assert src.descriptions_received.wait(5.0)
            for _ in range(3):
                srv.send_frame()
            assert got.done.wait(5.0)
        finally:
            src.stop()
    assert {p.frame for p in got.poses} == {"U"}
    back = [MocapPose.model_validate(r.data) for r in iter_records(path, {"/mocap/poses"})]
    assert back[:3] == got.poses[:3]


async def test_asyncio_sink_delivers_on_the_loop() -> None:
    loop = asyncio.get_running_loop()
    q: asyncio.Queue[MocapPose] = asyncio.Queue()
    with FakeMotiveServer(BODIES, version=(4, 0)) as srv:
        src = NatNetSource(_config(srv.command_port), asyncio_sink(loop, q), loop.time)
        await asyncio.to_thread(src.start, 5.0)
        try:
            await asyncio.to_thread(src.descriptions_received.wait, 5.0)
            srv.send_frame()
            first = await asyncio.wait_for(q.get(), 5.0)
            second = await asyncio.wait_for(q.get(), 5.0)
        finally:
            src.stop()
    assert (first.frame, second.frame) == ("U", "E")


def test_no_motive_is_a_clear_error() -> None:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:  # bound, never answers
        silent.bind(("127.0.0.1", 0))
        src = NatNetSource(_config(silent.getsockname()[1]), lambda p: None, lambda: 0.0)
        with pytest.raises(UserError, match="no answer from Motive"):
            src.start(timeout_s=0.3)


def test_mocap_record_cli(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from tiltx_mission.cli import main

    out = tmp_path / "rec.mcap"
    with FakeMotiveServer(BODIES, version=(4, 1)) as srv:
        cfg = tmp_path / "mocap.yaml"
        cfg.write_text(
            f"server_address: 127.0.0.1\nlocal_address: 127.0.0.1\nuse_multicast: false\ncommand_port: {srv.command_port}\n"
            "bodies:\n  - {frame: U, id: 1}\n  - {frame: E, name: TiltX_EE}\n"
        )
        rc: list[int] = []
        t = threading.Thread(
            target=lambda: rc.append(
                main(["mocap", "record", "--config", str(cfg), "--out", str(out), "--duration-s", "1.0"])
            )
        )
        t.start()
        assert srv.modeldef_requested.wait(10.0)
        while t.is_alive():
            srv.send_frame()
            t.join(timeout=0.01)  # wait on the recorder, not a sleep
    assert rc == [0]
    poses = [MocapPose.model_validate(r.data) for r in iter_records(out, {"/mocap/poses"})]
    assert poses and {p.frame for p in poses} <= {"U", "E"} and any(p.frame == "U" for p in poses)


def test_mocap_config_errors_name_the_line(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from tiltx_mission.errors import ConfigError
    from tiltx_mission.mocap.config import load_mocap_config

    bad = tmp_path / "m.yaml"
    bad.write_text("up_axis: y\nbodies:\n  - {frame: U}\n  - {frame: Q, id: 2}\n")
    with pytest.raises(ConfigError) as ei:
        load_mocap_config(bad)
    text = str(ei.value)
    assert f"{bad}:3" in text and "id or name" in text
    assert f"{bad}:4" in text and "frame" in text
