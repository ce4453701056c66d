"""`run --fault SPEC`: parsing every kind (vehicle, servo, supervisor and the operator's commands)
and WHEN, and what the injector does with the operator's commands (tiltx_mission/supervisor/faults.py)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import pytest
from supervisor_helpers import HERE

from tiltx_mission.errors import UserError
from tiltx_mission.messages import CommandKind, CommandReply, Event, EventLevel, OperatorCommand, StepInfo
from tiltx_mission.mission.plan import Plan, load_mission
from tiltx_mission.servo.emulator.faults import Fault
from tiltx_mission.supervisor.faults import (
    FAULT_OPERATOR,
    OPERATOR_COMMANDS,
    SUPERVISOR_KINDS,
    FaultInjector,
    fault_help,
    parse_one,
)
from tiltx_mission.vehicle.sim.faults import VehicleFault

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute

WALL = HERE.parents[1] / "missions" / "wall_inspection.yaml"


@dataclass
class Host:
    """The injector's view of a run (FaultHost), recording what it was asked to do."""

    plan: Plan
    t_start: float = 0.0
    steps: list[StepInfo] = field(default_factory=list)
    sim_vehicle: Any = None
    emulated_bus: Any = None
    commands: list[OperatorCommand] = field(default_factory=list)
    logged: list[tuple[str, dict[str, Any]]] = field(default_factory=list)

    @property
    def clock(self) -> Any:
        return None

    @property
    def finished(self) -> bool:
        return False

    def event(
        self,
        source: str,
        kind: str,
        message: str,
        *,
        level: EventLevel = EventLevel.info,
        data: dict[str, Any] | None = None,
    ) -> Event:
        self.logged.append((kind, data or {}))
        return Event(t_s=0.0, level=level, source=source, kind=kind, message=message, data=data or {})

    async def handle_command(self, cmd: OperatorCommand, client: str | None = None) -> CommandReply:
        self.commands.append(cmd)
        return CommandReply(command=cmd.command, accepted=True)


@pytest.fixture(scope="module")
def plan() -> Plan:
    return load_mission(WALL)


@pytest.fixture
def host(plan: Plan) -> Host:
    return Host(plan)


@pytest.mark.parametrize(
    ("spec", "kind", "command"),
    [
        ("operator-abort", "operator-abort", CommandKind.abort),
        ("operator-pause", "operator-pause", CommandKind.pause),
        ("operator-resume", "operator-resume", CommandKind.resume),
        ("operator-confirm", "operator-confirm", CommandKind.confirm),
        ("Operator-Confirm", "operator-confirm", CommandKind.confirm),
    ],
)
def test_operator_kinds_parse(host: Host, spec: str, kind: str, command: CommandKind) -> None:
    f = parse_one(spec, host)
    assert f.target == "supervisor"
    assert f.fault == (kind, None)
    assert (f.at_s, f.at_step, f.at_kind, f.after_s) == (0.0, None, None, 0.0)
    assert OPERATOR_COMMANDS[kind] == command


def test_every_operator_kind_is_a_supervisor_kind_and_in_the_help() -> None:
    assert set(OPERATOR_COMMANDS) <= set(SUPERVISOR_KINDS)
    assert set(SUPERVISOR_KINDS) - set(OPERATOR_COMMANDS) == {"loop-stall"}
    text = fault_help()
    for kind in SUPERVISOR_KINDS:
        assert kind in text


@pytest.mark.parametrize(
    ("when", "expected"),
    [
        ("@step=confirm+20", (None, None, "confirm", 20.0)),
        ("@step=confirm", (None, None, "confirm", 0.0)),
        ("@step=7+2.5", (None, 6, None, 2.5)),
        ("@12.5", (12.5, None, None, 0.0)),
        ("", (0.0, None, None, 0.0)),
    ],
)
def test_operator_confirm_when(host: Host, when: str, expected: tuple[Any, ...]) -> None:
    f = parse_one("operator-confirm" + when, host)
    assert (f.at_s, f.at_step, f.at_kind, f.after_s) == expected
    assert f.spec == "operator-confirm" + when


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("operator-confirm:5", "takes no value"),
        ("operator-pause:x", "takes no value"),
        ("operator-abort:1", "takes no value"),
        ("operator-confirm@step=throttle", "no 'throttle' step"),
        ("operator-resume@step=99", "step 99 does not exist"),
        ("operator-pause@-1", "must not be negative"),
        ("operator-pause@soon", "WHEN must be"),
        ("operator-confirm@step=confirm+later", "expected seconds after '+'"),
        ("operator-nap", "unknown fault 'operator-nap'"),
        ("loop-stall", "loop-stall needs SECONDS"),
        ("loop-stall:0", "within 0..60"),
        ("loop-stall:61", "within 0..60"),
    ],
)
def test_bad_supervisor_specs(host: Host, spec: str, message: str) -> None:
    with pytest.raises(UserError, match=message.replace("(", r"\(").replace("+", r"\+")):
        parse_one(spec, host)


def test_loop_stall_and_the_other_targets(host: Host, plan: Plan) -> None:
    f = parse_one("loop-stall:1.5@step=insert+1", host)
    assert (f.target, f.fault, f.at_kind, f.after_s) == ("supervisor", ("loop-stall", 1.5), "insert", 1.0)
    v = parse_one("battery:0.2@step=confirm+1", host)
    assert v.target == "vehicle" and v.fault == VehicleFault("battery", 0.2)
    s = parse_one("overload:tilt@40", host)
    assert s.target == "servo" and s.fault == Fault("overload", plan.profile.servos.axis("tilt").id)
    assert s.at_s == 40.0
    c = parse_one("corrupt:tendon2:0.25", host)
    assert c.fault == Fault("corrupt", plan.profile.servos.axis("tendon2").id, 0.25)
    assert parse_one("corrupt:0.1", host).fault == Fault("corrupt", None, 0.1)


@pytest.mark.parametrize("kind", list(OPERATOR_COMMANDS))
async def test_operator_faults_go_through_handle_command(host: Host, kind: str) -> None:
    inj = FaultInjector.parse([kind + "@step=confirm+3"], host)
    # an operator command needs no simulator
    assert inj.refusal(simulated_vehicle=False, simulated_servos=False) is None
    await inj.fire(inj.faults[0])
    assert [(c.command, c.operator) for c in host.commands] == [(OPERATOR_COMMANDS[kind], FAULT_OPERATOR)]
    assert host.logged == [("fault_injected", {"spec": kind + "@step=confirm+3", "target": "supervisor"})]
    assert inj.fired == inj.faults


def test_each_fault_needs_only_its_own_simulator(host: Host) -> None:
    """A servo fault needs the servo emulator, not the simulated vehicle: it runs on PX4 SITL
    (``--vehicle``) with the built-in emulator; a vehicle fault needs the simulated vehicle."""
    servo = FaultInjector.parse(["overload:tendon1@step=dwell"], host)
    vehicle = FaultInjector.parse(["battery:0.2@10"], host)
    both = FaultInjector.parse(["overload:tendon1@5", "battery:0.2@10"], host)
    assert servo.refusal(simulated_vehicle=False, simulated_servos=True) is None
    assert "servo emulator" in (servo.refusal(simulated_vehicle=True, simulated_servos=False) or "")
    assert vehicle.refusal(simulated_vehicle=True, simulated_servos=False) is None
    why = vehicle.refusal(simulated_vehicle=False, simulated_servos=True) or ""
    assert "'battery:0.2@10'" in why and "--vehicle" in why
    assert both.refusal(simulated_vehicle=True, simulated_servos=True) is None
    assert "'battery:0.2@10'" in (both.refusal(simulated_vehicle=False, simulated_servos=True) or "")
