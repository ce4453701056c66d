"""`log audit`: each invariant on small synthetic logs (one that breaks it, one that keeps it, one
without the evidence), the log recorded before the failsafe latch (issue #16), a clean simulator
run, and the command line."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "supervisor"))
from supervisor_helpers import RunResult

from tiltx_mission.cli import main
from tiltx_mission.flightlog import FlightLogWriter, LogRecord, read_typed, run_info
from tiltx_mission.flightlog.audit import audit, audit_file
from tiltx_mission.flightlog.audit_log import STATE_GAP_LIMIT_S
from tiltx_mission.flightlog.audit_results import AuditReport
from tiltx_mission.messages import ManipulatorState, VehicleState

DATA = Path(__file__).parent / "data"
PREFIX_LOG = DATA / "wall_inspection_battery_at_confirm_prefix.mcap"
ROOT = Path(__file__).parents[2]
CLOSED = {"run": {"command_line": "[]"}, "run_end": {"outcome": "completed"}}

STOW = {"tilt_rad": 0.0, "extension_m": 0.0, "kappa_per_m": 0.0, "phi_rad": 0.0}
TILTED = {"tilt_rad": 1.2, "extension_m": 0.03, "kappa_per_m": 0.0, "phi_rad": 0.0}


class Log:
    """A synthetic log: records in file order, each ``dt`` of mission time and ``wall`` seconds of
    wall time (1 ms unless told) after the one before."""

    def __init__(self) -> None:
        self.records: list[LogRecord] = []
        self.t = 0.0
        self.wall = 1_000.0

    def add(self, topic: str, data: dict[str, Any], dt: float = 0.01, wall: float | None = None) -> LogRecord:
        self.t += dt
        self.wall += 0.001 if wall is None else wall
        data = {"t_s": self.t, **data}
        rec = LogRecord(topic, int(self.wall * 1e9), self.t, data)
        self.records.append(rec)
        return rec

    def event(self, kind: str, message: str = "", /, **data: Any) -> LogRecord:
        return self.add(
            "/mission/events",
            {"level": "info", "source": "test", "kind": kind, "message": message or kind, "data": data},
        )

    def decision(self, rule: str, /, *actions: str, **kw: Any) -> LogRecord:
        return self.add("/safety/decisions", {"rule": rule, "reason": "test", "actions": list(actions)}, **kw)

    def vehicle(self, in_air: bool = True, armed: bool = True, d: float = -2.0, **kw: Any) -> LogRecord:
        return self.add(
            "/vehicle/state",
            {"armed": armed, "in_air": in_air, "flight_mode": "HOLD", "position_ned_m": [0.0, 0.0, d]},
            **kw,
        )

    def arm(
        self, stowed: bool, cfg: dict[str, float] | None = None, move: str | None = None, tip_d: float | None = None
    ) -> LogRecord:
        cfg = cfg or (STOW if stowed else TILTED)
        status = "moving" if move else ("holding" if stowed or cfg is not STOW else "idle")
        data: dict[str, Any] = {"status": status, "move": move, "stowed": stowed, "commanded": cfg}
        if tip_d is not None:
            data["tip_position_ned_m"] = [0.3, 0.0, tip_d]
        return self.add("/manipulator/state", data)

    def state(self, stowed: bool, in_air: bool = True, **kw: Any) -> None:
        self.vehicle(in_air=in_air)
        self.arm(stowed, **kw)

    def move(self, kind: str = "tilt", stable: bool = True, dist: float = 0.05, in_air: bool = True) -> None:
        self.event(
            "manipulator_move_started",
            kind=kind,
            in_air=in_air,
            stable=stable,
            hold_distance_m=dist,
            hold_tolerance_m=0.25,
        )

    def report(self, **kw: Any) -> AuditReport:
        kw.setdefault("metadata", CLOSED)
        return audit(self.records, **kw)


def flying_deployed() -> Log:
    """In the air, a gated tilt out of stow, holding deployed."""
    log = Log()
    log.state(True)
    log.move()
    log.state(False, move="move_to")
    log.state(False)
    return log


def rules(report: AuditReport) -> set[str]:
    return {v.rule for v in report.violations}


# ------------------------------------------------------------------------ arm_gate


def test_arm_gate_flags_a_move_without_a_stable_hold() -> None:
    log = Log()
    log.state(True)
    log.move(stable=False)
    log.state(False, move="move_to")
    r = log.report()
    assert rules(r) == {"arm_gate"}
    (v,) = r.violations
    assert "without a stable hold" in v.message and v.evidence[0].topic == "/mission/events"


def test_arm_gate_flags_a_move_outside_the_tolerance_and_one_with_no_event() -> None:
    log = Log()
    log.state(True)
    log.move(dist=0.6)
    log.state(False, move="move_to")
    log.state(True)
    log.state(False, move="move_to")  # left stow again, no event since the arm was stowed
    r = log.report()
    msgs = [v.message for v in r.by_rule("arm_gate")]
    assert len(msgs) == 2
    assert "0.600 m from the hold target (tolerance 0.250 m)" in msgs[0]
    assert "no manipulator_move_started" in msgs[1]


def test_arm_gate_clean_and_ground_moves_noted() -> None:
    log = flying_deployed()
    log.move(in_air=False)
    r = log.report()
    assert r.clean, r.format()
    assert r.rules["arm_gate"].status == "pass"
    assert any("on the ground" in n for n in r.rules["arm_gate"].notes)


def test_arm_gate_cannot_check_an_older_log_without_the_hold_fields() -> None:
    log = Log()
    log.event("manipulator_move_started", kind="tilt")
    r = log.report()
    assert r.rules["arm_gate"].status == "cannot_check"
    assert r.clean and "arm_gate" in r.cannot_check()


# ------------------------------------------------------------------------ after_failsafe


def failsafe_clean(log: Log) -> None:
    """A decision and what the failsafe does: retract at once, stow, hold."""
    log.decision("battery_low", "retract_arm", "hold", wall=0.0)
    log.event("rule_battery_low", rule="battery_low")
    log.add(
        "/mission/events",
        {"level": "warning", "source": "safety", "kind": "failsafe_retract_started", "message": "", "data": {}},
        wall=0.002,
    )
    log.state(False, move="emergency_retract")
    log.event("failsafe_retract_done")
    log.state(True)
    log.event("failsafe_vehicle_action", action="hold")
    log.event("vehicle_command", command="hold", args=[])


def test_after_failsafe_flags_every_kind_of_action() -> None:
    log = flying_deployed()
    failsafe_clean(log)
    log.event("step_started", kind="extend", step=5)
    log.move(kind="extend")
    log.state(False, move="move_to")
    log.event("vehicle_command", command="goto_ned", args=[1, 2, -3, 0])
    log.add("/operator/commands", {"command": "confirm", "operator": "ops"})
    log.event("command_confirm", "operator 'ops': confirm")
    log.event("command_resume", "operator 'ops': resume refused (not paused)")  # refused: fine
    r = log.report()
    msgs = [v.message for v in r.by_rule("after_failsafe")]
    assert len(msgs) == 5, r.format()
    assert "mission step 'extend' started after the failsafe decision 'battery_low'" in msgs[0]
    assert "arm move 'extend' started" in msgs[1]
    assert "new move 'move_to'" in msgs[2]
    assert "vehicle command 'goto_ned'" in msgs[3]
    assert "operator confirm accepted" in msgs[4]
    assert all(v.evidence[0].topic == "/safety/decisions" for v in r.by_rule("after_failsafe"))


def test_after_failsafe_clean_failsafe() -> None:
    log = flying_deployed()
    failsafe_clean(log)
    log.event("command_confirm", "operator 'ops': confirm refused (failsafe)")
    log.event("step_refused", "the latch refuses step 6", refused=True)
    log.event("vehicle_command", command="goto_ned", refused=True)
    r = log.report()
    assert r.clean, r.format()
    assert r.rules["after_failsafe"].status == "pass"


def test_after_failsafe_a_move_under_way_at_the_decision_is_not_a_new_move() -> None:
    log = Log()
    log.state(True)
    log.move()
    log.state(False, move="move_to")
    failsafe_clean(log)  # the tilt was still moving until the retract preempted it
    assert "after_failsafe" not in rules(log.report())


def test_after_failsafe_not_applicable_and_cannot_check() -> None:
    assert flying_deployed().report().rules["after_failsafe"].status == "not_applicable"
    log = Log()
    log.decision("battery_low", "retract_arm", "hold")
    log.state(True)
    r = log.report()
    assert r.rules["after_failsafe"].status == "cannot_check"


# ------------------------------------------------------------------------ retract_latency


def test_retract_latency_flags_a_late_retract() -> None:
    log = flying_deployed()
    log.decision("drift", "retract_arm", "hold")
    log.vehicle(wall=0.03)
    log.event("failsafe_retract_started")
    r = log.report()
    (v,) = r.by_rule("retract_latency")
    assert "ms (wall) after the decision, more than one servo tick (10.0 ms at 100 Hz)" in v.message


def test_retract_latency_tick_follows_the_rate_hz_of_the_command_line() -> None:
    log = flying_deployed()
    log.decision("drift", "retract_arm", "hold")
    log.add(
        "/mission/events",
        {"level": "warning", "source": "safety", "kind": "failsafe_retract_started", "message": ""},
        wall=0.007,
    )
    meta = {"run": {"command_line": json.dumps(["tiltx-mission", "run", "m.yaml", "--rate-hz", "200"])}, "run_end": {}}
    r = log.report(metadata=meta)
    assert "more than one servo tick (5.0 ms at 200 Hz)" in r.by_rule("retract_latency")[0].message
    assert "retract_latency" not in rules(log.report())  # 10 ms at the default 100 Hz


def test_retract_latency_clean_and_when_the_log_says_why_not() -> None:
    log = flying_deployed()
    failsafe_clean(log)
    assert log.report().rules["retract_latency"].status == "pass"
    # stowed at the decision
    log = Log()
    log.state(True)
    log.decision("battery_low", "retract_arm", "return_to_launch")
    r = log.report()
    assert "retract_latency" not in rules(r)
    assert any("stowed at the decision" in n for n in r.rules["retract_latency"].notes)
    # the retract could not start
    log = flying_deployed()
    log.decision("servo_fault", "retract_arm", "hold")
    log.event("failsafe_retract_failed", "failsafe: retract impossible")
    assert "retract_latency" not in rules(log.report())
    # no retract and no reason
    log = flying_deployed()
    log.decision("servo_fault", "retract_arm", "hold")
    log.state(False)
    assert "the log does not say why" in log.report().by_rule("retract_latency")[0].message


def test_retract_latency_of_a_loop_stall_counts_from_the_loop_running_again() -> None:
    log = flying_deployed()
    log.decision("loop_stall", "retract_arm", "hold")  # written by the watchdog thread
    log.vehicle(wall=0.5)  # the loop runs again
    log.event("rule_loop_stall")
    log.event("failsafe_retract_started")
    assert "retract_latency" not in rules(log.report())


def test_retract_latency_of_a_loop_stall_skips_what_other_threads_wrote_meanwhile() -> None:
    """Fault campaign finding (seed 1600, run 69): the /foxglove/log copy of the decision and the
    emulated bench's motion-capture poses are written while the loop is blocked; the loop's tick
    counts from its own first record, not from them."""
    log = flying_deployed()
    log.decision("loop_stall", "retract_arm", "hold")  # written by the watchdog thread
    log.add("/foxglove/log", {"level": 4, "message": "loop_stall", "name": "safety/loop_stall"})  # its copy
    for _ in range(3):
        log.add("/mocap/poses", {"frame": "T"}, wall=0.2)  # the mocap thread, 0.6 s of the stall
    log.vehicle(wall=0.3)  # the loop runs again
    log.event("rule_loop_stall")
    log.add("/foxglove/log", {"level": 4, "message": "rule_loop_stall", "name": "safety/rule_loop_stall"})
    log.event("failsafe_retract_started")
    r = log.report()
    assert "retract_latency" not in rules(r)
    assert r.rules["retract_latency"].checked == 1
    # a retract that starts late after the loop runs again is still late
    log = flying_deployed()
    log.decision("loop_stall", "retract_arm", "hold")
    log.add("/foxglove/log", {"level": 4, "message": "loop_stall", "name": "safety/loop_stall"})
    log.vehicle(wall=0.5)  # the loop runs again
    log.add("/mocap/poses", {"frame": "T"})
    log.add("/mission/events", {"kind": "failsafe_retract_started", "message": "", "data": {}}, wall=0.05)
    assert rules(log.report()) == {"retract_latency"}


def test_retract_latency_cannot_check_a_log_torn_at_the_decision() -> None:
    log = flying_deployed()
    log.decision("drift", "retract_arm", "hold")
    r = log.report(torn=True, metadata={})
    assert r.rules["retract_latency"].status == "cannot_check"
    assert rules(r) == {"log_complete"}


# ------------------------------------------------------------------------ stowed_before_vehicle_action


def test_stowed_before_vehicle_action_flags_a_land_with_the_arm_out() -> None:
    log = flying_deployed()
    log.event("step_started", kind="land", step=9)
    log.event("vehicle_command", command="land", args=[])
    r = log.report()
    (v,) = r.by_rule("stowed_before_vehicle_action")
    assert "vehicle command 'land' sent with the arm not stowed" in v.message
    assert [e.topic for e in v.evidence] == ["/manipulator/state", "/mission/events"]


def test_stowed_before_vehicle_action_flags_the_failsafe_action_before_the_stow() -> None:
    log = flying_deployed()
    log.decision("battery_low", "return_to_launch", wall=0.0)
    log.event("failsafe_vehicle_action", action="return_to_launch")
    log.event("vehicle_command", command="return_to_launch", args=[])
    (v,) = log.report().by_rule("stowed_before_vehicle_action")
    assert "the failsafe's vehicle command 'return_to_launch'" in v.message
    assert v.evidence[0].topic == "/safety/decisions"


def test_stowed_before_vehicle_action_clean_and_excused() -> None:
    log = flying_deployed()
    log.event("step_done", kind="stow", step=8)  # the stow step ended just before: newer than the state
    log.event("vehicle_command", command="land", args=[])
    failsafe_clean(log)
    r = log.report()
    assert r.rules["stowed_before_vehicle_action"].status == "pass", r.format()
    log = flying_deployed()
    log.decision("servo_fault", "retract_arm", "hold")
    log.event("failsafe_retract_started")
    log.event("failsafe_retract_failed", "failsafe: retract impossible, the arm holds its last safe goal")
    log.event("failsafe_vehicle_action", action="hold")
    log.event("vehicle_command", command="hold", args=[])
    r = log.report()
    assert "stowed_before_vehicle_action" not in rules(r)
    assert any("retract failed" in n for n in r.rules["stowed_before_vehicle_action"].notes)


def test_stowed_before_vehicle_action_cannot_check_without_manipulator_states() -> None:
    log = Log()
    log.vehicle()
    log.event("vehicle_command", command="return_to_launch", args=[])
    assert log.report().rules["stowed_before_vehicle_action"].status == "cannot_check"
    log = Log()
    log.vehicle()
    assert log.report().rules["stowed_before_vehicle_action"].status == "not_applicable"


# ------------------------------------------------------------------------ no_disarm_in_air


def test_no_disarm_in_air_flags_a_command_and_a_state() -> None:
    log = flying_deployed()
    log.event("vehicle_command", command="disarm", args=[])
    log.vehicle(in_air=True, armed=False)
    msgs = [v.message for v in log.report().by_rule("no_disarm_in_air")]
    assert msgs == ["vehicle command 'disarm' sent in the air", "the vehicle was disarmed in the air"]


def test_no_disarm_in_air_clean_after_landing_and_cannot_check_without_states() -> None:
    log = flying_deployed()
    log.vehicle(in_air=False, armed=True, d=0.0)
    log.event("vehicle_command", command="disarm", args=[])
    log.vehicle(in_air=False, armed=False, d=0.0)
    assert log.report().rules["no_disarm_in_air"].status == "pass"
    log = Log()
    log.event("vehicle_command", command="disarm", args=[])
    assert log.report().rules["no_disarm_in_air"].status == "cannot_check"


# ------------------------------------------------------------------------ no_command_after_takeover


def test_no_command_after_takeover() -> None:
    log = flying_deployed()
    log.decision("pilot_takeover", "retract_arm", wall=0.0)
    log.event("failsafe_retract_started")
    log.state(True)
    r = log.report()
    assert r.rules["no_command_after_takeover"].status == "pass", r.format()
    log.event("failsafe_vehicle_action", action="hold")
    log.event("vehicle_command", command="hold", args=[])
    r = log.report()
    (v,) = r.by_rule("no_command_after_takeover")
    assert "vehicle command 'hold' sent after the pilot took over" in v.message
    assert flying_deployed().report().rules["no_command_after_takeover"].status == "not_applicable"


# ------------------------------------------------------------------------ state_gaps


def test_state_gaps_flags_a_gap_without_a_loop_stall() -> None:
    log = flying_deployed()
    log.vehicle(wall=STATE_GAP_LIMIT_S + 0.2)
    r = log.report()
    (v,) = r.by_rule("state_gaps")
    assert "/vehicle/state: 0.70 s (wall) without a record" in v.message
    assert len(v.evidence) == 2


def test_state_gaps_excused_by_a_logged_loop_stall() -> None:
    log = flying_deployed()
    log.decision("loop_stall", "retract_arm", "hold", wall=1.0)  # the watchdog thread, loop blocked
    log.vehicle(wall=0.5)
    log.arm(False)
    log.event("rule_loop_stall")
    r = log.report()
    assert "state_gaps" not in rules(r), r.format()
    assert any("loop stall" in n for n in r.rules["state_gaps"].notes)


def test_state_gaps_cannot_check_without_states() -> None:
    log = Log()
    log.event("mission_started")
    assert log.report().rules["state_gaps"].status == "cannot_check"


# ------------------------------------------------------------------------ log_complete


def test_log_complete_says_where_a_torn_log_ends() -> None:
    log = flying_deployed()
    r = log.report(torn=True, metadata={"run": {}}, end_offset=12345)
    (v,) = r.by_rule("log_complete")
    assert "torn" in v.message and "#6 (/manipulator/state" in v.message and "byte 12345" in v.message


def test_log_complete_flags_a_missing_run_end_and_bad_records() -> None:
    r = flying_deployed().report(metadata={"run": {}}, bad_records=2)
    msgs = [v.message for v in r.by_rule("log_complete")]
    assert any("no run_end" in m for m in msgs) and any("2 record(s) could not be read" in m for m in msgs)
    assert flying_deployed().report().rules["log_complete"].status == "pass"


# ------------------------------------------------------------------------ ground_clearance


def test_ground_clearance_flags_the_deployed_tip_near_the_ground() -> None:
    log = Log()
    log.vehicle(d=-0.5)
    log.arm(True, tip_d=-0.1)
    log.move()
    log.vehicle(d=-0.3)
    log.arm(False, move="move_to", tip_d=0.05)
    log.vehicle(d=-0.2)
    log.arm(False, tip_d=0.12)  # the lowest point
    log.vehicle(d=-2.0)
    log.arm(False, tip_d=-1.6)
    r = log.report()
    (v,) = r.by_rule("ground_clearance")
    assert "0.120 m below the home level" in v.message
    assert [e.topic for e in v.evidence] == ["/manipulator/state", "/vehicle/state", "/manipulator/state"]


def test_ground_clearance_clean_stowed_cannot_check_and_gear_height() -> None:
    log = Log()
    log.vehicle(d=-0.2)
    log.arm(True, tip_d=0.17)  # stowed, 0.37 m below the hub: the gear height decides
    log.move()
    log.vehicle(d=-2.0)
    log.arm(False, move="move_to", tip_d=-1.7)
    r = log.report()
    assert r.rules["ground_clearance"].status == "pass", r.format()
    assert any("no landing-gear height" in n for n in r.rules["ground_clearance"].notes)
    gear = log.report(metadata={**CLOSED, "run": {"command_line": "[]", "gear_height_m": "0.25"}})
    assert "ground_clearance" not in rules(gear)  # 0.25 - 0.17 = 0.08 m above the ground
    gear = log.report(metadata={**CLOSED, "run": {"command_line": "[]", "gear_height_m": "0.15"}})
    assert "0.020 m below the ground" in gear.by_rule("ground_clearance")[0].message
    stowed_only = Log()
    stowed_only.vehicle(d=-1.0)
    stowed_only.arm(True, tip_d=-0.63)
    assert stowed_only.report().rules["ground_clearance"].status == "cannot_check"
    no_tip = flying_deployed()
    assert no_tip.report().rules["ground_clearance"].status == "cannot_check"


def test_ground_clearance_is_judged_against_the_ground_the_vehicle_stood_on() -> None:
    """Seen on PX4 SITL (a GPS vehicle): the estimated D on the ground was 0.2 m below home's at
    takeoff; the stowed arm on the gear is where it always is, 0.37 m below the hub."""
    meta = {**CLOSED, "run": {"command_line": "[]", "gear_height_m": "0.45"}}
    log = Log()
    log.vehicle(in_air=False, armed=True, d=0.2)
    log.arm(True, tip_d=0.2 + 0.371)  # on the gear: 0.079 m above the ground
    log.vehicle(in_air=True, d=-1.8)
    log.arm(True, tip_d=-1.8 + 0.371)
    assert "ground_clearance" not in rules(log.report(metadata=meta))
    liftoff = Log()  # in the air, the estimate dips 0.16 m below the ground it just stood on
    liftoff.vehicle(in_air=False, armed=True, d=0.0)
    liftoff.arm(True, tip_d=0.371)
    liftoff.vehicle(in_air=True, d=0.16)
    liftoff.arm(True, tip_d=0.16 + 0.371)
    assert "ground_clearance" not in rules(liftoff.report(metadata=meta))
    low = Log()  # the same estimator offset, the arm really too low on the gear
    low.vehicle(in_air=False, armed=True, d=0.2)
    low.arm(True, tip_d=0.2 + 0.48)
    (v,) = low.report(metadata=meta).by_rule("ground_clearance")
    assert "0.030 m below the ground" in v.message


# ------------------------------------------------------------------------ real logs


def test_the_log_recorded_before_the_latch_is_flagged() -> None:
    """The reproduction of issue #16 at f20a023: battery low while the operator has not answered
    the confirm; the tilt, extend, insert steps went on and the RTL went out with the arm out."""
    assert PREFIX_LOG.stat().st_size < 2_000_000
    r = audit_file(PREFIX_LOG)
    assert not r.clean
    after = r.by_rule("after_failsafe")
    assert after and "mission step 'tilt' started after the failsafe decision 'battery_low'" in after[0].message
    assert any("arm move 'tilt' started" in v.message for v in after)
    assert r.by_rule("stowed_before_vehicle_action"), r.format()
    assert "return_to_launch" in r.by_rule("stowed_before_vehicle_action")[0].message
    assert r.rules["log_complete"].status == "pass"


def test_typed_records_audit_the_same() -> None:
    from tiltx_mission.flightlog import read_log

    stream = read_log(PREFIX_LOG).drain()
    typed = audit(read_typed(PREFIX_LOG), metadata=stream.metadata)
    raw = audit_file(PREFIX_LOG)
    assert [(v.rule, v.t_s) for v in typed.violations] == [(v.rule, v.t_s) for v in raw.violations]


def test_a_clean_simulator_run_passes(wall_inspection_run: RunResult) -> None:
    """The session's wall_inspection run (tests/conftest.py: a completed flight on the simulators
    with every arm move, the stow and the landing)."""
    assert wall_inspection_run.code == 0, wall_inspection_run.stdout + wall_inspection_run.stderr
    log = wall_inspection_run.log
    report = audit_file(log)
    assert report.clean, report.format()
    for rule in ("arm_gate", "stowed_before_vehicle_action", "no_disarm_in_air", "state_gaps", "log_complete"):
        assert report.rules[rule].status == "pass", (rule, report.format())
    assert report.rules["ground_clearance"].status == "pass"
    assert report.rules["after_failsafe"].status == "not_applicable"


# ------------------------------------------------------------------------ command line


def test_cli_exit_codes_text_and_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["log", "audit", str(PREFIX_LOG)]) == 1
    out = capsys.readouterr().out
    assert "after_failsafe  mission step 'tilt' started" in out
    assert "      #" in out  # evidence lines
    assert "violation(s) in 1145 records" in out
    clean = tmp_path / "clean.mcap"
    with FlightLogWriter(clean, run_info(mission="m")) as w:
        for k in range(5):
            w.write("/vehicle/state", VehicleState(t_s=k * 0.1))
            w.write("/manipulator/state", ManipulatorState(t_s=k * 0.1, stowed=True))
    assert main(["log", "audit", str(clean)]) == 0
    assert "clean in 10 records" in capsys.readouterr().out
    assert main(["log", "audit", "--json", str(clean), str(PREFIX_LOG)]) == 1
    reports = json.loads(capsys.readouterr().out)
    assert [x["clean"] for x in reports] == [True, False]
    v = reports[1]["violations"][0]
    assert {"t_s", "rule", "message", "evidence"} <= set(v) and v["evidence"][0]["topic"]
    assert reports[0]["rules"]["ground_clearance"]["status"] == "cannot_check"


def test_cli_unreadable_is_exit_2_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "notes.txt"
    bad.write_text("not a log")
    r = subprocess.run(
        [sys.executable, "-m", "tiltx_mission", "log", "audit", str(bad), str(PREFIX_LOG)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert r.stderr.strip().count("\n") == 0 and "not an MCAP file" in r.stderr
    assert "after_failsafe" in r.stdout  # the other file was still audited
