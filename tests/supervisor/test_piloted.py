"""Piloted flight on the simulators (issue #25): the simulated pilot (``run --sim-pilot``) arms,
takes off and flies the built-in simulated vehicle in POSCTL by the guidance; the mission sends
no vehicle command. The paper's two flight tests complete; each failsafe drill in piloted flight
ends with the arm stowed, no vehicle command, the pilot told to land and landed, and the same log
assertions as the autonomous failsafe suite (tests/failsafe_checks.py). Every log goes through
`log audit` (run_mission), whose piloted_no_vehicle_command rule judges it."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from failsafe_checks import check_failsafe_log, check_states_continue
from supervisor_helpers import HERE, ROOT, RunPool, RunResult, RunSpec, module_runs

from tiltx_mission.flightlog.audit import audit_file

WALL_P = ROOT / "missions" / "wall_inspection_piloted.yaml"
SLICE_P = ROOT / "missions" / "slice_cycle_flight_piloted.yaml"
SHORT_P = HERE / "missions" / "short_piloted.yaml"

MISSIONS = {"wall": WALL_P, "slice": SLICE_P}

# name, mission, fault, exit code, first decision's rule, how the retract ends
DRILLS = [
    ("drift_during_insertion", WALL_P, "force:0,4,0@step=insert+0.5", 4, "drift", "done"),
    ("mode_not_allowed", SHORT_P, "pilot-mode:STABILIZED@step=dwell", 4, "mode_not_allowed", "done"),
    ("link_loss", SHORT_P, "link-drop:6@step=dwell", 4, "link_loss", "done"),
    ("servo_overload", SHORT_P, "overload:tendon1@step=dwell", 4, "servo_fault", "done"),
    ("operator_abort", SHORT_P, "operator-abort@step=dwell", 3, "operator_abort", "done"),
]


def _run_of(item: pytest.Item) -> str | None:
    params = item.callspec.params if isinstance(item, pytest.Function) and hasattr(item, "callspec") else {}
    return str(params["name"]) if "name" in params else None


@pytest.fixture(scope="module")
def runs(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[RunPool]:
    specs: dict[str, RunSpec] = {
        name: (path, ("--sim-pilot", "--time-scale", "4"), True) for name, path in MISSIONS.items()
    }
    for name, mission, fault, *_ in DRILLS:
        specs[name] = (mission, ("--sim-pilot", "--time-scale", "5", "--fault", fault), True)
    yield from module_runs(request, tmp_path_factory.mktemp("piloted"), specs, _run_of)


def _no_vehicle_command(r: RunResult) -> None:
    """Nothing of ours commanded the vehicle: no vehicle_command event, no failsafe vehicle action,
    no decision with a vehicle action, and the audit's piloted rule judged the log and passed."""
    events = r.events()
    kinds = [e.kind for e in events]
    assert "vehicle_command" not in kinds, [e.message for e in events if e.kind == "vehicle_command"]
    assert "failsafe_vehicle_action" not in kinds
    for d in r.records("/safety/decisions"):
        assert [a.value for a in d.msg.actions] in ([], ["retract_arm"]), d.msg
    res = audit_file(r.log).rules["piloted_no_vehicle_command"]
    assert res.status == "pass" and res.checked > 20, (res.status, res.checked, res.notes)


def _landed_stowed(r: RunResult) -> None:
    last_v = r.records("/vehicle/state")[-1].msg
    assert not last_v.in_air and not last_v.armed, last_v
    assert r.records("/manipulator/state")[-1].msg.stowed


@pytest.mark.parametrize("name", list(MISSIONS))
def test_piloted_paper_flight_completes(runs: RunPool, name: str) -> None:
    r = runs.result(name)  # missions/*_piloted.yaml with --sim-pilot at --time-scale 4
    assert r.code == 0, r.stdout + r.stderr
    events = r.events()
    kinds = [e.kind for e in events]
    assert not r.records("/safety/decisions")
    assert kinds.index("pilot_ready") < kinds.index("pilot_hover_stable") < kinds.index("confirm_requested")
    # every arm move started in the air, in the pilot's stable hover within the tolerance
    moves = [e for e in events if e.kind == "manipulator_move_started"]
    assert moves
    for e in moves:
        assert e.data["in_air"] and e.data["stable"], e.data
        assert e.data["hold_distance_m"] <= e.data["hold_tolerance_m"], e.data
    # the guidance was streamed, and said HOLD HERE while the arm moved
    guidance = [x.msg for x in r.records("/pilot/guidance")]
    assert {g.cue.value for g in guidance} >= {"take_off", "land"}
    during = [g for g in guidance if moves[0].t_s <= g.t_s <= moves[-1].t_s]
    assert during and all(g.within_tolerance for g in during), [g.text for g in during if not g.within_tolerance]
    assert all(g.text == "HOLD HERE" for g in during)
    _no_vehicle_command(r)
    _landed_stowed(r)
    # the pilot's POSCTL throughout the flight (the pilot's own switch to it is not a failsafe).
    # Flying: armed and in the air. MAVSDK's streams update apart (the armed state and the mode
    # ride on the heartbeat, the landed state on EXTENDED_SYS_STATE), so on a loaded machine a
    # record can have seen the take-off before the arming and the switch: not yet the flight.
    flying = [x.msg for x in r.records("/vehicle/state") if x.msg.in_air and x.msg.armed]
    assert flying and {v.flight_mode.value for v in flying} == {"POSCTL"}
    # the pilot's switch into POSCTL is expected (the vehicle link knows the pilot's modes): info
    switches = [e for e in events if e.kind == "mode_changed_externally"]
    assert switches and all(e.data["to"] == "POSCTL" and e.data.get("pilot_mode") for e in switches), switches
    assert all(e.level.value == "info" for e in switches), [(e.level, e.message) for e in switches]


def test_piloted_wall_guidance_led_to_the_hover_point(runs: RunPool) -> None:
    """The guidance to the conduit's hover point: the pilot started far from it (offsets of
    metres, cue fly_to) and held it (HOLD HERE) once there."""
    r = runs.result("wall")
    guidance = [x.msg for x in r.records("/pilot/guidance") if x.msg.target == "conduit"]
    assert guidance[0].cue.value == "fly_to" and guidance[0].distance_m > 2.0, guidance[0]
    assert guidance[0].forward_m > 2.0  # the vehicle faces north, the hover point is north of home
    stable = next(e for e in r.events() if e.kind == "pilot_hover_stable")
    assert stable.data["hold_distance_m"] < 0.15


@pytest.mark.parametrize(("name", "mission", "fault", "code", "rule", "retract"), DRILLS, ids=[d[0] for d in DRILLS])
def test_piloted_drill(
    runs: RunPool, name: str, mission: object, fault: str, code: int, rule: str, retract: str
) -> None:
    r = runs.result(name)  # MISSION with --sim-pilot at --time-scale 5 and --fault FAULT
    assert r.code == code, r.stdout + r.stderr
    events = r.events()
    first = check_failsafe_log([x.msg for x in r.records("/safety/decisions")], events, rule, None, retract)
    check_states_continue([x.msg.t_s for x in r.records("/manipulator/state")], events, first.t_s, rule)
    assert first.actions == [first.actions[0]] and first.actions[0].value == "retract_arm"
    _no_vehicle_command(r)
    if name == "mode_not_allowed":  # out of the pilot's modes: the vehicle link's warning as ever
        [out] = [e for e in events if e.kind == "mode_changed_externally" and e.data["to"] == "STABILIZED"]
        assert out.level.value == "warning" and not out.data.get("pilot_mode"), out
    # the pilot was told, loud: hold while the arm retracts, then land once it is stowed
    kinds = [e.kind for e in events]
    loud = [e for e in events if e.kind == "pilot_land_now"]
    assert len(loud) == 2 and all(e.level.value == "critical" for e in loud), [e.message for e in loud]
    assert (
        kinds.index("failsafe_retract_started")
        < kinds.index("failsafe_retract_done")
        < kinds.index("pilot_land_now", kinds.index("failsafe_retract_done"))
    )
    guidance = [x.msg for x in r.records("/pilot/guidance") if x.msg.t_s >= first.t_s]
    done_t = next(e.t_s for e in events if e.kind == "failsafe_retract_done")
    while_retracting = [g for g in guidance if first.t_s + 0.2 < g.t_s < done_t - 0.2]
    assert while_retracting and all(g.text == "HOLD: ARM RETRACTING" for g in while_retracting), [
        (round(g.t_s - first.t_s, 2), g.text) for g in while_retracting if g.text != "HOLD: ARM RETRACTING"
    ]
    assert guidance[-1].cue.value == "land" and guidance[-1].message
    # the pilot was still flying when the arm was stowed (no landing with the arm out), landed
    # after it, and the run ended once they had
    states = [x.msg for x in r.records("/vehicle/state")]
    assert any(v.in_air for v in states if abs(v.t_s - done_t) < 0.5)
    landed_t = next(v.t_s for v in states if v.t_s > done_t and not v.in_air)
    _landed_stowed(r)  # the last state record: landed and disarmed, the arm stowed
    # the run ended when the pilot had landed (the safety loop judged the newest state; the
    # state record showing it may be the one published with the run's end)
    ended_t = [e for e in events if e.kind == "mission_ended"][-1].t_s
    assert done_t < ended_t and landed_t - ended_t < 0.25, (done_t, landed_t, ended_t)
