"""The bring-up checklist of hil/README.md as tests, against the real U2D2 (``TILTX_SERVO_PORT``)
or the emulator: scan, check, setup --dry-run, a small jog, zeroing into a profile copy, the
bench_check mission, and the kit's scripts and config files."""

from __future__ import annotations

import configparser
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from hil_rig import HIL, ROOT, cli, tiltx_mission_exe

from tiltx_mission.flightlog import read_typed
from tiltx_mission.profile import SERVO_ROLES, default_profile_path, load_profile

pytestmark = pytest.mark.hil

ROLE_IDS = {"tendon1": 1, "tendon2": 2, "tendon3": 3, "tilt": 4, "telescope": 5}


def test_scan_finds_five_xl330(servo_port: str) -> None:
    r = cli("servo", "scan", "--port", servo_port, "--ids", "1,2,3,4,5")
    assert r.returncode == 0, r.stdout + r.stderr
    rows = [line.split() for line in r.stdout.splitlines() if re.match(r"^\s*\d+\s+\d+\s+\d+\s", line)]
    assert sorted(int(row[0]) for row in rows) == [1, 2, 3, 4, 5], r.stdout
    assert all(row[1] == "1200" and "XL330-M288-T" in row for row in rows), r.stdout
    assert {row[3] for row in rows} == set(SERVO_ROLES)
    assert "5 servo(s)" in r.stdout


def test_check_reports_no_errors_and_the_loop_rate(servo_port: str) -> None:
    r = cli("servo", "check", "--port", servo_port, "--measure-cycles", "20")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "check: ok" in r.stdout
    assert not [line for line in r.stdout.splitlines() if line.startswith("error:")], r.stdout
    for role in SERVO_ROLES:
        assert re.search(rf"^\s+{ROLE_IDS[role]} {role}\s+model 1200 ", r.stdout, re.M), r.stdout
    assert "latency timer:" in r.stdout
    rates = [float(x) for x in re.findall(r"bus limit, [^:]*: (\d+) Hz with the latency timer", r.stdout)]
    assert len(rates) == 2 and all(x > 0 for x in rates), r.stdout
    measured = re.search(r"measured: (\d+) state reads/s", r.stdout)
    assert measured and int(measured.group(1)) > 0, r.stdout


def test_setup_dry_run_writes_nothing(servo_port: str) -> None:
    first = cli("servo", "setup", "--port", servo_port, "--dry-run")
    assert first.returncode == 0, first.stdout + first.stderr
    assert "already match the profile" in first.stdout or re.search(r"dry run: \d+ write\(s\) not made", first.stdout)
    again = cli("servo", "setup", "--port", servo_port, "--dry-run")
    assert again.stdout == first.stdout  # nothing changed on the servos


def _moved_deg(out: str) -> float:
    m = re.search(r"\(moved ([+-]?\d+(?:\.\d+)?)\)", out)
    assert m, out
    return float(m.group(1))


def test_small_jog_and_back(servo_port: str) -> None:
    r = cli("servo", "jog", "--port", servo_port, "--axis", "tendon1", "--delta-deg", "5", "--yes")
    assert r.returncode == 0, r.stdout + r.stderr
    assert _moved_deg(r.stdout) == pytest.approx(5.0, abs=0.5)
    back = cli("servo", "jog", "--port", servo_port, "--axis", "tendon1", "--delta-deg", "-5", "--yes")
    assert back.returncode == 0, back.stdout + back.stderr
    assert _moved_deg(back.stdout) == pytest.approx(-5.0, abs=0.5)


def test_jog_without_yes_asks_and_does_not_move_on_no(servo_port: str) -> None:
    r = cli("servo", "jog", "--port", servo_port, "--axis", "tilt", "--delta-deg", "5", input_text="n\n")
    assert r.returncode == 1 and "not moved" in r.stdout, r.stdout + r.stderr


def _present_ticks(servo_port: str) -> dict[str, int]:
    r = cli("servo", "check", "--port", servo_port, "--measure-cycles", "0")
    assert r.returncode == 0, r.stdout + r.stderr
    out = {}
    for role in SERVO_ROLES:
        m = re.search(rf"^\s+{ROLE_IDS[role]} {role}\s.* pos (-?\d+) ticks", r.stdout, re.M)
        assert m, r.stdout
        out[role] = int(m.group(1))
    return out


def test_zero_offsets_go_into_a_profile_copy(servo_port: str, tmp_path: Path) -> None:
    out = tmp_path / "my_arm.yaml"
    r = subprocess.run(
        [sys.executable, str(HIL / "zero_offsets.py"), "--port", servo_port, "--out", str(out)],
        capture_output=True, text=True, timeout=60, cwd=ROOT,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    ticks = _present_ticks(servo_port)
    prof = load_profile(out)
    for role in SERVO_ROLES:
        # the servos did not move between the two reads (torque holds them): within a few ticks
        assert abs(prof.servos.axis(role).zero_offset_ticks - ticks[role]) <= 3, (role, ticks)
    text = out.read_text()
    assert "PLACEHOLDER" in text  # comments of the profile are kept
    # only the axes asked for change
    r2 = subprocess.run(
        [sys.executable, str(HIL / "zero_offsets.py"), "--port", servo_port, "--profile", str(out), "--out",
         str(tmp_path / "b.yaml"), "--axes", "tilt"],
        capture_output=True, text=True, timeout=60, cwd=ROOT,
    )  # fmt: skip
    assert r2.returncode == 0, r2.stdout + r2.stderr
    assert "tilt" in r2.stdout and "tendon1" not in r2.stdout
    refused = subprocess.run(
        [sys.executable, str(HIL / "zero_offsets.py"), "--port", servo_port, "--out",
         str(default_profile_path())],
        capture_output=True, text=True, timeout=60, cwd=ROOT,
    )  # fmt: skip
    assert refused.returncode == 2 and "shipped profile" in refused.stderr, refused.stderr


def test_bench_check_mission_runs_to_completion(servo_port: str, tmp_path: Path) -> None:
    v = cli("validate", str(HIL / "bench_check.yaml"))
    assert v.returncode == 0 and "OK" in v.stdout, v.stdout + v.stderr
    log = tmp_path / "bench.mcap"
    r = cli(
        "run", str(HIL / "bench_check.yaml"), "--servos", servo_port, "--no-link", "--auto-confirm", "--log", str(log),
        timeout=180,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    recs = list(read_typed(log))
    events = [x.msg for x in recs if x.topic == "/mission/events"]
    ended = [e for e in events if e.kind == "mission_ended"]
    assert ended and ended[-1].data["outcome"] == "completed"
    assert [e.data["kind"] for e in events if e.kind == "manipulator_move_started"] == [
        "tilt", "extend", "bend", "bend", "stow",
    ]  # fmt: skip
    assert not [x for x in recs if x.topic == "/safety/decisions"]
    arm = [x.msg for x in recs if x.topic == "/manipulator/state" and x.msg.measured is not None]
    peak_tilt = max(m.measured.tilt_rad for m in arm)
    assert peak_tilt == pytest.approx(math.radians(30), abs=math.radians(3))
    assert max(m.measured.extension_m for m in arm) == pytest.approx(0.015, abs=0.002)
    last = arm[-1].measured
    assert abs(last.tilt_rad) < math.radians(1.5) and abs(last.extension_m) < 0.001 and last.kappa_per_m < 0.2
    # the servo states were logged during the run
    assert any(x.topic == "/servo/states" for x in recs)


def test_bringup_script_runs_the_same_checks(servo_port: str) -> None:
    r = subprocess.run(
        [str(HIL / "bringup.sh"), servo_port],
        capture_output=True, text=True, timeout=120, cwd=ROOT,
        env=dict(os.environ, TILTX_MISSION=tiltx_mission_exe()),
    )  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    for section in ("== servo scan", "== servo check", "== servo setup --dry-run", "bring-up checks passed"):
        assert section in r.stdout
    assert "5 servo(s)" in r.stdout and "check: ok" in r.stdout


def test_bringup_script_stops_at_the_first_failure(tmp_path: Path) -> None:
    r = subprocess.run(
        [str(HIL / "bringup.sh"), str(tmp_path / "no-such-port")],
        capture_output=True, text=True, timeout=60, cwd=ROOT,
        env=dict(os.environ, TILTX_MISSION=tiltx_mission_exe()),
    )  # fmt: skip
    assert r.returncode != 0
    assert "== servo check" not in r.stdout


def test_udev_rule_sets_latency_timer_1_for_the_u2d2() -> None:
    lines = [x for x in (HIL / "99-u2d2-latency.rules").read_text().splitlines() if x.strip() and not x.startswith("#")]
    token = re.compile(r'^[A-Za-z_]+(\{[A-Za-z_]+\})?(==|!=|=|\+=)"[^"]*"$')
    for line in lines:
        parts = [p.strip() for p in line.split(",")]
        assert all(token.match(p) for p in parts), line
    latency = next(x for x in lines if "latency_timer" in x)
    for needed in (
        'ATTRS{idVendor}=="0403"',
        'ATTRS{idProduct}=="6014"',
        'ATTR{latency_timer}="1"',
        'SUBSYSTEM=="usb-serial"',
    ):
        assert needed in latency


def test_mavlink_router_example_shares_the_pixhawk_link() -> None:
    cfg = configparser.ConfigParser(strict=True, inline_comment_prefixes=None)
    cfg.read(HIL / "mavlink-router.conf")
    uart = [cfg[s] for s in cfg.sections() if s.startswith("UartEndpoint")]
    udp = [cfg[s] for s in cfg.sections() if s.startswith("UdpEndpoint")]
    assert len(uart) == 1 and uart[0]["Device"] == "/dev/ttyAMA0" and uart[0]["Baud"] == "921600"
    ports = {int(u["Port"]) for u in udp}
    assert 14540 in ports and 14550 in ports  # our MAVSDK and QGC
    assert all(u["Mode"] in ("Normal", "Server") for u in udp)
    readme = (HIL / "README.md").read_text()
    assert "--vehicle udpin://127.0.0.1:14540" in readme and "serial:///dev/ttyAMA0:921600" in readme
