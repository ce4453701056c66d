"""The audit's parts on their own (issue #23): the one analysis pass (``AuditContext``), each rule
judged alone through its ``check(ctx)`` (tests/flightlog/test_audit.py judges the same rules
through ``audit()`` on the whole log), the rules' uniform interface, and a new rule plugged in
as one object — the pattern for the next invariant."""

from __future__ import annotations

import dataclasses
import json
from typing import Any

import pytest

from tiltx_mission.flightlog import LogRecord
from tiltx_mission.flightlog.audit import RULES, audit
from tiltx_mission.flightlog.audit_context import DEFAULT_RATE_HZ, AuditContext, Rule
from tiltx_mission.flightlog.audit_failsafe import (
    AfterFailsafe,
    BackOutFirst,
    NoCommandAfterTakeover,
    RetractLatency,
    StowedBeforeVehicleAction,
)
from tiltx_mission.flightlog.audit_flight import GROUND_CLEARANCE_MIN_M, ArmGate, GroundClearance, NoDisarmInAir
from tiltx_mission.flightlog.audit_log import STATE_GAP_LIMIT_S, LogComplete, StateGaps
from tiltx_mission.flightlog.audit_positioning import PositioningLost
from tiltx_mission.flightlog.audit_records import _as_rec
from tiltx_mission.flightlog.audit_results import RuleResult

pytestmark = pytest.mark.compute

CLOSED = {"run": {"command_line": "[]"}, "run_end": {"outcome": "completed"}}
STOW = {"tilt_rad": 0.0, "extension_m": 0.0, "kappa_per_m": 0.0, "phi_rad": 0.0}
TILTED = {"tilt_rad": 1.2, "extension_m": 0.03, "kappa_per_m": 0.0, "phi_rad": 0.0}


class Log:
    """Records in file order, each 10 ms of mission time and ``wall`` s (1 ms unless told) of wall
    time after the one before."""

    def __init__(self) -> None:
        self.records: list[LogRecord] = []
        self.t, self.wall = 0.0, 1_000.0

    def add(self, topic: str, data: dict[str, Any], wall: float = 0.001) -> None:
        self.t += 0.01
        self.wall += wall
        self.records.append(LogRecord(topic, int(self.wall * 1e9), self.t, {"t_s": self.t, **data}))

    def event(self, kind: str, /, wall: float = 0.001, **data: Any) -> None:
        self.add("/mission/events", {"kind": kind, "message": kind, "data": data}, wall)

    def decision(self, rule: str, *actions: str) -> None:
        self.add("/safety/decisions", {"rule": rule, "reason": "test", "actions": list(actions)})

    def vehicle(
        self, in_air: bool = True, armed: bool = True, d: float = -2.0, wall: float = 0.001, hb_age: float | None = None
    ) -> None:
        data = {"armed": armed, "in_air": in_air, "position_ned_m": [0.0, 0.0, d], "heartbeat_age_s": hb_age}
        self.add("/vehicle/state", data, wall)

    def arm(self, stowed: bool, move: str | None = None, tip_d: float | None = None) -> None:
        data: dict[str, Any] = {"move": move, "stowed": stowed, "commanded": STOW if stowed else TILTED}
        if tip_d is not None:
            data["tip_position_ned_m"] = [0.3, 0.0, tip_d]
        self.add("/manipulator/state", data)

    def deployed(self) -> Log:
        """In the air, a gated tilt out of stow."""
        self.vehicle()
        self.arm(True)
        self.event("manipulator_move_started", kind="tilt", in_air=True, stable=True, hold_distance_m=0.05,
                   hold_tolerance_m=0.25)  # fmt: skip
        self.vehicle()
        self.arm(False, move="move_to")
        return self

    def ctx(self, metadata: dict[str, Any] | None = None, **kw: Any) -> AuditContext:
        recs = [_as_rec(i, r) for i, r in enumerate(self.records)]
        return AuditContext.of(recs, CLOSED if metadata is None else metadata, **kw)


# ---- the context: one analysis pass, frozen ----------------------------------------------------


def test_the_context_sorts_the_records_once_and_is_frozen() -> None:
    log = Log().deployed()
    log.event("rule_drift")  # an older log's decision, as an event
    meta = {"run": {"command_line": json.dumps(["tiltx-mission", "run", "m.yaml", "--rate-hz=50"])}}
    ctx = log.ctx(meta, torn=True, end_offset=99, bad_records=1)
    assert [r.topic for r in ctx.vstates] == ["/vehicle/state"] * 2
    assert [r.data["move"] for r in ctx.mstates] == [None, "move_to"]
    assert [r.kind for r in ctx.events] == ["manipulator_move_started", "rule_drift"]
    assert [r.kind for r in ctx.decisions] == ["rule_drift"]  # no /safety/decisions: the rule_* events
    assert ctx.rate_hz == 50.0 and ctx.argv[-1] == "--rate-hz=50"
    assert ctx.stow_cfg == {"tilt_rad": 0.0, "extension_m": 0.0, "kappa_per_m": 0.0}
    assert (ctx.torn, ctx.end_offset, ctx.bad_records) == (True, 99, 1)
    assert [ctx.out_of_stow(r) for r in ctx.mstates] == [False, True]
    with pytest.raises(dataclasses.FrozenInstanceError):
        ctx.rate_hz = 10.0  # type: ignore[misc]
    assert Log().ctx({}).rate_hz == DEFAULT_RATE_HZ and Log().ctx({}).stow_cfg is None


def test_every_rule_sees_the_same_context_and_owns_its_result() -> None:
    seen: list[AuditContext] = []

    class Spy:
        summary = "records what it is given"

        def __init__(self, name: str) -> None:
            self.name = name

        def check(self, ctx: AuditContext) -> RuleResult:
            seen.append(ctx)
            return RuleResult(self.name, "pass")

    audit(Log().deployed().records, metadata=CLOSED, rules=(Spy("a"), Spy("b")))
    assert len(seen) == 2 and seen[0] is seen[1]


def test_the_rules_have_one_interface_and_distinct_names() -> None:
    names = [r.name for r in RULES]
    assert (
        len(set(names)) == len(names) == 12
    )  # with positioning_lost (#24), piloted_no_vehicle_command (#25), back_out_first
    ctx = Log().ctx()
    for rule in RULES:
        assert rule.summary and rule.summary == rule.summary.strip()
        res = rule.check(ctx)
        assert isinstance(res, RuleResult) and res.rule == rule.name
        assert res.status in ("pass", "not_applicable", "cannot_check") and not res.violations, (rule.name, res)
        assert rule.check(ctx) is not res  # a fresh result each time: nothing kept between logs
    report = audit(Log().records, metadata=CLOSED)
    assert list(report.rules) == names  # reported in the order of RULES
    with pytest.raises(ValueError, match="same name: \\['arm_gate'\\]"):
        audit([], rules=(ArmGate(), ArmGate()))


# ---- each rule alone ----------------------------------------------------------------------------


def test_arm_gate_alone() -> None:
    log = Log()
    log.vehicle()
    log.arm(True)
    log.vehicle()
    log.arm(False, move="move_to")  # left stow in the air with no gated move before it
    res = ArmGate().check(log.ctx())
    assert res.status == "violated" and res.checked == 1
    (v,) = res.violations
    assert v.rule == "arm_gate" and "no manipulator_move_started" in v.message
    assert [e.topic for e in v.evidence] == ["/vehicle/state", "/manipulator/state"]
    assert ArmGate().check(Log().deployed().ctx()).status == "pass"


def test_after_failsafe_alone() -> None:
    log = Log().deployed()
    log.decision("battery_low", "retract_arm", "hold")
    log.event("step_started", kind="extend")
    res = AfterFailsafe().check(log.ctx())
    (v,) = res.violations
    assert "mission step 'extend' started after the failsafe decision 'battery_low'" in v.message
    assert AfterFailsafe().check(Log().deployed().ctx()).status == "not_applicable"


def test_retract_latency_alone_at_the_runs_rate() -> None:
    log = Log().deployed()
    log.decision("drift", "retract_arm", "hold")
    log.event("failsafe_retract_started", wall=0.008)
    assert RetractLatency().check(log.ctx()).status == "pass"  # 8 ms: within 10 ms at 100 Hz
    meta = {"run": {"command_line": json.dumps(["run", "--rate-hz", "200"])}, "run_end": {}}
    (v,) = RetractLatency().check(log.ctx(meta)).violations
    assert "more than one servo tick (5.0 ms at 200 Hz)" in v.message


def test_stowed_before_vehicle_action_alone() -> None:
    log = Log().deployed()
    log.event("vehicle_command", command="land")
    res = StowedBeforeVehicleAction().check(log.ctx())
    assert res.checked == 1 and "vehicle command 'land' sent with the arm not stowed" in res.violations[0].message
    log.arm(True)
    log.event("vehicle_command", command="land")
    assert len(StowedBeforeVehicleAction().check(log.ctx()).violations) == 1  # the second land: stowed


def test_no_disarm_in_air_alone() -> None:
    log = Log().deployed()
    log.event("vehicle_command", command="kill")
    (v,) = NoDisarmInAir().check(log.ctx()).violations
    assert v.message == "vehicle command 'kill' sent in the air"
    assert NoDisarmInAir().check(Log().ctx()).status == "cannot_check"


@pytest.mark.parametrize("later_in_air", [False, True])
def test_no_disarm_in_air_waits_for_the_streams_after_a_link_loss(later_in_air: bool) -> None:
    """After a link loss MAVSDK's first heartbeat (disarmed) can come before the landed state of
    the landing during the loss (a CI log: the heartbeat fresh, in_air still True, ON_GROUND 10 ms
    later): a disarm then is judged at the first state 1.5 s after the link came back."""
    log = Log()
    log.vehicle(in_air=True, armed=True, hb_age=0.1)
    log.vehicle(in_air=True, armed=True, hb_age=6.0)  # the link is down
    log.vehicle(in_air=True, armed=False, d=0.0, hb_age=0.0)  # back: the heartbeat first
    for _ in range(200):  # 2 s of states (10 ms apart)
        log.vehicle(in_air=later_in_air, armed=False, d=0.0, hb_age=0.1)
    res = NoDisarmInAir().check(log.ctx())
    if later_in_air:
        (v,) = res.violations
        assert v.message == "the vehicle was disarmed in the air (after the link came back)"
    else:
        assert res.status == "pass" and not res.violations
        assert any("was on the ground" in n for n in res.notes), res.notes
    # on a link that has been up, the same change is a disarm in the air at once
    log = Log()
    for _ in range(3):
        log.vehicle(in_air=True, armed=True, hb_age=0.1)
    log.vehicle(in_air=True, armed=False, hb_age=0.2)
    (v,) = NoDisarmInAir().check(log.ctx()).violations
    assert v.message == "the vehicle was disarmed in the air"
    # and one seen as the link came back, with nothing after it saying it landed
    log = Log()
    log.vehicle(in_air=True, armed=True, hb_age=4.0)
    log.vehicle(in_air=True, armed=False, hb_age=0.0)
    (v,) = NoDisarmInAir().check(log.ctx()).violations
    assert "no later state says it landed" in v.message


def test_no_command_after_takeover_alone() -> None:
    log = Log().deployed()
    log.event("vehicle_command", command="hold")  # before the takeover: fine
    log.decision("pilot_takeover", "retract_arm")
    log.event("vehicle_command", command="land", refused=True)  # did not happen
    res = NoCommandAfterTakeover().check(log.ctx())
    assert res.status == "pass" and res.checked == 1
    log.event("vehicle_command", command="land")
    (v,) = NoCommandAfterTakeover().check(log.ctx()).violations
    assert "vehicle command 'land' sent after the pilot took over" in v.message


def test_positioning_lost_alone_retract_before_any_vehicle_action() -> None:
    assert PositioningLost().check(Log().deployed().ctx()).status == "not_applicable"
    log = Log().deployed()
    log.decision("positioning_lost", "retract_arm", "land")
    log.event("failsafe_retract_started")
    log.event("vehicle_command", command="land", refused=True)  # refused: it did not happen
    log.event("failsafe_retract_done")
    log.arm(True)
    log.event("vehicle_command", command="land")
    res = PositioningLost().check(log.ctx())
    assert res.status == "pass" and res.checked == 1
    early = Log().deployed()
    early.decision("positioning_lost", "retract_arm", "land")
    early.event("failsafe_retract_started")
    early.event("vehicle_command", command="land")  # before the retract ended
    (v,) = PositioningLost().check(early.ctx()).violations
    assert "vehicle command 'land' sent after positioning was lost, before the arm retracted" in v.message


def test_positioning_lost_alone_px4s_failsafe_is_not_a_pilot() -> None:
    log = Log().deployed()
    log.event("mode_changed_by_vehicle", reason="failsafe", to="DESCEND")
    log.decision("px4_failsafe", "retract_arm")
    res = PositioningLost().check(log.ctx())
    assert res.status == "pass"
    log.decision("pilot_takeover")  # PX4's mode judged a pilot's
    (v,) = PositioningLost().check(log.ctx()).violations
    assert v.message == "PX4's own failsafe mode change was judged a pilot takeover"
    pilot = Log().deployed()
    pilot.event("mode_changed_by_vehicle", reason="failsafe")
    pilot.event("mode_changed_externally")  # then a pilot did switch: a takeover is right
    pilot.decision("pilot_takeover")
    assert PositioningLost().check(pilot.ctx()).status == "pass"
    pilot.event("vehicle_command", command="hold")
    (v,) = PositioningLost().check(pilot.ctx()).violations
    assert "sent after PX4's failsafe took the vehicle" in v.message


def test_state_gaps_alone_and_its_limit() -> None:
    log = Log().deployed()
    log.vehicle(wall=0.3)
    assert StateGaps().check(log.ctx()).status == "pass"  # within STATE_GAP_LIMIT_S
    assert StateGaps().limit_s == STATE_GAP_LIMIT_S
    (v,) = StateGaps(limit_s=0.2).check(log.ctx()).violations
    assert "/vehicle/state: 0.30 s (wall) without a record, limit 0.2 s" in v.message


def test_log_complete_alone() -> None:
    log = Log().deployed()
    assert LogComplete().check(log.ctx()).status == "pass"
    res = LogComplete().check(log.ctx({"run": {}}, bad_records=3))
    assert [v.message.split(";")[0] for v in res.violations] == [
        "the log has no run_end record",
        "3 record(s) could not be read (bad JSON or unknown channel)",
    ]
    assert res.notes == ["no mission_ended event"]


def test_ground_clearance_alone_and_its_limit() -> None:
    log = Log()
    log.vehicle(d=-0.5)
    log.arm(False, tip_d=-0.08)  # deployed, the tip 8 cm above the home level
    assert GroundClearance().check(log.ctx()).status == "pass"
    assert GroundClearance().min_m == GROUND_CLEARANCE_MIN_M
    (v,) = GroundClearance(min_m=0.1).check(log.ctx()).violations
    assert "came down to 0.080 m above the home level (D = 0) (limit: 0.1 m above)" in v.message


def _cfg(tilt: float, ext: float, kappa: float = 2.0) -> dict[str, float]:
    return {"tilt_rad": tilt, "extension_m": ext, "kappa_per_m": kappa, "phi_rad": 0.0}


def _inserted(log: Log) -> Log:
    """Tilted to 90°, then an insertion from 10 mm to 30 mm of extension that a fault ended."""
    log.add("/manipulator/state", {"move": None, "stowed": False, "commanded": _cfg(1.5708, 0.010)})
    for ext in (0.012, 0.020, 0.030):
        log.add("/manipulator/state", {"move": "insert", "stowed": False, "commanded": _cfg(1.5708, ext)})
    log.add("/manipulator/state", {"move": None, "stowed": False, "commanded": _cfg(1.5708, 0.030)})
    return log


@pytest.mark.parametrize("move", ["emergency_retract", "stow", "retract"])
def test_back_out_first_alone(move: str) -> None:
    assert BackOutFirst().check(Log().ctx()).status == "not_applicable"
    # backed out along the line to the entry, then tilted: pass
    log = _inserted(Log())
    for ext, tilt in ((0.025, 1.5708), (0.0105, 1.5708), (0.005, 1.2), (0.0, 0.0)):
        log.add("/manipulator/state", {"move": move, "stowed": False, "commanded": _cfg(tilt, ext)})
    res = BackOutFirst().check(log.ctx())
    assert res.status == "pass" and res.checked == 1
    # tilted with the tip still 15 mm in: violated, once, naming the move and the depth
    log = _inserted(Log())
    for ext, tilt in ((0.025, 1.5658), (0.020, 1.50), (0.010, 1.2), (0.0, 0.0)):
        log.add("/manipulator/state", {"move": move, "stowed": False, "commanded": _cfg(tilt, ext)})
    (v,) = BackOutFirst().check(log.ctx()).violations
    assert f"'{move}' tilted the arm to 85.9°" in v.message and "8.0 mm beyond the insertion's entry" in v.message
    # other moves with the tip inside are not judged
    log = _inserted(Log())
    log.add("/manipulator/state", {"move": "move_to", "stowed": False, "commanded": _cfg(1.2, 0.03)})
    assert BackOutFirst().check(log.ctx()).status == "pass"


# ---- a new invariant: one rule object ------------------------------------------------------------


class NoLandCommand:
    """An example invariant (not one of ours): no ``land`` command at all."""

    name = "no_land_command"
    summary = "no land command is sent"

    def check(self, ctx: AuditContext) -> RuleResult:
        res = RuleResult(self.name, "pass")
        lands = [r for r in ctx.vehicle_commands() if ctx.command(r) == "land"]
        res.checked = len(ctx.vehicle_commands())
        for r in lands:
            res.violate(r.t_s, "a land command was sent", r)
        if not res.checked:
            res.conclude("not_applicable", "no vehicle command")
        return res


def test_a_new_rule_is_one_object_in_the_tuple() -> None:
    rule: Rule = NoLandCommand()  # the interface is structural: no base class
    log = Log().deployed()
    log.arm(True)
    log.event("vehicle_command", command="land")
    report = audit(log.records, metadata=CLOSED, rules=(*RULES, rule))
    assert list(report.rules)[-1] == "no_land_command"
    assert [v.rule for v in report.violations] == ["no_land_command"]
    assert report.violations[0].evidence[0].summary.startswith("vehicle_command")
    assert report.to_dict()["rules"]["no_land_command"] == {
        "rule": "no_land_command",
        "status": "violated",
        "notes": [],
        "checked": 1,
    }
    assert "violated: no_land_command" in report.format()
    assert audit(log.records, metadata=CLOSED).clean  # the shipped rules are unchanged by it
