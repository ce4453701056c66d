"""Two motion-capture stand-ins (or a stand-in and a NatNet client) on one machine: a port that is
taken fails at once with a UserError naming the port, its holder and what to change; nothing is
left bound. Multicast NatNet clients still share their data port. Real sockets on loopback."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time

import pytest

from tiltx_mission.errors import UserError
from tiltx_mission.mocap.bridge import TrackingState, VisionBridge, VisionEstimate
from tiltx_mission.mocap.config import BodyMap, MocapConfig
from tiltx_mission.mocap.natnet_client import FrameOfData, MocapFrame, NatNetClient
from tiltx_mission.mocap.natnet_sim import FakeMotiveServer, RigidBodySample
from tiltx_mission.mocap.ports import udp_port_holders
from tiltx_mission.mocap.standin import GroundTruthMotive

ORIGIN = (47.397742, 8.545594, 488.0)
BODY = [BodyMap(frame="U", name="TiltX_UAV", id=1)]
CFG = MocapConfig(server_address="127.0.0.1", local_address="127.0.0.1", use_multicast=False, bodies=BODY)


def test_the_holder_of_a_port_is_found_in_proc() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        holders = udp_port_holders(port)
    assert len(holders) == 1 and holders[0].startswith(f"pid {os.getpid()} ("), holders
    assert "\n" not in holders[0]
    assert "pytest" in holders[0] or "python" in holders[0], holders
    assert udp_port_holders(port) == []  # closed: nobody


def test_a_second_standin_on_the_same_natnet_port_fails_at_once(udp_port: int) -> None:
    with GroundTruthMotive(CFG, ORIGIN, truth_port=0) as first:
        port = first.command_port
        truth = udp_port  # free: the second's truth port, which it must not keep after failing
        t0 = time.monotonic()
        with pytest.raises(UserError) as ei:
            GroundTruthMotive(CFG, ORIGIN, truth_port=truth, command_port=port)
        assert time.monotonic() - t0 < 2.0  # at once, not a timeout later
        msg = str(ei.value)
        assert f"the mocap stand-in's NatNet command port: UDP 127.0.0.1:{port} is already in use" in msg
        assert f"held by pid {os.getpid()} (" in msg  # this process holds it (the first stand-in)
        assert "--natnet-port PORT" in msg and "command_port" in msg
        assert ei.value.exit_code == 2
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", truth))  # free again: the failed stand-in kept no socket (else EADDRINUSE)
        # the first one is untouched: it still answers a client
        client = NatNetClient(CFG.model_copy(update={"command_port": port}))
        client.start(timeout_s=5.0)
        try:
            assert client.server is not None and client.server.application.startswith("Motive stand-in")
            assert f"pid {os.getpid()}" in client.server.application
            assert f"ground truth on UDP {first.truth_port}" in client.server.application
        finally:
            client.stop()


def test_a_second_standin_on_the_same_truth_port_fails_at_once() -> None:
    with GroundTruthMotive(CFG, ORIGIN, truth_port=0) as first:
        with pytest.raises(UserError) as ei:
            GroundTruthMotive(CFG, ORIGIN, truth_port=first.truth_port)
        msg = str(ei.value)
        assert f"ground-truth port: UDP 127.0.0.1:{first.truth_port} is already in use" in msg
        assert f"held by pid {os.getpid()}" in msg and "--truth-port PORT" in msg


def test_two_multicast_clients_share_their_data_port_and_both_get_every_frame(udp_port: int) -> None:
    """Motive's multicast: NatNet clients on one machine join the group on the same data port
    (SO_REUSEADDR); that is not a clash."""
    body = [RigidBodySample(1, (0.1, 0.2, 0.3), (1.0, 0.0, 0.0, 0.0), True, "TiltX_UAV")]
    with FakeMotiveServer(body, multicast=("239.255.42.99", udp_port)) as srv:
        cfg = CFG.model_copy(update={"use_multicast": True, "data_port": udp_port, "command_port": srv.command_port})
        clients = [NatNetClient(cfg), NatNetClient(cfg)]
        got: list[list[int]] = [[], []]
        for i, c in enumerate(clients):
            c.add_listener(on_frame=lambda f, i=i: got[i].append(f.frame_number))
            c.start(timeout_s=5.0)
        try:
            numbers = [srv.send_frame() for _ in range(5)]
            deadline = time.monotonic() + 5.0
            while time.monotonic() < deadline and any(len(g) < 5 for g in got):
                time.sleep(0.02)
            assert got == [numbers, numbers]
        finally:
            for c in clients:
                c.stop()


def test_a_data_port_held_unshared_fails_the_multicast_client_at_once(udp_port: int) -> None:
    cfg = CFG.model_copy(update={"use_multicast": True, "data_port": udp_port})
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as holder:
        holder.bind(("0.0.0.0", udp_port))  # no SO_REUSEADDR: a program that does not share it
        client = NatNetClient(cfg)
        with pytest.raises(UserError) as ei:
            client.start(timeout_s=5.0)
    msg = str(ei.value)
    assert (
        f"the NatNet client's data port (mocap config data_port, multicast 239.255.42.99): UDP 0.0.0.0:{udp_port}"
        in msg
    )
    assert f"held by pid {os.getpid()}" in msg and "which does not share it" in msg
    assert not client.running
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("0.0.0.0", udp_port))  # free again: the failed client kept no socket (else EADDRINUSE)


class _Sink:
    def __init__(self) -> None:
        self.sent: list[VisionEstimate] = []

    def send(self, est: VisionEstimate) -> None:
        self.sent.append(est)


def test_a_server_that_sends_no_frames_is_named_in_the_bridges_reason() -> None:
    """A run whose config names the port of a stand-in no simulator feeds (another one on this
    machine) connects to it and gets nothing: the reason preflight gives names who answered."""
    with GroundTruthMotive(CFG, ORIGIN, truth_port=0) as unfed:
        cfg = CFG.model_copy(update={"command_port": unfed.command_port})
        client = NatNetClient(cfg)
        bridge = VisionBridge(cfg, _Sink())
        bridge.attach(client)
        client.start(timeout_s=5.0)  # returns once the stand-in has answered: it is named from then on
        try:
            st = bridge.status()
            assert st.state == TrackingState.waiting
            assert st.reason.startswith(
                f"no frame from 'Motive stand-in (tiltx-mission) (pid {os.getpid()}, ground truth on UDP "
                f"{unfed.truth_port})' at 127.0.0.1:{unfed.command_port} in the "
            ), st.reason
            assert st.reason.endswith(" s since it answered")
            # once frames come and are refused, the gate's own reason is given
            assert client.server is not None
            frame = MocapFrame(FrameOfData(frame_number=1, rigid_bodies=()), time.time(), time.monotonic(), None)
            bridge.on_frame(frame)
            assert bridge.status().reason == "the vehicle's rigid body is not in the frame"
        finally:
            client.stop()


def test_cli_standin_on_a_taken_port_says_so_without_a_traceback() -> None:
    """`tiltx-mission mocap standin` while another stand-in holds NatNet's port: exit 2 (a setup
    error), the message on stderr, no traceback, within seconds."""
    with GroundTruthMotive(CFG, ORIGIN, truth_port=0) as first:
        r = subprocess.run(
            [sys.executable, "-m", "tiltx_mission", "mocap", "standin", "--origin", "47.397742,8.545594,488",
             "--truth-port", "0", "--natnet-port", str(first.command_port), "--duration-s", "30"],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    assert f"the mocap stand-in's NatNet command port: UDP 127.0.0.1:{first.command_port} is already in use" in r.stderr
    assert f"held by pid {os.getpid()} (" in r.stderr
    assert "--natnet-port PORT" in r.stderr
    assert "truth samples" not in r.stdout  # it never started serving


def test_cli_record_with_its_data_port_taken(udp_port: int, tmp_path, capsys: pytest.CaptureFixture[str]) -> None:  # type: ignore[no-untyped-def]
    from tiltx_mission.cli import main

    cfg = tmp_path / "mocap.yaml"
    cfg.write_text(f"server_address: 127.0.0.1\nlocal_address: 127.0.0.1\nuse_multicast: true\ndata_port: {udp_port}\n")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as holder:
        holder.bind(("127.0.0.1", udp_port))
        code = main(["mocap", "record", "--config", str(cfg), "--out", str(tmp_path / "x.mcap"), "--duration-s", "1"])
    assert code == 2
    err = capsys.readouterr().err
    assert (
        f"data port (mocap config data_port, multicast 239.255.42.99): UDP 0.0.0.0:{udp_port} is already in use" in err
    )
    assert "Traceback" not in err and not (tmp_path / "x.mcap").exists()


def test_the_holder_of_another_user_is_named_by_uid(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """A socket whose process cannot be read (another user's): its uid, from /proc/net/udp."""
    (tmp_path / "net").mkdir()
    head = "  sl  local_address rem_address   st tx_queue rx_queue tr tm->when retrnsmt   uid  timeout inode ref pointer drops\n"
    line = " 1: 0100007F:05E6 00000000:0000 07 00000000:00000000 00:00000000 00000000  1001        0 424242 2 0 0\n"
    (tmp_path / "net" / "udp").write_text(head + line)
    (tmp_path / "net" / "udp6").write_text(head)
    (tmp_path / "77").mkdir()  # a process whose fds are not readable: no fd folder
    assert udp_port_holders(1510, proc=tmp_path) == ["a process of user 1001"]
    assert udp_port_holders(1511, proc=tmp_path) == []
    # readable: its pid and its command line, on one line
    (tmp_path / "net" / "udp").write_text(head + line.replace("05E6", "05E7"))
    (tmp_path / "78" / "fd").mkdir(parents=True)
    os.symlink("socket:[424242]", tmp_path / "78" / "fd" / "5")
    (tmp_path / "78" / "cmdline").write_bytes(b"/usr/bin/python3\0-c\0import socket\nsocket.socket()\0")
    assert udp_port_holders(1511, proc=tmp_path) == ["pid 78 (python3 -c import socket socket.socket())"]


def test_run_with_the_data_port_taken_stops_before_the_vehicle(udp_port: int, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """`run --mocap-config` whose multicast data port another program holds unshared: exit 2 (a setup
    error), the message, no traceback; the NatNet client starts before the vehicle link, so no
    vehicle or servo was touched (nothing in the log but the run's start)."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    cfg = tmp_path / "mocap.yaml"
    cfg.write_text(f"server_address: 127.0.0.1\nlocal_address: 127.0.0.1\nuse_multicast: true\ndata_port: {udp_port}\n")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as holder:
        holder.bind(("127.0.0.1", udp_port))
        r = subprocess.run(
            [sys.executable, "-m", "tiltx_mission", "run", str(root / "missions" / "wall_inspection.yaml"),
             "--auto-confirm", "--no-link", "--mocap-config", str(cfg), "--logs-dir", str(tmp_path / "logs")],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
    assert r.returncode == 2, r.stdout + r.stderr
    assert "Traceback" not in r.stderr
    assert f"UDP 0.0.0.0:{udp_port} is already in use (held by pid {os.getpid()} (" in r.stderr
    assert "step 1/" not in r.stdout and "vehicle:" not in r.stdout  # no step ran, no vehicle link
    assert "\n" not in r.stderr.strip()  # one line
    from tiltx_mission.flightlog.audit import audit_file

    (log,) = (tmp_path / "logs").glob("*.mcap")
    assert not audit_file(log).violations
