"""The dashboard model: staleness, link status, log de-duplication, the checks behind highlighting."""

from __future__ import annotations

import pytest
from dash_helpers import MutableClock, full_state, mission_state, vehicle_state

from tiltx_mission.dashboard.model import DashboardModel, hardware_error_names, servo_problems
from tiltx_mission.link import LinkStatus
from tiltx_mission.messages import Event, EventMsg, ServoState, StateMsg

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute


def model() -> tuple[DashboardModel, MutableClock]:
    clock = MutableClock(50.0)
    m = DashboardModel(clock, stale_after_s=2.0)
    m.apply(LinkStatus(connected=True, role="operator", attempt=1))
    return m, clock


def test_parts_go_stale_one_by_one_after_the_threshold():
    m, clock = model()
    assert m.age("vehicle") is None and not m.stale("vehicle")
    m.apply(full_state())
    clock.t += 2.0
    assert not m.stale("vehicle") and m.age("vehicle") == 2.0
    clock.t += 0.01
    assert m.stale("vehicle") and m.stale("mission")
    m.apply(StateMsg(vehicle=vehicle_state()))
    assert not m.stale("vehicle") and m.stale("mission") and m.stale("manipulator")


def test_everything_is_stale_while_the_link_is_down_and_the_loss_is_logged_once():
    m, clock = model()
    m.apply(full_state())
    m.apply(LinkStatus(connected=False, reason="connection lost", attempt=1))
    for attempt in (2, 3, 4):  # the client keeps failing with the same reason
        clock.t += 1.0
        m.apply(LinkStatus(connected=False, reason="cannot reach", attempt=attempt))
    assert all(m.stale(p) for p in ("vehicle", "manipulator", "mission"))
    assert m.down_for() == 3.0 and m.link_attempts == 4
    texts = [line.text for line in m.log]
    assert texts == ["link up (operator)", "link down: connection lost", "link down: cannot reach"]
    m.apply(LinkStatus(connected=True, role="operator", attempt=5))
    assert m.connected and m.down_for() is None
    assert m.stale("vehicle")  # 3 s old: stale until the server's first state arrives
    m.apply(full_state())
    assert not m.stale("vehicle")


def test_backlog_resent_after_a_reconnect_is_shown_once():
    m, _ = model()
    events = [EventMsg(event=Event(t_s=float(i), source="mission", kind="k", message=f"e{i}")) for i in range(3)]
    for e in events:
        m.apply(e)
    for e in events:  # the server's backlog again
        m.apply(e)
    m.apply(EventMsg(event=Event(t_s=3.0, source="mission", kind="k", message="e3")))
    assert [line.text for line in m.log if line.kind == "event"] == ["e0", "e1", "e2", "e3"]


def test_hold_distance_from_the_mission_or_computed():
    m, _ = model()
    m.apply(full_state())
    assert m.hold_distance_m() == 0.04
    m.apply(StateMsg(mission=mission_state(hold_distance_m=None, hold_target_ned_m=(4.98, 3.03, -2.01))))
    assert abs(m.hold_distance_m() - 3.0) < 1e-9
    assert m.waiting_prompt == "extend into the conduit?"


def test_servo_checks():
    ok = ServoState(role="tilt", id=4, current_a=0.1, temperature_c=40, voltage_v=5.0)
    assert servo_problems(ok, 0.6) == {}
    bad = ServoState(
        role="tilt", id=4, online=False, current_a=0.58, temperature_c=71, voltage_v=6.5, hardware_error=0x20
    )
    assert servo_problems(bad, 0.6) == {
        "online": "bad",
        "error": "bad",
        "temperature": "bad",
        "voltage": "bad",
        "current": "warn",
    }
    assert servo_problems(ServoState(role="tilt", id=4, temperature_c=62), None) == {"temperature": "warn"}
    assert servo_problems(ServoState(role="tilt", id=4, alert=True), None) == {"error": "bad"}
    assert hardware_error_names(0b100101) == ["volt", "heat", "load"]
    assert hardware_error_names(0b10) == ["0x02"]


def test_replies_and_failures_go_to_the_log():
    from tiltx_mission.messages import CommandKind, CommandReply

    m, _ = model()
    m.note_reply("pause", CommandReply(command=CommandKind.pause, accepted=True, reason="ok"))
    m.note_reply("confirm", CommandReply(command=CommandKind.confirm, accepted=False, reason="nothing waits"))
    m.note_reply("abort", None, "not connected")
    texts = [line.text for line in m.log][1:]
    assert texts == ["pause accepted: ok", "confirm REFUSED: nothing waits", "abort not delivered: not connected"]
