"""The piloted flight rule of the audit (``piloted_no_vehicle_command``, issue #25) on synthetic
logs: judged alone (``check(ctx)``) and through ``audit()``."""

from __future__ import annotations

from typing import Any

import pytest

from tiltx_mission.flightlog import LogRecord
from tiltx_mission.flightlog.audit import RULES, audit
from tiltx_mission.flightlog.audit_context import AuditContext
from tiltx_mission.flightlog.audit_piloted import PilotedNoVehicleCommand
from tiltx_mission.flightlog.audit_records import _as_rec

pytestmark = pytest.mark.compute

PILOTED = {"run": {"command_line": "[]", "control": "pilot"}, "run_end": {"outcome": "completed"}}
AUTONOMOUS = {"run": {"command_line": "[]", "control": "autonomous"}, "run_end": {"outcome": "completed"}}


class Log:
    def __init__(self) -> None:
        self.records: list[LogRecord] = []
        self.t = 0.0

    def add(self, topic: str, data: dict[str, Any]) -> Log:
        self.t += 0.01
        self.records.append(LogRecord(topic, int((1000 + self.t) * 1e9), self.t, {"t_s": self.t, **data}))
        return self

    def event(self, kind: str, /, **data: Any) -> Log:
        return self.add("/mission/events", {"kind": kind, "message": kind, "data": data})

    def decision(self, rule: str, *actions: str) -> Log:
        return self.add("/safety/decisions", {"rule": rule, "reason": "test", "actions": list(actions)})

    def ctx(self, metadata: dict[str, Any]) -> AuditContext:
        return AuditContext.of([_as_rec(i, r) for i, r in enumerate(self.records)], metadata)


def clean_piloted() -> Log:
    return (
        Log()
        .event("pilot_ready")
        .event("manipulator_move_started", kind="tilt")
        .decision("drift", "retract_arm")
        .event("failsafe_retract_started")
        .event("failsafe_retract_done")
        .event("pilot_land_now")
    )


def test_a_clean_piloted_log_passes() -> None:
    res = PilotedNoVehicleCommand().check(clean_piloted().ctx(PILOTED))
    assert res.status == "pass" and not res.violations
    assert res.checked == 6  # five events and the decision


@pytest.mark.parametrize(
    ("what", "add"),
    [
        ("vehicle command 'hold'", lambda log: log.event("vehicle_command", command="hold")),
        ("a failsafe vehicle action", lambda log: log.event("failsafe_vehicle_action", action="hold")),
        ("asks the vehicle to hold", lambda log: log.decision("servo_fault", "retract_arm", "hold")),
        ("vehicle command 'arm'", lambda log: log.event("vehicle_command", command="arm")),
    ],
)
def test_any_command_in_a_piloted_log_is_a_violation(what: str, add: Any) -> None:
    log = clean_piloted()
    add(log)
    res = PilotedNoVehicleCommand().check(log.ctx(PILOTED))
    assert res.status == "violation" or res.violations
    assert len(res.violations) == 1 and what in res.violations[0].message, res.violations
    # through audit(): the same violation, under the rule's name
    report = audit(log.records, metadata=PILOTED)
    assert [v.rule for v in report.violations if v.rule == "piloted_no_vehicle_command"] == [
        "piloted_no_vehicle_command"
    ]


def test_a_refused_command_did_not_happen() -> None:
    log = clean_piloted().event("vehicle_command", command="land", refused=True)
    assert not PilotedNoVehicleCommand().check(log.ctx(PILOTED)).violations


def test_not_applicable_to_an_autonomous_log() -> None:
    log = clean_piloted().event("vehicle_command", command="takeoff")
    res = PilotedNoVehicleCommand().check(log.ctx(AUTONOMOUS))
    assert res.status == "not_applicable" and not res.violations
    assert PilotedNoVehicleCommand().check(log.ctx({"run": {}})).status == "not_applicable"


def test_the_rule_is_in_the_audit() -> None:
    assert "piloted_no_vehicle_command" in [r.name for r in RULES]
