"""The SITL harness without PX4: finding the build and the skip message, instance and port
allocation, PX4's command line, process-group teardown, the UDP relay, the second MAVLink client
(against the built-in simulated vehicle) and the per-test timeout plugin. Not marked ``sitl``: these
run everywhere, so the harness is not dead code where PX4 is missing."""

from __future__ import annotations

import functools
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mavgcs import MavlinkGcs, decode_param, encode_param
from px4faults import allow_mavlink_sticks, pilot_switch
from px4sitl import (
    ENV_BUILD,
    SKIP_MESSAGE,
    Px4Sitl,
    SitlSetupError,
    allocate_instance,
    build_problem,
    find_build,
    group_alive,
    ports_for,
    px4_command,
    px4_env,
    speed_factor,
    start_process_group,
    stop_process_group,
    udp_port_free,
)
from pymavlink.dialects.v20 import common as mav
from udp_relay import COMMAND_ACK, UdpRelay, frame_msgid, free_udp_port, split_frames, wait_until

from tiltx_mission.messages import FlightMode
from tiltx_mission.vehicle.sim import SimVehicle

HERE = Path(__file__).parent
ROOT = HERE.parents[1]


# ---------------------------------------------------------------------- finding PX4


def fake_build(tmp_path: Path, *, sih: bool = True) -> Path:
    build = tmp_path / "px4_sitl_default"
    (build / "bin").mkdir(parents=True)
    px4 = build / "bin" / "px4"
    px4.write_text("#!/bin/sh\n")
    px4.chmod(0o755)
    airframes = build / "etc" / "init.d-posix" / "airframes"
    airframes.mkdir(parents=True)
    (airframes / ("10040_sihsim_quadx" if sih else "4001_gz_x500")).write_text("")
    return build


def test_unset_means_skip_with_how_to_enable() -> None:
    assert find_build({}) is None
    assert find_build({ENV_BUILD: "  "}) is None
    for needed in (ENV_BUILD, "px4_sitl_default", "bin/px4", "docs.px4.io", "run_sitl_tests.sh", "docs/sitl.md"):
        assert needed in SKIP_MESSAGE


def test_sitl_tests_skip_with_the_message_when_px4_is_missing() -> None:
    env = {k: v for k, v in os.environ.items() if k != ENV_BUILD}
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-q",
            "-rs",
            "-p",
            "no:cacheprovider",
            "-m",
            "sitl",
            str(HERE.parent / "vehicle" / "test_vehicle_link.py"),
        ],
        capture_output=True,
        text=True,
        env=env,
        cwd=ROOT,
        timeout=120,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert "passed" not in r.stdout and "failed" not in r.stdout
    assert "skipped" in r.stdout and "set PX4_SITL_DIR" in r.stdout, r.stdout


def test_a_set_but_wrong_build_is_an_error_not_a_skip(tmp_path: Path) -> None:
    with pytest.raises(SitlSetupError, match="no such folder"):
        find_build({ENV_BUILD: str(tmp_path / "nope")})
    (tmp_path / "empty").mkdir()
    with pytest.raises(SitlSetupError, match="no bin/px4"):
        find_build({ENV_BUILD: str(tmp_path / "empty")})
    build = fake_build(tmp_path / "a")
    assert find_build({ENV_BUILD: str(build)}) == build.resolve()
    (build / "bin" / "px4").chmod(0o644)
    assert "not executable" in (build_problem(build) or "")
    gz = fake_build(tmp_path / "b", sih=False)
    assert "sihsim_quadx" in (build_problem(gz) or "")


def test_speed_factor_from_the_environment() -> None:
    assert speed_factor({}) == 1.0
    assert speed_factor({"TILTX_SITL_SPEED": "2.5"}) == 2.5
    for bad in ("fast", "0", "-1", "50"):
        with pytest.raises(SitlSetupError, match="TILTX_SITL_SPEED"):
            speed_factor({"TILTX_SITL_SPEED": bad})


# ---------------------------------------------------------------------- instances, ports, command


def test_ports_follow_px4s_startup_script() -> None:
    p = ports_for(3)
    assert (p.api_remote, p.api_local, p.gcs_local, p.system_id) == (14543, 14583, 18573, 4)
    assert set(p.all_bound_by_px4) == {14583, 18573, 14283, 13033, 19453}
    assert ports_for(0).api_remote == 14540 and ports_for(9).gcs_local == 18579
    with pytest.raises(ValueError, match=r"0\.\.9"):
        ports_for(10)


def test_instances_are_exclusive_and_reused_after_release(tmp_path: Path) -> None:
    alloc = functools.partial(
        allocate_instance, lock_dir=tmp_path / "locks", px4_lock_dir=tmp_path, port_free=lambda _p: True
    )
    a = alloc(range(3))
    b = alloc(range(3))
    assert (a.instance, b.instance) == (0, 1)
    a.release()
    c = alloc(range(3))
    assert c.instance == 0
    d = alloc(range(3))
    assert d.instance == 2
    with pytest.raises(SitlSetupError) as ei:
        alloc(range(3))
    assert "held by another test process" in str(ei.value)
    for lease in (b, c, d):
        lease.release()


def test_an_instance_with_a_busy_port_or_a_running_px4_is_passed_over(tmp_path: Path) -> None:
    import fcntl

    alloc = functools.partial(allocate_instance, lock_dir=tmp_path / "locks", px4_lock_dir=tmp_path)
    # a running PX4 instance 0 holds its daemon lock
    fd = os.open(tmp_path / "px4_lock-0", os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        with alloc(range(2), port_free=lambda _p: True) as lease:
            assert lease.instance == 1
        with pytest.raises(SitlSetupError, match="already running"):
            alloc(range(1), port_free=lambda _p: True)
    finally:
        os.close(fd)
    # a real socket on an instance's ground-station port
    n = next(
        (
            k
            for k in range(10)
            if all(udp_port_free(p) for p in (ports_for(k).api_remote, *ports_for(k).all_bound_by_px4))
        ),
        None,
    )
    if n is None:
        pytest.fail("no PX4 instance with free ports on this machine to test with")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("0.0.0.0", ports_for(n).gcs_local))
        with pytest.raises(SitlSetupError, match=f"{ports_for(n).gcs_local} in use"):
            alloc([n])


def test_px4_command_line_and_environment(tmp_path: Path) -> None:
    build = tmp_path / "build"
    assert px4_command(build, 4) == [str(build / "bin" / "px4"), "-i", "4", "-d", str(build / "etc")]
    env = px4_env({"PATH": "/bin"}, 2.0, (47.397742, 8.545594, 488.0))
    assert env["PX4_SIM_MODEL"] == "sihsim_quadx" and env["PX4_SIMULATOR"] == "sihsim"
    assert env["HEADLESS"] == "1" and env["PX4_SIM_SPEED_FACTOR"] == "2" and env["PATH"] == "/bin"
    assert env["PX4_HOME_LAT"] == "47.3977420" and env["PX4_HOME_ALT"] == "488.0000000"
    assert "PX4_HOME_LAT" not in px4_env({}, 1.0)


# ---------------------------------------------------------------------- process groups


def _group(tmp_path: Path, script: str) -> subprocess.Popen[bytes]:
    return start_process_group(
        ["sh", "-c", script],
        cwd=tmp_path,
        env=os.environ,
        stdout_path=tmp_path / "o.log",
        stderr_path=tmp_path / "e.log",
    )


def test_stop_ends_the_whole_group_with_sigint(tmp_path: Path) -> None:
    proc = _group(tmp_path, "sleep 300 & sleep 300 & echo started; wait")
    wait_until(lambda: "started" in (tmp_path / "o.log").read_text(), 10.0, "children started")
    assert group_alive(proc.pid)
    rc = stop_process_group(proc, sigint_wait_s=10.0)
    assert rc in (-signal.SIGINT, 128 + signal.SIGINT), rc
    wait_until(lambda: not group_alive(proc.pid), 10.0, "the group gone")


def test_stop_escalates_to_sigkill_when_sigint_is_ignored(tmp_path: Path) -> None:
    proc = _group(tmp_path, "trap '' INT; sleep 300 & echo started; wait")
    wait_until(lambda: "started" in (tmp_path / "o.log").read_text(), 10.0, "children started")
    rc = stop_process_group(proc, sigint_wait_s=0.5)
    assert rc == -signal.SIGKILL
    wait_until(lambda: not group_alive(proc.pid), 10.0, "the group gone")


def test_stop_kills_children_left_behind_by_a_leader_that_exited(tmp_path: Path) -> None:
    proc = _group(tmp_path, "sleep 300 & exit 0")
    assert proc.wait(10) == 0
    assert group_alive(proc.pid)  # the orphaned sleep
    assert stop_process_group(proc) == 0
    wait_until(lambda: not group_alive(proc.pid), 10.0, "the orphan gone")


def test_groups_left_running_are_stopped_when_python_exits(tmp_path: Path) -> None:
    script = (
        "import os, sys\n"
        f"sys.path.insert(0, {str(HERE)!r})\n"
        "from pathlib import Path\n"
        "from px4sitl import start_process_group\n"
        f"p = start_process_group(['sleep', '300'], cwd=Path({str(tmp_path)!r}), env=os.environ,\n"
        f"    stdout_path=Path({str(tmp_path / 'o.log')!r}), stderr_path=Path({str(tmp_path / 'e.log')!r}))\n"
        "print(p.pid)\n"
    )
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    pgid = int(r.stdout.strip())
    wait_until(lambda: not group_alive(pgid), 10.0, "the group stopped at exit")


class SleepyPx4(Px4Sitl):
    """A stand-in PX4 that prints its instance and then just runs."""

    def command(self) -> list[str]:
        return [
            "sh",
            "-c",
            f'echo "INFO  [px4] instance {self.ports.instance}"; echo "$PX4_SIM_MODEL" >&2; exec sleep 300',
        ]


class CrashingPx4(Px4Sitl):
    def command(self) -> list[str]:
        return ["sh", "-c", "echo 'ERROR [init] Unknown model'; exit 3"]


async def test_px4_process_lifecycle_logs_and_early_exit(tmp_path: Path) -> None:
    lease = allocate_instance(lock_dir=tmp_path / "locks")
    px4 = SleepyPx4(tmp_path / "build", tmp_path / "px4", lease)
    with px4:
        wait_until(lambda: "instance" in px4.output(), 10.0, "PX4 output")
        assert px4.running()
        assert f"instance {lease.instance}" in px4.output()
        assert "sihsim_quadx" in px4.stderr_path.read_text()
        pgid = px4.proc.pid  # type: ignore[union-attr]
    assert not px4.running() and px4.returncode == -signal.SIGINT
    wait_until(lambda: not group_alive(pgid), 10.0, "PX4's group gone")
    assert (tmp_path / "px4" / "px4.stdout.log").exists()  # the log stays in the test's folder
    assert allocate_instance([lease.instance], lock_dir=tmp_path / "locks").instance == lease.instance  # released

    with pytest.raises(SitlSetupError, match="not empty"):
        SleepyPx4(tmp_path / "build", tmp_path, allocate_instance(lock_dir=tmp_path / "locks2")).start()

    crash = CrashingPx4(tmp_path / "build", tmp_path / "crash", allocate_instance(lock_dir=tmp_path / "locks3"))
    with crash, pytest.raises(SitlSetupError) as ei:
        await crash.connect_ready(f"udpin://127.0.0.1:{free_udp_port()}", timeout_s=20.0)
    assert "exited with 3" in str(ei.value) and "Unknown model" in str(ei.value)


# ---------------------------------------------------------------------- MAVLink frames and the relay


def _frames(*msgs: mav.MAVLink_message, signed: bool = False) -> list[bytes]:
    m = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    if signed:
        m.signing.secret_key = b"k" * 32
        m.signing.sign_outgoing = True
    return [bytes(x.pack(m)) for x in msgs]


HB = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, 0, 0, 0, 3)
ACK = mav.MAVLink_command_ack_message(400, 0, 0, 0, 0, 0)
ATT = mav.MAVLink_attitude_message(1, 0.1, 0.2, 0.3, 0, 0, 0)


def test_split_frames_v1_v2_signed_and_junk() -> None:
    v2 = _frames(HB, ACK, ATT)
    assert split_frames(b"".join(v2)) == v2
    assert [frame_msgid(f) for f in v2] == [0, COMMAND_ACK, 30]
    signed = _frames(ACK, HB, signed=True)
    assert split_frames(b"".join(signed)) == signed and [frame_msgid(f) for f in signed] == [COMMAND_ACK, 0]
    m1 = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    m1.WIRE_PROTOCOL_VERSION = "1.0"
    v1 = bytes(ACK.pack(m1, force_mavlink1=True))
    assert v1[0] == 0xFE and frame_msgid(v1) == COMMAND_ACK
    data = b"\x01\x02" + v1 + v2[0] + v2[1][:5]
    assert split_frames(data) == [b"\x01\x02", v1, v2[0], v2[1][:5]]
    assert frame_msgid(b"\x01\x02") is None


def _pair() -> tuple[socket.socket, socket.socket, UdpRelay]:
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 0))
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.bind(("127.0.0.1", 0))
    for s in (vehicle, client):
        s.settimeout(5.0)
    relay = UdpRelay(("127.0.0.1", free_udp_port()), client.getsockname()).start()
    return vehicle, client, relay


def _until(sock: socket.socket, marker: bytes) -> list[bytes]:
    got = []
    while True:
        data, _ = sock.recvfrom(65536)
        got.append(data)
        if data == marker:
            return got


def test_relay_passes_both_ways_and_cut_drops_both_ways() -> None:
    vehicle, client, relay = _pair()
    try:
        vehicle.sendto(b"v1", relay.listen)
        data, relay_b = client.recvfrom(100)
        assert data == b"v1"
        client.sendto(b"c1", relay_b)
        assert vehicle.recvfrom(100) == (b"c1", relay.listen)

        relay.cut()
        for i in range(5):
            vehicle.sendto(b"lost-v%d" % i, relay.listen)
            client.sendto(b"lost-c%d" % i, relay_b)
        wait_until(lambda: relay.counters.dropped_cut == 10, 5.0, "10 datagrams dropped")
        relay.restore()
        vehicle.sendto(b"v2", relay.listen)
        client.sendto(b"c2", relay_b)
        assert _until(client, b"v2") == [b"v2"]
        assert _until(vehicle, b"c2") == [b"c2"]

        relay.cut_for(0.3)  # restores by itself
        assert relay.is_cut
        wait_until(lambda: not relay.is_cut, 5.0, "restored")
        vehicle.sendto(b"v3", relay.listen)
        assert _until(client, b"v3") == [b"v3"]
    finally:
        relay.stop()
        vehicle.close()
        client.close()


def test_relay_drops_and_delays_chosen_messages_inside_datagrams() -> None:
    vehicle, client, relay = _pair()
    rx = mav.MAVLink(None)
    try:
        relay.drop_to_client({COMMAND_ACK})
        vehicle.sendto(b"".join(_frames(HB, ACK, ATT)), relay.listen)
        data, _ = client.recvfrom(65536)
        assert [m.get_type() for m in rx.parse_buffer(data)] == ["HEARTBEAT", "ATTITUDE"]
        assert relay.counters.dropped_frames == 1
        relay.drop_to_client(())
        relay.delay_to_client(COMMAND_ACK, 2.0)  # long: order holds on a loaded machine
        vehicle.sendto(_frames(ACK)[0], relay.listen)
        vehicle.sendto(_frames(HB)[0], relay.listen)
        first, _ = client.recvfrom(65536)
        second, _ = client.recvfrom(65536)
        assert [m.get_type() for m in rx.parse_buffer(first) + rx.parse_buffer(second)] == ["HEARTBEAT", "COMMAND_ACK"]
    finally:
        relay.stop()
        vehicle.close()
        client.close()


# ---------------------------------------------------------------------- the second MAVLink client


def test_param_encoding_is_bytewise_for_integers() -> None:
    raw = encode_param(2, mav.MAV_PARAM_TYPE_INT32)
    assert raw != 2.0 and decode_param(raw, mav.MAV_PARAM_TYPE_INT32) == 2
    assert encode_param(2.5, mav.MAV_PARAM_TYPE_REAL32) == 2.5


def test_gcs_client_against_the_simulated_vehicle() -> None:
    gcs_port = free_udp_port()
    sim = SimVehicle(
        [f"udpout://127.0.0.1:{free_udp_port()}", f"udpin://127.0.0.1:{gcs_port}"],
        system_id=7,
        params={"COM_RC_IN_MODE": 0},
    )
    sim.start()
    pilot = MavlinkGcs(f"udpout:127.0.0.1:{gcs_port}", 7).start()
    try:
        pilot.wait_heartbeat(10.0)
        assert pilot.mode == FlightMode.hold and pilot.armed is False
        assert pilot.param_value("MIS_TAKEOFF_ALT") == pytest.approx(2.5)
        assert pilot.param_set("MIS_TAKEOFF_ALT", 4.0) == pytest.approx(4.0)
        assert sim.params["MIS_TAKEOFF_ALT"][0] == pytest.approx(4.0)
        allow_mavlink_sticks(pilot)  # RC only (0) -> RC or MAVLink (3)
        assert sim.params["COM_RC_IN_MODE"][0] == 3
        with pytest.raises(TimeoutError, match="NO_SUCH_PARAM"):
            pilot.param_get("NO_SUCH_PARAM", timeout_s=1.0)
        assert pilot.command_long(mav.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,)) == mav.MAV_RESULT_ACCEPTED
        wait_until(lambda: pilot.armed is True, 10.0, "armed seen in the heartbeat")
        # PX4 main's first ack of DO_SET_MODE is mavlink_receiver's ACCEPTED even when commander
        # refuses (offboard without setpoints): the heartbeat keeps the mode
        t_off = time.monotonic()
        assert pilot.set_mode(FlightMode.offboard) == mav.MAV_RESULT_ACCEPTED
        time.sleep(0.5)  # wall clock on purpose: heartbeats come meanwhile, and none may show offboard
        assert FlightMode.offboard not in pilot.modes_since(t_off) and pilot.mode == FlightMode.hold
        assert pilot_switch(pilot, FlightMode.offboard, timeout_s=1.5) != mav.MAV_RESULT_ACCEPTED
        t0 = time.monotonic()
        assert pilot_switch(pilot, FlightMode.posctl) == mav.MAV_RESULT_ACCEPTED
        assert pilot.wait_mode({FlightMode.posctl}, 10.0, since=t0) == FlightMode.posctl
        assert pilot.modes_since(t0) == [FlightMode.posctl]
        assert pilot.command_long(mav.MAV_CMD_COMPONENT_ARM_DISARM, (0.0,)) == mav.MAV_RESULT_ACCEPTED
        wait_until(lambda: pilot.armed is False, 10.0, "disarmed seen in the heartbeat")
    finally:
        pilot.close()
        sim.stop()
    # a silent observer (no heartbeats) is still answered
    sim2 = SimVehicle([f"udpin://127.0.0.1:{gcs_port}"], system_id=8)
    sim2.start()
    observer = MavlinkGcs(f"udpout:127.0.0.1:{gcs_port}", 8, heartbeat=False).start()
    try:
        observer.wait_heartbeat(10.0)
        assert observer.mode is not None
    finally:
        observer.close()
        sim2.stop()


# ---------------------------------------------------------------------- the timeout plugin


def test_timeout_plugin_fails_a_hanging_test(tmp_path: Path) -> None:
    (tmp_path / "test_hang.py").write_text(
        "import threading\n\ndef test_hangs():\n    threading.Event().wait(60)\n\ndef test_quick():\n    pass\n"
    )
    r = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "sitl_timeout", "--sitl-timeout-s", "1",
         "-c", os.devnull, "--rootdir", str(tmp_path), str(tmp_path / "test_hang.py")],
        capture_output=True,
        text=True,
        env=dict(os.environ, PYTHONPATH=str(HERE)),
        timeout=60,
    )  # fmt: skip
    assert r.returncode == 1, r.stdout + r.stderr
    assert "1 failed, 1 passed" in r.stdout and "SitlTestTimeout" in r.stdout, r.stdout


# ---------------------------------------------------------------------- the runner script


def test_runner_script_refuses_to_run_without_a_px4_build(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k != ENV_BUILD}
    r = subprocess.run([str(HERE / "run_sitl_tests.sh")], capture_output=True, text=True, env=env, timeout=30)
    assert r.returncode == 2 and "PX4_SITL_DIR is not set" in r.stderr and "docs/sitl.md" in r.stderr
    r = subprocess.run(
        [str(HERE / "run_sitl_tests.sh")],
        capture_output=True,
        text=True,
        env={**env, ENV_BUILD: str(tmp_path)},
        timeout=30,
    )
    assert r.returncode == 2 and "expected bin/px4 and etc/" in r.stderr


@pytest.mark.parametrize("jobs", ["0", "two", "-1"])
def test_runner_script_refuses_a_bad_number_of_jobs(tmp_path: Path, jobs: str) -> None:
    build = tmp_path / "build"
    (build / "bin").mkdir(parents=True)
    (build / "etc").mkdir()
    (build / "bin" / "px4").write_text("#!/bin/sh\n")
    (build / "bin" / "px4").chmod(0o755)
    env = {**os.environ, ENV_BUILD: str(build), "TILTX_SITL_JOBS": jobs}
    r = subprocess.run([str(HERE / "run_sitl_tests.sh")], capture_output=True, text=True, env=env, timeout=30)
    assert r.returncode == 2 and f"TILTX_SITL_JOBS={jobs}: must be a whole number >= 1" in r.stderr, r.stderr
