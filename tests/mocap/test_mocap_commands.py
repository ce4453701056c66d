"""`tiltx-mission mocap px4-params` and `mocap bridge` against the simulated vehicle (real MAVSDK
over UDP) and a generated Motive stream on 127.0.0.1."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest

from tiltx_mission.cli import main
from tiltx_mission.mocap.natnet_sim import FakeMotiveServer, RigidBodySample
from tiltx_mission.vehicle.sim import SimVehicle


def test_px4_params_prints_the_table_without_a_vehicle(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["mocap", "px4-params", "--ev-delay-ms", "4.2"]) == 0
    out = capsys.readouterr().out
    for name, value in [("EKF2_EV_CTRL", "11"), ("EKF2_HGT_REF", "3"), ("EKF2_GPS_CTRL", "0"), ("EKF2_EV_DELAY", "5")]:
        assert any(line.split()[:2] == [name, value] for line in out.splitlines()), (name, out)
    assert main(["mocap", "px4-params", "--set"]) == 2
    assert "--set and --reboot need --vehicle URL" in capsys.readouterr().err


def test_px4_params_checks_sets_and_reboots(udp_port: int, capsys: pytest.CaptureFixture[str]) -> None:
    port = udp_port
    sim = SimVehicle([f"udpout://127.0.0.1:{port}"], system_id=211, heartbeat_hz=5)
    url = ["--vehicle", f"udpin://127.0.0.1:{port}", "--system-id", str(sim.system_id)]
    with sim:
        assert main(["mocap", "px4-params", *url]) == 1  # PX4's defaults: GPS, no EV
        out = capsys.readouterr().out
        assert "EKF2_EV_CTRL" in out and "SET" in out and "6 to change" in out
        assert main(["mocap", "px4-params", *url, "--set"]) == 2  # not without the confirmation
        assert "--confirm-real-hardware" in capsys.readouterr().err
        assert main(["mocap", "px4-params", *url, "--set", "--reboot", "--confirm-real-hardware"]) == 0
        out = capsys.readouterr().out
        assert "set EKF2_EV_CTRL, EKF2_HGT_REF" in out and "PX4 is rebooting for EKF2_HGT_REF, EKF2_MAG_TYPE" in out
        assert sim.param("EKF2_EV_CTRL") == 11 and sim.param("EKF2_GPS_CTRL") == 0
        threading.Event().wait(2.5)  # the reboot's silence
        assert sim.reboots == 1 and sim.positioning.param("EKF2_HGT_REF") == 3
        assert main(["mocap", "px4-params", *url]) == 0
        assert "all set for motion capture" in capsys.readouterr().out


def test_mocap_bridge_feeds_the_vehicle(udp_port: int, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    port = udp_port
    sim = SimVehicle(
        [f"udpout://127.0.0.1:{port}"], system_id=212, heartbeat_hz=5,
        params={"EKF2_EV_CTRL": 11, "EKF2_GPS_CTRL": 0},
    )  # fmt: skip
    body = [RigidBodySample(1, (0.5, 0.0, 0.25), (1.0, 0.0, 0.0, 0.0), True, "TiltX_UAV", 0.0005)]
    with sim, FakeMotiveServer(body, version=(4, 1)) as srv:
        cfg = tmp_path / "mocap.yaml"
        cfg.write_text(
            f"server_address: 127.0.0.1\nlocal_address: 127.0.0.1\nuse_multicast: false\n"
            f"command_port: {srv.command_port}\nbodies:\n  - {{frame: U, name: TiltX_UAV}}\n"
        )
        stop = threading.Event()

        def stream() -> None:
            k = 0
            while not stop.wait(0.01):
                if srv.connected.is_set():
                    k += 1  # a vehicle that moves a little (a still one would be a frozen stream)
                    srv.send_frame([RigidBodySample(1, (0.5 + 1e-4 * (k % 7), 0.0, 0.25), (1.0, 0.0, 0.0, 0.0),
                                                    True, "TiltX_UAV", 0.0005)], latency_s=0.003)  # fmt: skip

        t = threading.Thread(target=stream, daemon=True)
        t.start()
        try:
            url = ["--vehicle", f"udpin://127.0.0.1:{port}", "--system-id", str(sim.system_id)]
            assert main(["mocap", "bridge", "--config", str(cfg), *url, "--duration-s", "1"]) == 2
            assert "--confirm-real-hardware" in capsys.readouterr().err
            assert main(["mocap", "bridge", "--config", str(cfg), *url, "--origin", "47.4,8.5"]) == 2
            assert "expected LAT,LON,ALT" in capsys.readouterr().err
            assert not sim.positioning.origin_set  # no GPS: no global origin yet
            code = main(
                ["mocap", "bridge", "--config", str(cfg), *url, "--duration-s", "2.5", "--confirm-real-hardware",
                 "--origin", "47.3977420,8.5455940,488"]
            )  # fmt: skip
        finally:
            stop.set()
            t.join(timeout=5)
        est = sim.estimated_position_ned_m
    out = capsys.readouterr().out
    assert code == 0, out
    assert "tracking tracking: tracking" in out and "vision bridge: NatNet 4.1" in out
    assert "sent PX4 its global origin 47.3977420, 8.5455940, 488 m" in out
    assert sim.positioning.ev_fused > 50 and sim.position_valid
    assert sim.positioning.origin_set and sim.home == pytest.approx((47.397742, 8.545594, 488.0)), out
    assert est[0] == pytest.approx(0.5, abs=0.01) and est[2] == pytest.approx(-0.0, abs=0.3)  # Motive y-up: z_L = -y_M
