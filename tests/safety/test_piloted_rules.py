"""The safety monitor in piloted flight (``SafetyMonitor(piloted=True)``, issue #25), with a fake
clock: every rule's decision is the retract alone (never a vehicle action, whatever the policy
says), the pilot's own mode changes are not a takeover, and leaving the allowed modes is
``mode_not_allowed`` after the takeover debounce."""

from __future__ import annotations

import pytest

from tiltx_mission.messages import FlightMode, ManipulatorState, SafetyAction, ServoState, VehicleState
from tiltx_mission.supervisor.safety import EXPECTED_SERVO_ROLES, FailsafePolicy, SafetyInputs, SafetyMonitor

pytestmark = pytest.mark.compute

POSCTL = frozenset({FlightMode.posctl})


def vehicle(t: float, mode: FlightMode = FlightMode.posctl, **kw: object) -> VehicleState:
    base: dict[str, object] = {
        "t_s": t, "connected": True, "armed": True, "in_air": True, "flight_mode": mode,
        "position_ned_m": (0.0, 0.0, -2.0), "battery_remaining": 0.8,
    }  # fmt: skip
    base.update(kw)
    return VehicleState(**base)  # type: ignore[arg-type]


def arm_out(t: float, **kw: object) -> ManipulatorState:
    servos = [ServoState(role=r, id=i + 1) for i, r in enumerate(EXPECTED_SERVO_ROLES)]
    return ManipulatorState(t_s=t, stowed=False, servos=servos, **kw)  # type: ignore[arg-type]


def inputs(t: float, v: VehicleState, *, allowed: frozenset[FlightMode] | None = POSCTL, **kw: object) -> SafetyInputs:
    base: dict[str, object] = {
        "now_s": t, "vehicle": v, "vehicle_rx_s": t, "manipulator": arm_out(t), "manipulator_rx_s": t,
        "manipulating": True, "hold_target_ned_m": (0.0, 0.0, -2.0), "allowed_modes": allowed,
    }  # fmt: skip
    base.update(kw)
    return SafetyInputs(**base)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("rule", "make"),
    [
        ("operator_abort", lambda t: inputs(t, vehicle(t), operator_abort=True)),
        ("drift", lambda t: inputs(t, vehicle(t, position_ned_m=(0.6, 0.0, -2.0)))),
        ("battery_low", lambda t: inputs(t, vehicle(t, battery_remaining=0.1))),
        ("servo_fault", lambda t: inputs(t, vehicle(t), manipulator=arm_out(t, fault="overload"))),
        ("loop_stall", lambda t: inputs(t, vehicle(t), loop_stalled=True)),
        ("link_loss", lambda t: inputs(t, vehicle(t), link_ok=False)),
    ],
)
def test_every_piloted_decision_is_the_retract_alone(rule: str, make: object) -> None:
    mon = SafetyMonitor(FailsafePolicy(), piloted=True)
    t, decisions = 0.0, []
    while t < 5.0 and not decisions:
        decisions = mon.evaluate(make(t))  # type: ignore[operator]
        t += 0.1
    assert [d.rule for d in decisions] == [rule]
    assert decisions[0].actions == [SafetyAction.retract_arm]
    if rule != "link_loss":  # (link loss has no vehicle action to leave out)
        assert "piloted flight, the pilot has the vehicle" in decisions[0].reason
    # the autonomous monitor would have commanded the vehicle for the same inputs (but link loss)
    auto = SafetyMonitor(FailsafePolicy())
    t, auto_d = 0.0, []
    while t < 5.0 and not auto_d:
        auto_d = auto.evaluate(make(t))  # type: ignore[operator]
        t += 0.1
    assert (len(auto_d[0].actions) == 2) == (rule != "link_loss")


def test_loop_stall_from_the_watchdog_thread_is_the_retract_alone() -> None:
    d = SafetyMonitor(piloted=True).note_loop_stall(1.0, 1.5, flying=True)
    assert d is not None and d.actions == [SafetyAction.retract_arm]


def test_mode_not_allowed_after_the_debounce_and_not_a_takeover() -> None:
    pol = FailsafePolicy(takeover_debounce_s=0.5)
    mon = SafetyMonitor(pol, piloted=True)
    assert mon.evaluate(inputs(0.0, vehicle(0.0))) == []
    assert mon.evaluate(inputs(1.0, vehicle(1.0, FlightMode.stabilized))) == []  # debounce starts
    assert mon.evaluate(inputs(1.4, vehicle(1.4, FlightMode.stabilized))) == []
    d = mon.evaluate(inputs(1.5, vehicle(1.5, FlightMode.stabilized)))
    assert [x.rule for x in d] == ["mode_not_allowed"] and d[0].actions == [SafetyAction.retract_arm]
    assert "STABILIZED" in d[0].reason and "POSCTL" in d[0].reason
    assert not mon.is_active("pilot_takeover")


def test_a_short_excursion_is_debounced_and_disarmed_is_not_judged() -> None:
    mon = SafetyMonitor(FailsafePolicy(takeover_debounce_s=0.5), piloted=True)
    assert mon.evaluate(inputs(0.0, vehicle(0.0, FlightMode.altctl))) == []
    assert mon.evaluate(inputs(0.3, vehicle(0.3))) == []  # back in POSCTL within the debounce
    assert mon.evaluate(inputs(1.0, vehicle(1.0))) == []
    # landed and disarmed: PX4's after-disarm mode is not judged
    landed = vehicle(2.0, FlightMode.hold, armed=False, in_air=False)
    assert mon.evaluate(inputs(2.0, landed, manipulating=False)) == []
    assert mon.evaluate(inputs(3.0, landed, manipulating=False)) == []


def test_modes_are_not_judged_before_the_pilot_is_ready() -> None:
    """Before the vehicle was ready (allowed_modes None) the pilot switches modes and arms freely."""
    mon = SafetyMonitor(FailsafePolicy(takeover_debounce_s=0.0), piloted=True)
    for t, mode in ((0.0, FlightMode.hold), (0.5, FlightMode.stabilized), (1.0, FlightMode.posctl)):
        assert mon.evaluate(inputs(t, vehicle(t, mode), allowed=None, manipulating=False)) == []


def test_px4_failsafe_mode_is_not_allowed() -> None:
    mon = SafetyMonitor(FailsafePolicy(takeover_debounce_s=0.0), piloted=True)
    d = mon.evaluate(inputs(0.0, vehicle(0.0, FlightMode.land)))
    assert [x.rule for x in d] == ["mode_not_allowed"] and d[0].actions == [SafetyAction.retract_arm]
