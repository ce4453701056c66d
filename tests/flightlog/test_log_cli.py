"""`tiltx-mission log info|export|recover` on generated logs."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from tiltx_mission.cli import main
from tiltx_mission.flightlog import FlightLogWriter, run_info
from tiltx_mission.messages import Event, EventLevel, ManipulatorState, MissionProgress, RunState

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute


def make_log(path: Path, samples: dict, close: bool = True) -> None:
    w = FlightLogWriter(
        path, run_info(mission="wall_inspection", profile="tiltx_paper", argv=["tiltx-mission", "run", "m.yaml"])
    )
    w.write("/mission/progress", MissionProgress(t_s=0.0, mission="wall_inspection", state=RunState.running))
    w.write("/mission/events", Event(t_s=0.5, level=EventLevel.info, source="mission", kind="step", message="takeoff"))
    for topic, msg in samples.items():
        w.write(topic, msg)
    w.write("/manipulator/state", ManipulatorState(t_s=14.0))  # fault cleared
    w.write("/mission/progress", MissionProgress(t_s=15.0, mission="wall_inspection", state=RunState.failsafe))
    if close:
        w.close(outcome="failsafe", exit_code=3)


def test_info_text(tmp_path: Path, samples: dict, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "run.mcap"
    make_log(path, samples)
    assert main(["log", "info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "wall_inspection" in out
    assert "ended:     failsafe (exit code 3)" in out
    assert "/vehicle/state" in out
    assert "battery_low: battery 0.18 < 0.25 -> retract_arm, return_to_launch" in out
    assert "manipulator: tilt overload" in out
    assert "servo tilt: hardware_error=0x04, alert" in out
    assert "manipulator: cleared" in out
    assert "warning  vehicle/battery_low: battery 30 %" in out
    assert "takeoff" not in out.split("events (warning and above)")[1], "info events are not listed"


def test_info_groups_servo_faults_seen_together(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from tiltx_mission.messages import ServoState, ServoStates

    path = tmp_path / "run.mcap"
    with FlightLogWriter(path) as w:
        roles = ("tendon1", "tendon2", "tilt")
        w.write(
            "/servo/states",
            ServoStates(t_s=1.0, servos=[ServoState(role=r, id=i, online=False) for i, r in enumerate(roles)]),
        )
        w.write("/servo/states", ServoStates(t_s=2.0, servos=[ServoState(role=r, id=i) for i, r in enumerate(roles)]))
    assert main(["log", "info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "servos tendon1, tendon2, tilt: offline" in out
    assert "servos tendon1, tendon2, tilt: cleared" in out


def test_info_json(tmp_path: Path, samples: dict, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "run.mcap"
    make_log(path, samples)
    assert main(["log", "info", str(path), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["complete"] and not s["torn"]
    assert s["mission"] == "wall_inspection" and s["profile"] == "tiltx_paper"
    assert s["ended"] == "failsafe" and s["exit_code"] == 3
    assert s["final_mission_state"] == "failsafe"
    assert s["counts"]["/mission/progress"] == 3 and s["counts"]["/manipulator/state"] == 2
    assert s["messages"] == sum(s["counts"].values()) == len(samples) + 4
    assert [d["rule"] for d in s["safety_decisions"]] == ["battery_low"]
    assert [f["fault"] for f in s["faults"] if f["source"] == "manipulator"] == ["tilt overload", "cleared"]
    assert s["duration_s"] >= 0 and s["supervisor_time_s"] == [0.0, 15.0]
    assert s["command_line"] == ["tiltx-mission", "run", "m.yaml"]


def test_info_on_a_torn_log(tmp_path: Path, samples: dict, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "run.mcap"
    make_log(path, samples, close=False)
    path.write_bytes(path.read_bytes()[:-30])
    assert main(["log", "info", str(path), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["torn"] and not s["complete"]
    assert s["ended"].startswith("last mission state") and "not closed" in s["ended"]


def test_export_csv(tmp_path: Path, samples: dict, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "run.mcap"
    make_log(path, samples)
    out = tmp_path / "csv"
    assert main(["log", "export", str(path), "--csv", str(out)]) == 0
    files = sorted(p.name for p in out.iterdir())
    assert files == sorted(
        [
            "vehicle_state.csv",
            "manipulator_state.csv",
            "servo_states.csv",
            "mission_progress.csv",
            "mission_events.csv",
            "safety_decisions.csv",
            "operator_commands.csv",
            "bench_samples.csv",
            "mocap_poses.csv",
            "pilot_guidance.csv",
        ]
    )
    with open(out / "vehicle_state.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 1
    v = samples["/vehicle/state"]
    assert rows[0]["log_time_unix_s"]
    assert float(rows[0]["position_ned_n_m"]) == v.position_ned_m[0]
    assert float(rows[0]["position_ned_d_m"]) == v.position_ned_m[2]
    assert float(rows[0]["velocity_ned_e_m_s"]) == v.velocity_ned_m_s[1]
    assert float(rows[0]["attitude_q_w"]) == 1.0
    assert rows[0]["flight_mode"] == "HOLD"
    with open(out / "manipulator_state.csv", newline="") as f:
        mrows = list(csv.DictReader(f))
    # a missing vector in the second record still has its columns, empty
    assert mrows[1]["tip_position_u_x_m"] == "" and float(mrows[0]["tip_position_u_x_m"]) == 0.3
    assert float(mrows[0]["commanded_tilt_rad"]) == 1.5708
    assert float(mrows[0]["tilt_position_rad"]) == 0.75
    assert float(mrows[0]["tip_q_u_y"]) == 0.7071
    with open(out / "bench_samples.csv", newline="") as f:
        brow = next(csv.DictReader(f))
    assert float(brow["tendon_deltas_1_m"]) == 0.001
    with open(out / "mission_events.csv", newline="") as f:
        erows = list(csv.DictReader(f))
    assert json.loads(erows[1]["data"]) == {"a": 1}
    assert main(["log", "export", str(path), "--csv", str(tmp_path / "one"), "--topic", "/mocap/poses"]) == 0
    assert [p.name for p in (tmp_path / "one").iterdir()] == ["mocap_poses.csv"]


def test_recover_cli(tmp_path: Path, samples: dict, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "run.mcap"
    make_log(path, samples, close=False)
    assert main(["log", "recover", str(path)]) == 0
    out = capsys.readouterr().out
    assert "run.recovered.mcap" in out and "torn" in out
    assert main(["log", "info", str(tmp_path / "run.recovered.mcap"), "--json"]) == 0


@pytest.mark.parametrize(
    "argv",
    [
        ["log", "info", "{missing}"],
        ["log", "info", "{text}"],
        ["log", "export", "{text}", "--csv", "{dir}"],
        ["log", "export", "{log}"],
        ["log", "export", "{log}", "--csv", "{dir}", "--topic", "/nope"],
        ["log", "recover", "{missing}"],
    ],
)
def test_bad_input_is_one_line(
    tmp_path: Path, samples: dict, capsys: pytest.CaptureFixture[str], argv: list[str]
) -> None:
    text = tmp_path / "notes.txt"
    text.write_text("not a log\n")
    log = tmp_path / "run.mcap"
    make_log(log, samples)
    subs = {
        "{missing}": str(tmp_path / "nope.mcap"),
        "{text}": str(text),
        "{dir}": str(tmp_path / "out"),
        "{log}": str(log),
    }
    assert main([subs.get(a, a) for a in argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("tiltx-mission log: error: ")
    assert "Traceback" not in err
