"""Safety rules with a fake clock, table-driven like PX4's failsafe tests
(src/modules/commander/failsafe/failsafe_test.cpp): for each rule, not triggered below its
threshold, triggered after its debounce, latched, cleared, and fired again."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from tiltx_mission.clock import FakeClock
from tiltx_mission.messages import (
    FlightMode,
    ManipulatorState,
    MoveStatus,
    SafetyAction,
    SafetyDecision,
    ServoState,
    VehicleState,
)
from tiltx_mission.supervisor.safety import (
    EXPECTED_SERVO_ROLES,
    MODES_AFTER,
    SEVERITY,
    FailsafePolicy,
    SafetyInputs,
    SafetyMonitor,
    VehicleAction,
    arm_power_off_allowed,
)

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute

DT = 0.05
HOLD_TARGET = (2.0, 1.0, -2.0)
R, HOLD, RTL, LAND = SafetyAction.retract_arm, SafetyAction.hold, SafetyAction.return_to_launch, SafetyAction.land


def vehicle(**kw: Any) -> VehicleState:
    base: dict[str, Any] = dict(
        t_s=0.0,
        connected=True,
        armed=True,
        in_air=True,
        flight_mode=FlightMode.hold,
        position_ned_m=HOLD_TARGET,
        battery_remaining=0.9,
    )
    return VehicleState(**{**base, **kw})


def servos(**overrides: dict[str, Any]) -> list[ServoState]:
    return [
        ServoState(role=role, id=i + 1, **overrides.get(role, {}))
        for i, role in enumerate(EXPECTED_SERVO_ROLES)
        if overrides.get(role) != {"absent": True}
    ]


def manip(**kw: Any) -> ManipulatorState:
    base: dict[str, Any] = dict(t_s=0.0, status=MoveStatus.holding, tracking_error_rad=0.0, servos=servos())
    return ManipulatorState(**{**base, **kw})


class Sim:
    """A fake-clock driver: the nominal flying, manipulating state plus the overrides a test sets."""

    def __init__(self, policy: FailsafePolicy | None = None, **monitor_kw: Any) -> None:
        self.clock = FakeClock(100.0)
        self.monitor = SafetyMonitor(
            policy or FailsafePolicy(), hold_tolerance_m=0.3, min_battery_percent=30, **monitor_kw
        )
        self.vehicle_kw: dict[str, Any] = {}
        self.manip_kw: dict[str, Any] = {}
        self.inputs_kw: dict[str, Any] = {}
        self.vehicle_age_s = 0.0
        self.manip_age_s = 0.0
        self.beat_age_s = 0.0
        self.log: list[SafetyDecision] = []

    def inputs(self) -> SafetyInputs:
        now = self.clock.now()
        kw: dict[str, Any] = dict(
            now_s=now,
            vehicle=vehicle(**self.vehicle_kw),
            vehicle_rx_s=now - self.vehicle_age_s,
            link_ok=True,
            manipulator=manip(**self.manip_kw),
            manipulator_rx_s=now - self.manip_age_s,
            expected_modes=frozenset({FlightMode.hold}),
            manipulating=True,
            hold_target_ned_m=HOLD_TARGET,
            last_loop_beat_s=now - self.beat_age_s,
        )
        kw.update(self.inputs_kw)
        return SafetyInputs(**kw)

    def tick(self) -> list[SafetyDecision]:
        out = self.monitor.evaluate(self.inputs())
        self.log += out
        return out

    def run(self, seconds: float) -> list[tuple[float, SafetyDecision]]:
        """Tick every DT for ``seconds``; the decisions with their times."""
        got = []
        for _ in range(round(seconds / DT)):
            self.clock.advance(DT)
            got += [(self.clock.now(), d) for d in self.tick()]
        return got


# rule -> (apply a condition below the threshold, apply one above it, debounce_s, actions in flight)
Setter = Callable[[Sim], None]


def _veh(**kw: Any) -> Setter:
    return lambda s: s.vehicle_kw.update(kw)


def _man(**kw: Any) -> Setter:
    return lambda s: s.manip_kw.update(kw)


def _inp(**kw: Any) -> Setter:
    return lambda s: s.inputs_kw.update(kw)


def _attr(name: str, value: float) -> Setter:
    return lambda s: setattr(s, name, value)


RULES: list[tuple[str, str, Setter, Setter, float, list[SafetyAction]]] = [
    # id, rule, below, above, debounce, actions
    ("drift", "drift", _veh(position_ned_m=(2.29, 1.0, -2.0)), _veh(position_ned_m=(2.5, 1.0, -2.0)), 0.3, [R, HOLD]),
    ("battery", "battery_low", _veh(battery_remaining=0.31), _veh(battery_remaining=0.2), 2.0, [R, RTL]),
    (
        "tracking",
        "tracking_error",
        _man(tracking_error_rad=math.radians(19)),
        _man(tracking_error_rad=math.radians(25)),
        1.0,
        [R, HOLD],
    ),
    ("servo-hw-error", "servo_fault", _man(), _man(servos=servos(tilt={"hardware_error": 0x20})), 0.0, [R, HOLD]),
    ("servo-reported-fault", "servo_fault", _man(), _man(fault="tilt overload"), 0.0, [R, HOLD]),
    ("servo-offline", "servo_fault", _man(), _man(servos=servos(telescope={"online": False})), 0.5, [R, HOLD]),
    ("servo-missing", "servo_fault", _man(), _man(servos=servos(tendon2={"absent": True})), 0.5, [R, HOLD]),
    ("manipulator-silent", "servo_fault", _attr("manip_age_s", 0.45), _attr("manip_age_s", 0.6), 0.0, [R, HOLD]),
    ("link-timeout", "link_loss", _attr("vehicle_age_s", 1.9), _attr("vehicle_age_s", 2.1), 0.0, [R]),
    ("link-down", "link_loss", _inp(link_ok=True), _inp(link_ok=False), 0.0, [R]),
    ("takeover-mode", "pilot_takeover", _veh(), _veh(flight_mode=FlightMode.posctl), 0.5, [R]),
    ("takeover-flag", "pilot_takeover", _inp(), _inp(mode_changed_externally=True), 0.0, [R]),
    ("loop-beat", "loop_stall", _attr("beat_age_s", 0.9), _attr("beat_age_s", 1.2), 0.0, [R, HOLD]),
    ("loop-watchdog", "loop_stall", _inp(), _inp(loop_stalled=True), 0.0, [R, HOLD]),
    ("abort", "operator_abort", _inp(), _inp(operator_abort=True), 0.0, [R, HOLD]),
    (
        "mocap-lost",
        "positioning_lost",
        _inp(vision_tracking_lost=False),
        _inp(vision_tracking_lost=True, vision_reason="Motive does not track the vehicle's rigid body"),
        0.2,
        [R, LAND],
    ),
    ("px4-no-position", "positioning_lost", _veh(), _veh(position_ned_m=None), 0.2, [R, LAND]),
    ("px4-failsafe", "px4_failsafe", _inp(), _inp(px4_failsafe=True), 0.0, [R]),
]
IDS = [r[0] for r in RULES]


def nominal(s: Sim) -> None:
    s.vehicle_kw, s.manip_kw, s.inputs_kw = {}, {}, {}
    s.vehicle_age_s = s.manip_age_s = s.beat_age_s = 0.0


@pytest.mark.parametrize(("case", "rule", "below", "above", "debounce", "actions"), RULES, ids=IDS)
def test_rule_lifecycle(
    case: str, rule: str, below: Setter, above: Setter, debounce: float, actions: list[SafetyAction]
) -> None:
    s = Sim()
    assert s.run(1.0) == [], "nominal flight must not trigger anything"
    below(s)
    assert s.run(5.0) == [], "below the threshold: nothing"
    nominal(s)
    # above: fires once, after the debounce
    t0 = s.clock.now()
    above(s)
    got = s.run(debounce + 5.0)
    assert len(got) == 1, f"fires exactly once while latched, got {got}"
    t_fire, d = got[0]
    assert d.rule == rule
    assert d.actions == actions
    assert d.reason
    assert t0 + debounce <= t_fire <= t0 + debounce + 2 * DT + 1e-9
    assert s.monitor.active == [rule]
    # cleared after clear_after_s of a clean condition
    nominal(s)
    cleared_at = None
    for _ in range(round(3.0 / DT)):
        s.clock.advance(DT)
        assert s.tick() == []
        if rule in s.monitor.cleared:
            cleared_at = s.clock.now()
    if rule in ("pilot_takeover", "px4_failsafe"):
        assert cleared_at is None and s.monitor.active == [rule], "a takeover never clears within a run"
        return
    assert cleared_at is not None and s.monitor.active == []
    # fires again: the arm is retracted again, the vehicle action (already under way) is not repeated
    above(s)
    again = s.run(debounce + 1.0)
    assert [(d.rule, d.actions) for _, d in again] == [(rule, [R])]
    s.monitor.reset()
    nominal(s)
    s.run(1.0)
    above(s)
    fresh = s.run(debounce + 1.0)
    assert [(d.rule, d.actions) for _, d in fresh] == [(rule, actions)], "after reset(): a new run"


DEBOUNCED = [r for r in RULES if r[4] >= 2 * DT]


@pytest.mark.parametrize(
    ("case", "rule", "below", "above", "debounce", "actions"), DEBOUNCED, ids=[r[0] for r in DEBOUNCED]
)
def test_flapping_condition_does_not_fire_before_debounce(
    case: str, rule: str, below: Setter, above: Setter, debounce: float, actions: list[SafetyAction]
) -> None:
    s = Sim()
    for _ in range(10):
        above(s)
        s.run(debounce * 0.5)
        nominal(s)
        s.run(DT)
    assert s.log == []


@pytest.mark.parametrize(("case", "rule", "below", "above", "debounce", "actions"), RULES, ids=IDS)
def test_on_the_ground_no_vehicle_action(
    case: str, rule: str, below: Setter, above: Setter, debounce: float, actions: list[SafetyAction]
) -> None:
    s = Sim()
    s.vehicle_kw = {"in_air": False, "landed_state": "ON_GROUND"}
    above(s)
    s.vehicle_kw.update({"in_air": False})
    got = s.run(debounce + 1.0)
    assert [d.actions for _, d in got] == [[R]], "landed: retract only, never a vehicle command"


def test_on_bench_no_vehicle_action_whatever_telemetry_says() -> None:
    s = Sim()
    s.inputs_kw = {"on_bench": True, "operator_abort": True}
    assert [d.actions for _, d in s.run(0.2)] == [[R]]


def test_takeover_means_no_vehicle_command_for_the_rest_of_the_run() -> None:
    s = Sim()
    s.vehicle_kw = {"flight_mode": FlightMode.posctl}
    ((_t, d),) = s.run(1.0)
    assert d.rule == "pilot_takeover" and d.actions == [R]
    assert s.monitor.pilot_has_control
    # the pilot gives the mode back and the battery runs low, the operator aborts: arm only, no vehicle
    s.vehicle_kw = {"flight_mode": FlightMode.hold, "battery_remaining": 0.1}
    s.inputs_kw = {"operator_abort": True}
    got = s.run(5.0)
    assert {d.rule for _, d in got} == {"battery_low", "operator_abort"}
    assert all(d.actions == [] for _, d in got), got
    assert all("pilot has the vehicle" in d.reason for _, d in got)


def test_link_loss_defers_vehicle_action_until_link_back() -> None:
    s = Sim()
    s.inputs_kw = {"link_ok": False}
    ((_, d),) = s.run(0.2)
    assert (d.rule, d.actions) == ("link_loss", [R])
    s.vehicle_kw = {"battery_remaining": 0.1}
    got = s.run(3.0)
    assert [(d.rule, d.actions) for _, d in got] == [("battery_low", [])]
    assert "deferred" in got[0][1].reason
    s.inputs_kw = {}  # link back
    got = s.run(2.0)
    assert [(d.rule, d.actions) for _, d in got] == [("battery_low", [RTL])], "RTL delivered once the link is back"
    assert "link_loss" in s.monitor.cleared or not s.monitor.is_active("link_loss")


def test_milder_rule_never_downgrades_and_severer_rule_upgrades() -> None:
    s = Sim()
    s.vehicle_kw = {"battery_remaining": 0.1}
    got = s.run(2.5)
    assert [(d.rule, d.actions) for _, d in got] == [("battery_low", [R, RTL])]
    s.vehicle_kw["position_ned_m"] = (3.0, 1.0, -2.0)
    got = s.run(1.0)
    assert [(d.rule, d.actions) for _, d in got] == [("drift", [])], "hold after RTL would be a downgrade"
    # upgrade: land is more severe than RTL
    s2 = Sim(FailsafePolicy(drift_action=VehicleAction.land))
    s2.vehicle_kw = {"battery_remaining": 0.1}
    s2.run(2.5)
    s2.vehicle_kw["position_ned_m"] = (3.0, 1.0, -2.0)
    got = s2.run(1.0)
    assert [(d.rule, d.actions) for _, d in got] == [("drift", [LAND])], "no second retract, only the upgrade"


def test_no_downgrade_after_the_first_rule_cleared() -> None:
    s = Sim()
    s.vehicle_kw = {"battery_remaining": 0.1}
    assert [d.actions for _, d in s.run(2.5)] == [[R, RTL]]
    s.vehicle_kw = {"flight_mode": FlightMode.return_to_launch}  # battery recovers under less load
    s.inputs_kw = {"expected_modes": MODES_AFTER[VehicleAction.return_to_launch]}
    s.manip_kw = {"stowed": True}
    s.run(2.0)
    assert s.monitor.active == []
    s.manip_kw = {"stowed": True, "fault": "tilt overload"}
    got = s.run(0.5)
    assert [(d.rule, d.actions) for _, d in got] == [("servo_fault", [])], "the RTL goes on; no hold"
    assert "return_to_launch already commanded" in got[0][1].reason


def test_simultaneous_rules_are_ordered() -> None:
    policy = FailsafePolicy(drift_debounce_s=0, battery_debounce_s=0)
    s = Sim(policy)
    s.vehicle_kw = {"battery_remaining": 0.1, "position_ned_m": (3.0, 1.0, -2.0)}
    got = s.tick()
    assert [(d.rule, d.actions) for d in got] == [("battery_low", [R, RTL]), ("drift", [])]
    # link loss first: it blocks the vehicle commands of the others
    s = Sim(policy)
    s.vehicle_kw = {"battery_remaining": 0.1}
    s.inputs_kw = {"link_ok": False}
    got = s.tick()
    assert [(d.rule, d.actions) for d in got] == [("link_loss", [R]), ("battery_low", [])]


def test_retract_not_first_and_stowed_arm() -> None:
    s = Sim(FailsafePolicy(retract_arm_first=False))
    s.inputs_kw = {"operator_abort": True}
    assert [d.actions for _, d in s.run(0.1)] == [[HOLD, SafetyAction.stop_arm]]
    s = Sim()
    s.manip_kw = {"stowed": True}
    s.inputs_kw = {"operator_abort": True}
    assert [d.actions for _, d in s.run(0.1)] == [[HOLD]], "a stowed arm needs no retract"
    # the arm leaves its stow afterwards (it must not): the next rule retracts it
    s.manip_kw = {"stowed": False, "tracking_error_rad": 1.0}
    got = s.run(1.5)
    assert [(d.rule, d.actions) for _, d in got] == [("tracking_error", [R])]


def test_modes_after_own_failsafe_are_not_a_takeover() -> None:
    s = Sim()
    s.vehicle_kw = {"battery_remaining": 0.1}
    assert [d.actions for _, d in s.run(2.5)] == [[R, RTL]]
    s.vehicle_kw["flight_mode"] = FlightMode.return_to_launch
    s.inputs_kw = {"expected_modes": MODES_AFTER[VehicleAction.return_to_launch]}
    assert s.run(2.0) == []
    # without the update the same mode would be a takeover
    s.inputs_kw = {}
    assert [d.rule for _, d in s.run(1.0)] == ["pilot_takeover"]


def test_mode_mismatch_ignored_before_the_supervisor_controls_the_mode() -> None:
    s = Sim()
    s.vehicle_kw = {"flight_mode": FlightMode.posctl}
    s.inputs_kw = {"expected_modes": None}
    assert s.run(3.0) == []


def test_drift_only_while_manipulating_with_a_target() -> None:
    s = Sim()
    s.vehicle_kw = {"position_ned_m": (5.0, 1.0, -2.0)}
    s.inputs_kw = {"manipulating": False}
    assert s.run(2.0) == []
    s.inputs_kw = {"hold_target_ned_m": None}
    assert s.run(2.0) == []


def test_tracking_error_only_while_the_arm_is_driven() -> None:
    s = Sim()
    s.manip_kw = {"tracking_error_rad": 1.0, "status": MoveStatus.disabled}
    assert s.run(3.0) == []


def test_no_link_yet_is_not_a_link_loss() -> None:
    s = Sim()
    s.inputs_kw = {"vehicle_rx_s": None, "vehicle": None, "link_ok": False}
    assert s.run(5.0) == []


def test_thresholds_default_from_the_mission_and_policy_overrides() -> None:
    m = SafetyMonitor(FailsafePolicy(), hold_tolerance_m=0.15, min_battery_percent=40)
    assert m.drift_tolerance_m == 0.15 and m.battery_min_fraction == pytest.approx(0.40)
    m = SafetyMonitor(FailsafePolicy(drift_tolerance_m=0.5, battery_min_percent=20), hold_tolerance_m=0.15)
    assert m.drift_tolerance_m == 0.5 and m.battery_min_fraction == pytest.approx(0.20)
    m = SafetyMonitor()
    assert m.drift_tolerance_m == 0.3 and m.battery_min_fraction == pytest.approx(0.30)


def test_policy_defaults_are_safe() -> None:
    p = FailsafePolicy()
    assert p.retract_arm_first is True
    assert p.cut_arm_power_in_air is False
    assert 1.0 <= p.link_loss_timeout_s <= 3.0
    for name, field in FailsafePolicy.model_fields.items():
        if name.endswith("_action"):
            assert field.default in set(VehicleAction), name
    assert "disarm" not in {a.value for a in VehicleAction}


@pytest.mark.parametrize(
    "bad",
    [
        {"link_los_timeout_s": 2},  # typo: unknown key
        {"link_loss_timeout_s": 0},
        {"link_loss_timeout_s": -1},
        {"battery_min_percent": 120},
        {"drift_action": "disarm"},
        {"battery_action": "kill"},
        {"drift_tolerance_m": 0},
    ],
)
def test_policy_rejects_bad_values(bad: dict[str, Any]) -> None:
    with pytest.raises(ValidationError):
        FailsafePolicy.model_validate(bad)


def test_policy_from_yaml_like_dict() -> None:
    p = FailsafePolicy.model_validate({"battery_action": "land", "drift_tolerance_m": 0.2, "loop_stall_timeout_s": 0.3})
    assert p.battery_action is VehicleAction.land and p.drift_tolerance_m == 0.2


@pytest.mark.parametrize(
    ("flying", "allowed_by_policy", "expected"),
    [(False, False, True), (False, True, True), (True, False, False), (True, True, True)],
)
def test_arm_power_off_allowed(flying: bool, allowed_by_policy: bool, expected: bool) -> None:
    assert arm_power_off_allowed(FailsafePolicy(cut_arm_power_in_air=allowed_by_policy), flying) is expected


def test_note_loop_stall_from_the_watchdog_latches_the_rule() -> None:
    s = Sim()
    d = s.monitor.note_loop_stall(now_s=s.clock.now(), stalled_for_s=0.8, flying=True)
    assert d is not None and d.rule == "loop_stall" and d.actions == [R, HOLD]
    assert s.monitor.note_loop_stall(now_s=s.clock.now(), stalled_for_s=0.9, flying=True) is None
    # when the loop runs again, its own view of the stall adds no second decision
    s.inputs_kw = {"loop_stalled": True}
    assert s.run(1.0) == []
    s.inputs_kw = {}
    s.run(2.0)
    assert not s.monitor.is_active("loop_stall")
    ground = SafetyMonitor().note_loop_stall(now_s=0.0, stalled_for_s=1.0, flying=False)
    assert ground is not None and ground.actions == [R]
    stowed = SafetyMonitor().note_loop_stall(now_s=0.0, stalled_for_s=1.0, flying=True, arm_stowed=True)
    assert stowed is not None and stowed.actions == [HOLD]


# ---------------------------------------------------------------- properties over random sequences

CONDITIONS: dict[str, Setter] = {c: above for c, _, _, above, _, _ in RULES}


@settings(max_examples=60, deadline=None)
@given(
    steps=st.lists(
        st.tuples(
            st.sets(st.sampled_from(sorted(CONDITIONS)), max_size=3),
            st.booleans(),  # flying
            st.integers(1, 30),  # ticks
        ),
        min_size=1,
        max_size=8,
    )
)
def test_invariants_over_random_fault_sequences(steps: list[tuple[set[str], bool, int]]) -> None:
    s = Sim()
    allowed = {R, SafetyAction.stop_arm, HOLD, RTL, LAND}
    for conditions, flying, ticks in steps:
        nominal(s)
        for c in sorted(conditions):
            CONDITIONS[c](s)
        if not flying:
            s.vehicle_kw["in_air"] = False
        for _ in range(ticks):
            s.clock.advance(DT)
            inputs = s.inputs()
            before = s.monitor.vehicle_commanded
            for d in s.monitor.evaluate(inputs):
                assert set(d.actions) <= allowed, d
                vehicle_actions = [a for a in d.actions if a not in (R, SafetyAction.stop_arm)]
                if not inputs.flying or (s.monitor.pilot_has_control and d.rule != "pilot_takeover"):
                    assert vehicle_actions == [], d
                if s.monitor.px4_has_control:
                    assert vehicle_actions == [], d
                if d.rule in ("pilot_takeover", "px4_failsafe", "link_loss"):
                    assert vehicle_actions == [], d
                if R in d.actions and vehicle_actions:
                    assert d.actions.index(R) < d.actions.index(vehicle_actions[0]), "retract first"
                assert len(d.actions) == len(set(d.actions))
                for a in vehicle_actions:  # never a repeat or a downgrade until everything cleared
                    assert before is None or SEVERITY[VehicleAction(a.value)] > SEVERITY[before], (before, d)
                    before = VehicleAction(a.value)


def test_inputs_are_frozen() -> None:
    i = SafetyInputs(now_s=0.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        i.now_s = 1.0  # type: ignore[misc]


# ---------------------------------------------------------------- positioning lost and PX4's own failsafe


def test_positioning_lost_retracts_then_lands_and_px4s_descent_is_px4s() -> None:
    s = Sim()
    s.run(1.0)
    s.inputs_kw = {"vision_tracking_lost": True, "vision_reason": "no frame from Motive for 0.11 s"}
    got = s.run(1.0)
    assert [(d.rule, d.actions) for _, d in got] == [("positioning_lost", [R, LAND])]
    assert "motion capture lost the vehicle (no frame from Motive for 0.11 s)" in got[0][1].reason
    # the supervisor's land was sent: LAND is expected; then PX4's estimate times out and its own
    # failsafe descends (its CURRENT_MODE intention differs): PX4's, not a pilot's
    s.inputs_kw["expected_modes"] = frozenset({FlightMode.hold, FlightMode.land})
    s.vehicle_kw = {"position_ned_m": None, "flight_mode": FlightMode.land}
    s.inputs_kw["px4_failsafe"] = True
    later = s.run(3.0)
    assert [(d.rule, d.actions) for _, d in later] == [("px4_failsafe", [])]
    assert not s.monitor.is_active("pilot_takeover") and s.monitor.px4_has_control
    assert not s.monitor.pilot_has_control


def test_px4_failsafe_first_no_vehicle_command_and_no_takeover_from_its_mode() -> None:
    s = Sim()
    s.run(1.0)
    # PX4 already descends on its own (position invalid): its mode is not the supervisor's
    s.vehicle_kw = {"position_ned_m": None, "flight_mode": FlightMode.land}
    s.inputs_kw = {"px4_failsafe": True}
    got = s.run(3.0)
    assert [d.rule for _, d in got] == ["px4_failsafe", "positioning_lost"]
    assert got[0][1].actions == [R] and got[1][1].actions == []
    assert "no land: PX4's own failsafe has the vehicle" in got[1][1].reason
    assert "pilot_takeover" not in s.monitor.active


def test_positioning_only_while_manipulating_and_not_for_a_lost_link() -> None:
    s = Sim()
    s.inputs_kw = {"vision_tracking_lost": True, "manipulating": False}
    assert s.run(2.0) == []
    s.inputs_kw = {}
    s.vehicle_kw = {"position_ned_m": None}
    s.vehicle_age_s = 2.5  # stale telemetry: a link loss, not PX4's estimate
    assert [d.rule for _, d in s.run(1.0)] == ["link_loss"]
    # a link that just dropped: the position went stale (1.5 s) before the link-loss timeout (2 s);
    # the heartbeat is at least as old, so it is not PX4's estimate either
    s = Sim()
    s.vehicle_kw = {"position_ned_m": None}
    s.vehicle_age_s = 1.6
    assert s.run(1.0) == []
    s.vehicle_age_s = 0.9  # heartbeats go on, no position: PX4's estimate is gone
    assert [d.rule for _, d in s.run(1.0)] == ["positioning_lost"]


def test_positioning_lost_policy() -> None:
    p = FailsafePolicy.model_validate({"positioning_lost_action": "hold", "positioning_lost_debounce_s": 0.5})
    s = Sim(p)
    s.run(1.0)
    s.inputs_kw = {"vision_tracking_lost": True}
    t0 = s.clock.now()
    got = s.run(2.0)
    assert [(d.rule, d.actions) for _, d in got] == [("positioning_lost", [R, HOLD])]
    assert got[0][0] >= t0 + 0.5


# a servo offline or missing is judged by how long it has been so (the condition's own age, like
# the data ages above), not by a debounce: its decision comes at the first evaluation after 0.5 s
DEBOUNCED = [r for r in RULES if r[0] not in ("servo-offline", "servo-missing")]


@pytest.mark.parametrize(
    ("case", "rule", "below", "above", "debounce", "actions"), DEBOUNCED, ids=[r[0] for r in DEBOUNCED]
)
def test_the_monitor_says_when_a_pending_debounce_ends(
    case: str, rule: str, below: Setter, above: Setter, debounce: float, actions: list[SafetyAction]
) -> None:
    """An evaluation at the time ``next_due_s`` gives fires the rule there, not a period later
    (the supervisor's loop wakes for it: a positioning loss was decided 16–65 ms after its 0.2 s
    debounce had ended, at the next 10 Hz evaluation)."""
    s = Sim()
    s.run(1.0)
    assert s.monitor.next_due_s() is None  # nothing pending
    above(s)
    s.clock.advance(0.013)
    t_seen = s.clock.now()
    first = s.tick()
    if debounce == 0.0:
        assert [d.rule for d in first] == [rule] and s.monitor.next_due_s() is None
        return
    assert first == []
    due = s.monitor.next_due_s()
    assert due is not None and due == pytest.approx(t_seen + debounce)
    s.clock.advance(due - s.clock.now() - 1e-6)
    assert s.tick() == []  # a moment before: still pending
    s.clock.advance(1e-6)
    assert [d.rule for d in s.tick()] == [rule]  # at that time: decided
    assert s.monitor.next_due_s() is None  # latched: nothing pending


def test_the_safety_loop_sleeps_until_a_debounce_ends_at_most() -> None:
    from tiltx_mission.supervisor.supervisor import PUBLISH_MIN_WALL_S, SAFETY_PERIOD_S, safety_sleep_wall_s

    assert safety_sleep_wall_s(1.0, None, 10.0, 1.0) == SAFETY_PERIOD_S
    assert safety_sleep_wall_s(0.05, None, 10.0, 1.0) == 0.05  # the next record first
    assert safety_sleep_wall_s(-1.0, None, 10.0, 1.0) == 0.5 * PUBLISH_MIN_WALL_S  # a late record: no spin
    assert safety_sleep_wall_s(1.0, 10.037, 10.0, 1.0) == pytest.approx(0.037)  # the debounce's end
    assert safety_sleep_wall_s(1.0, 10.2, 10.0, 4.0) == pytest.approx(0.05)  # clock seconds at --time-scale 4
    assert safety_sleep_wall_s(1.0, 9.0, 10.0, 1.0) == 0.001  # already due: evaluated at once, no spin
    assert safety_sleep_wall_s(1.0, 11.0, 10.0, 1.0) == SAFETY_PERIOD_S
