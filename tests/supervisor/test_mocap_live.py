"""`run --mocap-config`: live NatNet poses (from a NatNet 4.1 stream that a test server on
127.0.0.1 sends, as Motive would) go into the run's own flight log on /mocap/poses, timed by the
mission clock."""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path

from supervisor_helpers import RunResult

from tiltx_mission.mocap.natnet_sim import FakeMotiveServer, RigidBodySample

MISSION = Path(__file__).parent / "missions" / "bench_throttle.yaml"
BODIES = [
    RigidBodySample(1, (0.25, 1.5, -0.75), (1.0, 0.0, 0.0, 0.0), True, "TiltX_UAV"),
    RigidBodySample(5, (0.5, 1.25, -0.5), (1.0, 0.0, 0.0, 0.0), True, "TiltX_EE"),
]


def test_live_mocap_goes_into_the_flight_log(run: Callable[..., RunResult], tmp_path: Path) -> None:
    with FakeMotiveServer(BODIES, version=(4, 1)) as srv:
        cfg = tmp_path / "mocap.yaml"
        cfg.write_text(
            f"server_address: 127.0.0.1\nlocal_address: 127.0.0.1\nuse_multicast: false\n"
            f"command_port: {srv.command_port}\n"
            "bodies:\n  - {frame: U, id: 1}\n  - {frame: E, name: TiltX_EE}\n"
        )
        stop = threading.Event()

        def stream() -> None:  # Motive streams frames at its own rate (here 50 Hz)
            k = 0
            while not stop.wait(0.02):
                if srv.connected.is_set():  # the supervisor's NatNet client said hello
                    k += 1
                    srv.send_frame(timestamp_s=k * 0.02)

        t = threading.Thread(target=stream, daemon=True)
        t.start()
        try:
            r = run(MISSION, "--time-scale", "8", "--mocap-config", str(cfg))
        finally:
            stop.set()
            t.join(timeout=5)
    assert r.code == 0, r.stdout + r.stderr
    poses = [x.msg for x in r.records("/mocap/poses")]
    assert {p.frame for p in poses} == {"U", "E"}
    ended = next(e for e in r.events() if e.kind == "mission_ended")
    assert all(0.0 <= p.t_s <= ended.t_s + 1.0 for p in poses), (
        min(p.t_s for p in poses),
        max(p.t_s for p in poses),
        ended.t_s,
    )


def test_bad_mocap_config_stops_the_run_before_anything_starts(tmp_path: Path) -> None:
    import subprocess
    import sys

    cfg = tmp_path / "mocap.yaml"
    cfg.write_text("server_adress: 127.0.0.1\n")
    log = tmp_path / "run.mcap"
    r = subprocess.run(
        [sys.executable, "-m", "tiltx_mission", "run", str(MISSION), "--mocap-config", str(cfg), "--log", str(log)],
        capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert r.returncode == 2
    assert "mocap.yaml:1:1" in r.stderr and "unknown key" in r.stderr
    assert not log.exists()
