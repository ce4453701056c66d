"""One test per failsafe rule: inject the fault into the simulators during a real run, then check
from the flight log that the arm retracted before the vehicle action and that nothing else was
commanded after it."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from failsafe_checks import check_failsafe_log, check_states_continue
from supervisor_helpers import HERE, ROOT, SHORT, RunPool, RunSpec, module_runs

SHORT_GOTO = HERE / "missions" / "short_goto.yaml"

# rule, fault spec, expected exit code, vehicle action expected (None: the vehicle is not commanded),
# how the retract ends: "done" (stowed) or "failed" (a servo that cannot move: the arm holds its
# last safe goal, and the failsafe goes on with the vehicle action)
CASES = [
    ("operator_abort", "operator-abort@step=dwell", 3, "hold", "done"),
    ("pilot_takeover", "pilot-mode:POSCTL@step=dwell", 4, None, "done"),
    ("link_loss", "link-drop:6@step=dwell", 4, None, "done"),
    ("drift", "force:8,0,0@step=dwell", 4, "hold", "done"),
    ("battery_low", "battery:0.2@step=dwell", 4, "return_to_launch", "done"),
    ("servo_fault", "overload:tendon1@step=dwell", 4, "hold", "done"),  # rebooted, turns restored, stowed
    ("servo_fault", "unplug:telescope@step=dwell", 4, "hold", "failed"),
    ("tracking_error", "stall:tilt@step=tilt+1", 4, "hold", "failed"),
    ("loop_stall", "loop-stall:1.5@step=dwell", 4, "hold", "done"),
]


# The failsafe decided while a step ends: the issue #16 reproduction (battery low while the
# operator leaves the confirm unanswered), a decision during a goto, and one as a move ends.
# Before the latch the first ran on into tilt, extend, insert after the decision.
WALL = ROOT / "missions" / "wall_inspection.yaml"
RACES = [
    ("battery_at_unanswered_confirm", WALL, "battery:0.2@step=confirm+1", False, "battery_low", 4),
    ("abort_during_goto", SHORT_GOTO, "operator-abort@step=goto+0.3", True, "operator_abort", 3),
    ("abort_as_tilt_ends", SHORT, "operator-abort@step=extend", True, "operator_abort", 3),
]
ABORT_AT_CONFIRM = "operator-abort@step=confirm+0.5"


def _run_of(item: pytest.Item) -> str | None:
    """The run a test of this module reads (named by its fault, or by its race)."""
    params = item.callspec.params if isinstance(item, pytest.Function) and hasattr(item, "callspec") else {}
    if "name" in params:
        return str(params["name"])
    if "fault" in params:
        return str(params["fault"])
    return ABORT_AT_CONFIRM if item.name == "test_abort_during_a_confirm" else None


@pytest.fixture(scope="module")
def runs(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[RunPool]:
    """The runs of this module's selected tests, two at a time, in the order of the tests."""
    specs: dict[str, RunSpec] = {c[1]: (SHORT, ("--time-scale", "5", "--fault", c[1]), True) for c in CASES}
    specs.update({r[0]: (r[1], ("--time-scale", "4", "--fault", r[2]), r[3]) for r in RACES})
    specs[ABORT_AT_CONFIRM] = (WALL, ("--time-scale", "4", "--fault", ABORT_AT_CONFIRM), False)
    yield from module_runs(request, tmp_path_factory.mktemp("failsafes"), specs, _run_of)


@pytest.mark.parametrize(("rule", "fault", "code", "action", "retract"), CASES, ids=[c[1].split("@")[0] for c in CASES])
def test_failsafe_rule(runs: RunPool, rule: str, fault: str, code: int, action: str | None, retract: str) -> None:
    r = runs.result(fault)  # SHORT at --time-scale 5 with --fault FAULT
    assert r.code == code, r.stdout + r.stderr
    events = r.events()
    first = check_failsafe_log([x.msg for x in r.records("/safety/decisions")], events, rule, action, retract)
    check_states_continue([x.msg.t_s for x in r.records("/manipulator/state")], events, first.t_s, rule)


@pytest.mark.parametrize(("name", "mission", "fault", "auto", "rule", "code"), RACES, ids=[r[0] for r in RACES])
def test_nothing_after_the_decision(
    runs: RunPool, name: str, mission: Path, fault: str, auto: bool, rule: str, code: int
) -> None:
    r = runs.result(name)  # MISSION at --time-scale 4 with --fault FAULT, auto-confirm if AUTO
    assert r.code == code, r.stdout + r.stderr
    first = next(x.msg for x in r.records("/safety/decisions"))
    assert first.rule == rule
    events = r.events()
    i_latch = next(i for i, e in enumerate(events) if e.kind == "failsafe_latched")
    after = events[i_latch:]
    assert not [e.message for e in after if e.kind in ("step_started", "manipulator_move_started")]
    fs_cmds = [e for e in after if e.kind == "vehicle_command"]
    assert all(e.data["failsafe"] for e in fs_cmds), [e.message for e in fs_cmds]
    # the retract (if the arm was out) and the vehicle action come from the failsafe
    kinds = [e.kind for e in after]
    if "failsafe_retract_started" in kinds and "failsafe_vehicle_action" in kinds:
        assert kinds.index("failsafe_retract_done") < kinds.index("failsafe_vehicle_action")
    # run_mission has put the log through `log audit` (no violation)


def test_abort_during_a_confirm(runs: RunPool) -> None:
    """The operator aborts while a confirm waits: the wait ends, the confirm step is aborted, the
    arm never leaves stow, the vehicle holds (the mission's abort policy) and the run ends as an
    abort."""
    r = runs.result(ABORT_AT_CONFIRM)  # wall_inspection at --time-scale 4, no auto-confirm
    assert r.code == 3, r.stdout + r.stderr
    events = r.events()
    confirm_end = [e for e in events if e.kind.startswith("step_") and e.data.get("kind") == "confirm"]
    assert [e.kind for e in confirm_end] == ["step_started", "step_aborted"]
    assert "manipulator_move_started" not in [e.kind for e in events]


async def test_the_retract_starts_before_anything_else_runs_after_the_decision(tmp_path: Path) -> None:
    """The failsafe's emergency retract runs in the decision's own turn of the loop: called in
    the failsafe's task, not in a new one (Python 3.11's ``wait_for`` makes one, which runs a
    turn later — after whatever is ready then, such as the executor's cancellation, while the
    retract's first goal waits)."""
    import asyncio

    from test_failsafe_latch import CONFIRM_ONLY, _harness, _plan, _until

    from tiltx_mission.messages import EventLevel, SafetyAction, SafetyDecision

    sup, _, _ = _harness(_plan(tmp_path, CONFIRM_ONLY.format(timeout=60)))
    order: list[str] = []
    step_ended = sup.step_ended

    def ended(step: object, status: object) -> None:
        if getattr(status, "value", None) == "aborted":
            order.append("step aborted")
        step_ended(step, status)  # type: ignore[arg-type]

    sup.step_ended = ended  # type: ignore[method-assign]
    sup.controller.is_stowed = False
    sup.controller.active = True

    async def emergency_retract() -> None:
        order.append("retract")
        await asyncio.sleep(0)

    sup.controller.emergency_retract = emergency_retract  # type: ignore[attr-defined]
    task = asyncio.ensure_future(sup._run_executor())
    sup._exec_task = task
    await _until(lambda: sup.prompt is not None, "the confirm's prompt")
    d = SafetyDecision(
        t_s=0.0, rule="battery_low", reason="r", actions=[SafetyAction.retract_arm], severity=EventLevel.error
    )
    await sup._handle_decision(d)  # (the latch cancels the executor: it is ready before the retract runs)
    await asyncio.wait_for(task, 10.0)
    assert order == ["retract", "step aborted"], order
