"""`tiltx-mission servo ...` against the emulator, as on hardware (the emulator's port is given as
--port, exactly like /dev/ttyUSB0)."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import dynamixel_sdk as sdk
import pytest

from tiltx_mission.cli import main
from tiltx_mission.profile import HardwareProfile
from tiltx_mission.servo import control_table as ct
from tiltx_mission.servo.emulator import Emulator, EmulatorProcess


@pytest.fixture
def emu(profile: HardwareProfile):  # type: ignore[no-untyped-def]
    e = Emulator(profile.servos.ids, baud=1_000_000, wire_model=False, time_scale=10.0).start()
    try:
        yield e
    finally:
        e.stop()


def test_without_port_says_how_to_use_the_emulator(capsys: pytest.CaptureFixture[str]) -> None:
    for cmd in (["scan"], ["check"], ["setup", "--dry-run"], ["jog", "--axis", "tilt", "--delta-deg", "1"]):
        assert main(["servo", *cmd]) == 2
        err = capsys.readouterr().err
        assert "no --port given" in err and "--emulate" in err and "servo emulate --link" in err
        assert "Traceback" not in err


def test_scan_lists_ids_models_firmware(emu: Emulator, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["servo", "scan", "--port", emu.port, "--ids", "0,1,2,3,4,5,6"]) == 0
    out = capsys.readouterr().out
    for i, role in enumerate(("tendon1", "tendon2", "tendon3", "tilt", "telescope"), start=1):
        assert f"{i:>3}   1200        46  {role}" in out
    assert "5 servo(s)" in out


def test_scan_reports_a_missing_servo_and_the_factory_baud_hint(
    emu: Emulator, capsys: pytest.CaptureFixture[str]
) -> None:
    emu.inject(3, "unplug")
    assert main(["servo", "scan", "--port", emu.port, "--ids", "1,2,3,4,5"]) == 1
    assert "missing from the profile: 3 (tendon3)" in capsys.readouterr().out
    assert main(["servo", "scan", "--port", emu.port, "--ids", "1,2", "--baud", "115200"]) == 1
    assert "try --baud 57600" in capsys.readouterr().out


def test_check_reports_state_errors_and_the_bus_limit(emu: Emulator, capsys: pytest.CaptureFixture[str]) -> None:
    emu.inject(2, "overload")
    assert main(["servo", "check", "--port", emu.port, "--measure-cycles", "0"]) == 1
    out = capsys.readouterr().out
    assert "error: servo 2 (tendon2) hardware error: overload" in out
    assert "mode 3, the profile wants 4 (extended_position)" in out
    # factory return delay 500 us, 1 Mbaud, no latency timer on a pty: the U2D2 default is assumed
    assert "assuming the U2D2 default of 16 ms" in out
    assert "bus limit, goal + position only (133 bytes, 5x500 us return delay): 62 Hz" in out
    assert "(261 Hz on the wire alone)" in out
    assert "udev rule" in out and 'ATTR{latency_timer}="1"' in out
    assert "check: FAILED" in out


def test_check_ok_after_setup(emu: Emulator, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["servo", "setup", "--port", emu.port]) == 0
    capsys.readouterr()
    assert main(["servo", "check", "--port", emu.port, "--measure-cycles", "5"]) == 0
    out = capsys.readouterr().out
    assert "check: ok" in out and "warning: servo" not in out
    assert "measured:" in out
    assert "fast sync read: every servo answers it; the run will use the fast sync read" in out


def test_check_says_when_the_servos_do_not_answer_the_fast_read(
    emu: Emulator, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    emu.fast_read = False  # firmware without the instruction: no answer
    assert main(["servo", "setup", "--port", emu.port]) == 0
    capsys.readouterr()
    assert main(["servo", "check", "--port", emu.port, "--measure-cycles", "0"]) == 0
    out = capsys.readouterr().out
    assert "fast sync read: not usable (" in out and "the run will use the sync read" in out
    assert "check: ok" in out
    # a profile that insists on the fast read fails the check, naming why
    from tiltx_mission.profile import default_profile_path

    text = default_profile_path().read_text()
    assert "  read_mode: auto" in text
    prof = tmp_path / "fast.yaml"
    prof.write_text(text.replace("  read_mode: auto", "  read_mode: fast"))
    assert main(["servo", "check", "--port", emu.port, "--profile", str(prof), "--measure-cycles", "0"]) == 1
    out = capsys.readouterr().out
    assert "error: read_mode fast in the profile, but the servos do not answer it" in out
    assert "check: FAILED" in out


def test_setup_dry_run_writes_nothing(
    emu: Emulator, profile: HardwareProfile, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["servo", "setup", "--port", emu.port, "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "would write: servo 4 (tilt) operating_mode: 3 -> 5" in out
    assert "would write: servo 1 (tendon1) return_delay_time: 250 -> 0" in out
    assert "dry run" in out
    assert all(emu.servo(i).mode == ct.MODE_POSITION for i in profile.servos.ids)


def test_setup_from_factory_baud_to_the_profile(profile: HardwareProfile, capsys: pytest.CaptureFixture[str]) -> None:
    e = Emulator(profile.servos.ids, baud=57_600, wire_model=False).start()
    try:
        assert main(["servo", "setup", "--port", e.port]) == 0  # finds them at the factory baud itself
        out = capsys.readouterr().out
        assert "trying the factory 57600 baud" in out
        assert "all servos answer at 1000000 baud" in out
        for role in ("tendon1", "tilt"):
            ax = profile.servos.axis(role)
            s = e.servo(ax.id)
            assert s.get("baud_rate") == ct.BAUD_TO_CODE[1_000_000]
            assert s.mode == ax.mode.register_value
            assert s.get("return_delay_time") == 0
            assert s.get("current_limit") == round(ax.current_limit_ma)
        assert main(["servo", "setup", "--port", e.port]) == 0
        assert "already match the profile" in capsys.readouterr().out
    finally:
        e.stop()


def test_setup_assigns_an_id_to_a_lone_servo(capsys: pytest.CaptureFixture[str]) -> None:
    e = Emulator((1,), wire_model=False).start()
    try:
        assert main(["servo", "setup", "--port", e.port, "--assign-id", "tilt", "--ids", "1,4"]) == 0
        assert "servo 1 is now id 4 (tilt)" in capsys.readouterr().out
        assert e.servo(1).get("id") == 4
    finally:
        e.stop()


def test_jog_moves_one_axis_by_the_delta(
    emu: Emulator, profile: HardwareProfile, capsys: pytest.CaptureFixture[str]
) -> None:
    tilt = profile.servos.tilt.id
    assert main(["servo", "jog", "--port", emu.port, "--axis", "tilt", "--delta-deg", "-45", "--yes"]) == 0
    assert "moved -45.0" in capsys.readouterr().out
    assert emu.servo(tilt).get("present_position") == round(math.radians(-45) / ct.RAD_PER_TICK)
    others = [i for i in profile.servos.ids if i != tilt]
    assert all(emu.servo(i).pos == 0.0 for i in others)


def test_jog_asks_first(emu: Emulator, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setattr("builtins.input", lambda q: "n")
    assert main(["servo", "jog", "--port", emu.port, "--axis", "tendon2", "--delta-deg", "10"]) == 1
    assert "not moved" in capsys.readouterr().out
    assert emu.servo(2).pos == 0.0


def test_jog_is_bounded_and_refuses_a_faulted_servo(emu: Emulator, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["servo", "jog", "--port", emu.port, "--axis", "tilt", "--delta-deg", "91", "--yes"]) == 2
    assert "at most 90 motor degrees" in capsys.readouterr().err
    emu.inject(5, "overheat")
    assert main(["servo", "jog", "--port", emu.port, "--axis", "telescope", "--delta-deg", "5", "--yes"]) == 2
    assert "hardware error (overheating)" in capsys.readouterr().err


def test_emulate_prints_its_port_takes_faults_and_stops_on_ctrl_c(tmp_path: Path) -> None:
    link = tmp_path / "ttyDXL"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "tiltx_mission",
            "servo",
            "emulate",
            "--link",
            str(link),
            "--ids",
            "1,2",
            "--no-wire-model",
        ],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None and proc.stdin is not None
        assert proc.stdout.readline().strip() == str(link)
        port = sdk.PortHandler(str(link))
        assert port.openPort()
        ph = sdk.PacketHandler(2.0)
        # the emulator has just started: on a loaded machine its first reply can miss the SDK's
        # ~36 ms ping timeout, as a servo still booting would; the bus code retries too
        first = []
        while len(first) < 5 and (1200, sdk.COMM_SUCCESS) not in first:
            first.append(ph.ping(port, 2)[:2])
        assert (1200, sdk.COMM_SUCCESS) in first, first
        # late replies to the pings that timed out may still come: a reply from servo 1 comes after
        # them (the emulator answers in order; the SDK drops the replies of another id it reads)
        barrier = []
        while len(barrier) < 5 and sdk.COMM_SUCCESS not in barrier:
            barrier.append(ph.ping(port, 1)[1])
        assert sdk.COMM_SUCCESS in barrier, barrier
        proc.stdin.write("unplug:2\n")
        proc.stdin.flush()
        assert proc.stdout.readline().strip() == "ok unplug:2"
        assert ph.ping(port, 2)[1] == sdk.COMM_RX_TIMEOUT
        assert ph.ping(port, 1)[1] == sdk.COMM_SUCCESS
        port.closePort()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 0
        assert not link.exists()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_emulator_process_helper() -> None:
    with EmulatorProcess(["--ids", "7", "--no-wire-model"]) as ep:
        assert os.path.exists(ep.port)
        port = sdk.PortHandler(ep.port)
        assert port.openPort()
        assert sdk.PacketHandler(2.0).ping(port, 7)[:2] == (1200, sdk.COMM_SUCCESS)
        port.closePort()


def test_check_reads_the_usb_latency_timer(
    emu: Emulator, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from tiltx_mission.servo import port

    # a sysfs tree as Linux has it for a U2D2 on this port name (the emulator's pty stands in)
    tty = Path(os.path.realpath(emu.port)).name
    (tmp_path / tty).mkdir()
    (tmp_path / tty / "latency_timer").write_text("16\n")
    monkeypatch.setattr(port, "SYSFS_USB_SERIAL", tmp_path)
    assert main(["servo", "setup", "--port", emu.port]) == 0
    capsys.readouterr()
    assert main(["servo", "check", "--port", emu.port, "--measure-cycles", "0"]) == 0
    out = capsys.readouterr().out
    assert f"latency timer: 16 ms (read from {tmp_path / tty / 'latency_timer'})" in out
    assert "caps the loop at 62.5 Hz" in out
    assert f"echo 1 | sudo tee {tmp_path / tty / 'latency_timer'}" in out
    (tmp_path / tty / "latency_timer").write_text("1\n")
    assert main(["servo", "check", "--port", emu.port, "--measure-cycles", "0"]) == 0
    out = capsys.readouterr().out
    # RDT 0 after setup, 1 ms timer: the notes' 500 Hz for goal + position
    assert "goal + position only (133 bytes, 5x0 us return delay): 500 Hz with the latency timer" in out
    assert "caps the loop" not in out


def test_emulate_flag_runs_in_process(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["servo", "scan", "--emulate", "--ids", "1,2,3,4,5,6"]) == 0
    out = capsys.readouterr().out
    assert "(emulator: 5 XL330-M288-T on /dev/pts/" in out and "5 servo(s)" in out


def test_servo_without_subcommand_prints_help(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["servo"]) == 2
    out = capsys.readouterr().out
    for sub in ("emulate", "scan", "check", "setup", "jog"):
        assert sub in out


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--baud", "12345"], "not an XL330 baud rate"),
        (["--time-scale", "0"], "must be positive"),
        (["--fault", "unplug:9"], "no servo 9"),
        (["--fault", "melt:1"], "unknown kind"),
    ],
)
def test_emulate_rejects_bad_options(argv: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["servo", "emulate", *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
