"""The safety monitor: pure rules over the latest states, with time passed in (like PX4's
failsafe framework, ``src/modules/commander/failsafe/``, whose ``update(time, state, flags)`` is
tested with a fake clock).

:class:`FailsafePolicy` is the ``failsafe:`` block of a mission file. :class:`SafetyMonitor`
turns :class:`SafetyInputs` (a snapshot the supervisor builds each tick) into new
:class:`~tiltx_mission.messages.SafetyDecision` records; the supervisor executes each
decision's ``actions`` **in list order** and logs the decision. The monitor reads no clock,
does no I/O and never sleeps.

Rules (names as in ``SafetyDecision.rule``; the table with triggers and debounces is in
``docs/safety.md``):

``pilot_takeover``
    The flight mode changed outside the supervisor (the safety pilot switched mode on the RC, or
    PX4's own failsafe took over). The pilot has the vehicle: retract the arm, **never** command
    the vehicle again in this run (latched for good, like PX4's user takeover).
``px4_failsafe``
    PX4's own failsafe changed the flight mode (its state machine chose it: CURRENT_MODE shows
    another intended mode, or PX4 said so) — e.g. its position-loss failsafe descending after
    the external vision stopped. PX4 has the vehicle: retract the arm, never command the vehicle
    again in this run (latched for good, as ``pilot_takeover``), but it is PX4's and not a
    pilot's: the mode it chose is not a takeover.
``link_loss``
    No vehicle telemetry for ``link_loss_timeout_s``, or MAVSDK reports the link down. The vehicle
    cannot be commanded; PX4's own data-link / offboard-loss failsafe acts. Retract only. Vehicle
    actions of rules that fire meanwhile are delivered when the link is back (unless the mode
    changed meanwhile: that is a takeover).
``loop_stall``
    The supervisor's event loop did not beat for ``loop_stall_timeout_s`` (wall clock; the
    :class:`~tiltx_mission.supervisor.watchdog.LoopWatchdog` thread sees it first and can report
    it here with :meth:`SafetyMonitor.note_loop_stall` from its thread).
``operator_abort``
    The operator aborted (dashboard, SIGINT/SIGTERM).
``servo_fault``
    The manipulator reports a fault, a servo reports hardware-error bits, a servo is offline or
    missing, or no manipulator state arrived for ``servo_missing_timeout_s``.
``tracking_error``
    Commanded minus measured motor angle above ``tracking_error_max_deg`` while the arm is
    driven (moving or holding).
``drift``
    While manipulating (arm out of stow) with a hold target, the vehicle is farther than the drift
    tolerance from it (default: the mission's ``vehicle.hold_tolerance_m``).
``battery_low``
    Battery below the minimum (default: the mission's ``vehicle.min_battery_percent``).
``positioning_lost``
    While manipulating: the motion capture lost the vehicle (the vision bridge's tracking is
    lost: a rigid body occluded, the mocap PC gone) or PX4's own position estimate is gone (no
    local position while the link is up). Retract the arm first, then ``positioning_lost_action``
    (default ``land``: indoors a return flies to an RTL altitude, and PX4 holds on its estimate,
    which is dead-reckoning). PX4 itself falls back to Descend once its estimate times out:
    that is ``px4_failsafe``, and the land is then not sent.
``mode_not_allowed``
    Piloted flight only (``SafetyInputs.allowed_modes``): the pilot's vehicle, armed, is in a
    flight mode the mission does not allow (the pilot switched to MANUAL or STABILIZED, or PX4's
    own failsafe chose LAND, RTL ...) for ``takeover_debounce_s``. Retract only.

**Piloted flight** (``SafetyMonitor(piloted=True)``, the mission's ``vehicle.control: pilot``):
the pilot has the vehicle from the start, so no rule ever has a vehicle action — every decision
is the retract alone — and the pilot's own mode changes are not a takeover (``pilot_takeover``
does not fire; the allowed modes are judged by ``mode_not_allowed``).

Decisions and latching:

* A rule **fires** when its condition has held for its debounce time; it then stays **latched**
  (it does not fire again) until the condition has been clear for ``clear_after_s``. A latched
  rule that clears is reported in :attr:`SafetyMonitor.cleared` and may fire again later.
  ``pilot_takeover`` and ``px4_failsafe`` never clear within a run; :meth:`SafetyMonitor.reset`
  starts over.
* A decision lists only what must be done **now**: ``retract_arm`` (or ``stop_arm`` when the
  policy says not to retract) unless the arm was already told to retract or is stowed, then the
  rule's vehicle action (``hold`` < ``return_to_launch`` < ``land``, in increasing severity) only
  if it is more severe than what was already commanded in this run. So a later, milder rule
  never downgrades RTL to hold — even after the first rule cleared — and a decision can have no
  actions (it is still logged). When every rule has cleared, the arm is retracted again by the
  next rule; the vehicle action is kept until :meth:`SafetyMonitor.reset`.
* With ``retract_arm_first`` (the default) ``retract_arm`` comes before the vehicle action and the
  supervisor completes the retract (or gives up on its timeout) before commanding the vehicle;
  without it the vehicle action comes first and the arm retracts meanwhile.
* Vehicle actions are issued only while the vehicle is flying (armed and in the air, not on a
  bench), the link is up and the pilot has not taken over. There is no disarm action at all:
  the monitor can never disarm, in the air or on the ground.
* Arm power is never cut in the air unless ``cut_arm_power_in_air`` is set
  (:func:`arm_power_off_allowed`).
* Several rules firing in one evaluation are ordered: ``pilot_takeover``, ``px4_failsafe`` and
  ``link_loss`` first
  (they decide whether the vehicle may be commanded), then by the severity of their vehicle
  action, then by the rule order above.

Thread safety: :meth:`SafetyMonitor.evaluate` and :meth:`SafetyMonitor.note_loop_stall` take one
lock, so the watchdog thread may report a stall while the loop is blocked.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Protocol

from pydantic import BaseModel, ConfigDict, Field

from tiltx_mission.messages import (
    EventLevel,
    FlightMode,
    ManipulatorState,
    MoveStatus,
    SafetyAction,
    SafetyDecision,
    VehicleState,
)

DEFAULT_DRIFT_TOLERANCE_M = 0.3
POSITION_LOST_HEARTBEAT_MAX_S = 1.25
"""PX4's estimate is lost when no position comes while a heartbeat is this fresh (wall s; PX4
beats at 1 Hz; a stale position, 1.5 s old, with an older heartbeat is the link's, not the
estimate's)."""
DEFAULT_MIN_BATTERY_PERCENT = 30.0
EXPECTED_SERVO_ROLES = ("tendon1", "tendon2", "tendon3", "tilt", "telescope")
"""The servos a manipulator state must list (the profile's ``SERVO_ROLES``, q1..q5)."""


class VehicleAction(StrEnum):
    """What the policy may ask of the vehicle after a rule fires. There is no disarm."""

    hold = "hold"
    return_to_launch = "return_to_launch"
    land = "land"


SEVERITY: dict[VehicleAction, int] = {VehicleAction.hold: 1, VehicleAction.return_to_launch: 2, VehicleAction.land: 3}

MODES_AFTER: dict[VehicleAction, frozenset[FlightMode]] = {
    VehicleAction.hold: frozenset({FlightMode.hold}),
    VehicleAction.return_to_launch: frozenset({FlightMode.return_to_launch, FlightMode.land, FlightMode.ready}),
    VehicleAction.land: frozenset({FlightMode.land, FlightMode.ready}),
}
"""The flight modes a vehicle action leads to: after executing one, the supervisor adds these to
``SafetyInputs.expected_modes`` so that its own failsafe is not mistaken for a pilot takeover."""


class Rule(StrEnum):
    pilot_takeover = "pilot_takeover"
    link_loss = "link_loss"
    loop_stall = "loop_stall"
    operator_abort = "operator_abort"
    servo_fault = "servo_fault"
    tracking_error = "tracking_error"
    drift = "drift"
    battery_low = "battery_low"
    positioning_lost = "positioning_lost"
    px4_failsafe = "px4_failsafe"
    mode_not_allowed = "mode_not_allowed"


RULE_ORDER: tuple[Rule, ...] = tuple(Rule)
BLOCKING_RULES = frozenset({Rule.pilot_takeover, Rule.px4_failsafe, Rule.link_loss, Rule.mode_not_allowed})
"""While one of these is latched the vehicle is not commanded."""

RULE_SEVERITY: dict[Rule, EventLevel] = {
    Rule.pilot_takeover: EventLevel.warning,
    Rule.link_loss: EventLevel.critical,
    Rule.loop_stall: EventLevel.critical,
    Rule.operator_abort: EventLevel.warning,
    Rule.servo_fault: EventLevel.error,
    Rule.tracking_error: EventLevel.error,
    Rule.drift: EventLevel.error,
    Rule.battery_low: EventLevel.critical,
    Rule.positioning_lost: EventLevel.critical,
    Rule.px4_failsafe: EventLevel.warning,
    Rule.mode_not_allowed: EventLevel.critical,
}


class FailsafePolicy(BaseModel):
    """The mission file's ``failsafe:`` block. Every key has a safe default; units in the keys.

    ``*_action`` is what the vehicle does after the arm retracted: ``hold``, ``return_to_launch``
    or ``land``. ``link_loss`` and ``pilot_takeover`` have no vehicle action (the vehicle cannot
    be, or must not be, commanded)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    retract_arm_first: bool = Field(
        True, description="retract the arm to its stowed pose before the vehicle action (false: stop it where it is)"
    )
    cut_arm_power_in_air: bool = Field(
        False, description="allow switching the arm's servo torque off while flying (it then falls limp)"
    )
    clear_after_s: float = Field(
        1.0, ge=0, le=60, description="a fired rule re-arms after its condition was clear this long"
    )
    link_loss_timeout_s: float = Field(2.0, gt=0, le=30, description="no vehicle telemetry this long = link lost")
    takeover_debounce_s: float = Field(
        0.5, ge=0, le=10, description="flight mode other than the supervisor's for this long = pilot took over"
    )
    drift_tolerance_m: float | None = Field(
        None,
        gt=0,
        le=5,
        description="max distance from the hold target while manipulating (default: vehicle.hold_tolerance_m)",
    )
    drift_debounce_s: float = Field(0.3, ge=0, le=10)
    drift_action: VehicleAction = VehicleAction.hold
    battery_min_percent: float | None = Field(
        None, ge=0, le=100, description="battery failsafe threshold (default: vehicle.min_battery_percent)"
    )
    battery_debounce_s: float = Field(
        2.0, ge=0, le=60, description="battery readings sag under load: below for this long"
    )
    battery_action: VehicleAction = VehicleAction.return_to_launch
    servo_missing_timeout_s: float = Field(
        0.5, gt=0, le=10, description="a servo offline or no manipulator state for this long = servo missing"
    )
    servo_fault_action: VehicleAction = VehicleAction.hold
    tracking_error_max_deg: float = Field(
        20.0, gt=0, le=360, description="largest motor-angle error, commanded - measured"
    )
    tracking_error_debounce_s: float = Field(1.0, ge=0, le=10)
    tracking_error_action: VehicleAction = VehicleAction.hold
    loop_stall_timeout_s: float = Field(
        1.0, gt=0, le=10, description="supervisor event loop blocked this long (wall-clock seconds, not scaled)"
    )
    loop_stall_action: VehicleAction = VehicleAction.hold
    operator_abort_action: VehicleAction = VehicleAction.hold
    positioning_lost_debounce_s: float = Field(
        0.2, ge=0, le=10, description="mocap tracking or PX4's position estimate lost this long while manipulating"
    )
    positioning_lost_action: VehicleAction = Field(
        VehicleAction.land,
        description="after the retract when positioning is lost (land: indoors a return would climb to the RTL altitude)",
    )

    def vehicle_action(self, rule: Rule) -> VehicleAction | None:
        return {
            Rule.pilot_takeover: None,
            Rule.link_loss: None,
            Rule.loop_stall: self.loop_stall_action,
            Rule.operator_abort: self.operator_abort_action,
            Rule.servo_fault: self.servo_fault_action,
            Rule.tracking_error: self.tracking_error_action,
            Rule.drift: self.drift_action,
            Rule.battery_low: self.battery_action,
            Rule.positioning_lost: self.positioning_lost_action,
            Rule.px4_failsafe: None,
            Rule.mode_not_allowed: None,
        }[rule]


def arm_power_off_allowed(policy: FailsafePolicy, flying: bool) -> bool:
    """Whether the supervisor may switch the arm's torque off: always on the ground, in the air
    only when the policy says so."""
    return (not flying) or policy.cut_arm_power_in_air


@dataclass(frozen=True)
class SafetyInputs:
    """One snapshot for :meth:`SafetyMonitor.evaluate`. Times are the supervisor clock's seconds
    (``now_s`` and every ``*_s`` time stamp), except where noted."""

    now_s: float
    vehicle: VehicleState | None = None
    vehicle_rx_s: float | None = None
    """When ``vehicle`` was received; None = never (no link yet: link loss is not checked)."""
    link_ok: bool = True
    """MAVSDK's connection state (it reports a loss ~3 s after the last heartbeat)."""
    manipulator: ManipulatorState | None = None
    manipulator_rx_s: float | None = None
    expected_modes: frozenset[FlightMode] | None = None
    """Flight modes the supervisor commanded or expects now (incl. transitions); None = the
    supervisor does not control the mode yet (before takeoff) and mismatches are ignored."""
    mode_changed_externally: bool = False
    """The vehicle layer saw a mode change it did not command (an immediate takeover)."""
    px4_failsafe: bool = False
    """The vehicle layer saw PX4's own failsafe change the mode (PX4 has the vehicle; not a pilot)."""
    vision_tracking_lost: bool = False
    """The vision bridge lost the vehicle's rigid body (it sends PX4 nothing meanwhile)."""
    vision_reason: str = ""
    """The bridge's reason, for the decision."""
    manipulating: bool = False
    """The arm is out of its stowed pose while flying (a manipulation phase)."""
    hold_target_ned_m: tuple[float, float, float] | None = None
    loop_stalled: bool = False
    """The loop-stall watchdog's latch: it saw a stall that has not been acknowledged."""
    last_loop_beat_s: float | None = None
    operator_abort: bool = False
    on_bench: bool = False
    """The vehicle is on a bench (never flying, whatever telemetry says)."""
    expected_servos: Sequence[str] = EXPECTED_SERVO_ROLES
    allowed_modes: frozenset[FlightMode] | None = None
    """Piloted flight: the modes the pilot may fly in (None: not piloted, or not judged yet —
    before the pilot's vehicle is ready). An armed vehicle in another mode is ``mode_not_allowed``."""

    @property
    def flying(self) -> bool:
        v = self.vehicle
        return not self.on_bench and v is not None and v.armed and v.in_air


class TrackingStatus(Protocol):
    """What the rules read of the mocap bridge's status (``tiltx_mission.mocap.bridge.BridgeStatus``)."""

    @property
    def state(self) -> str: ...
    @property
    def reason(self) -> str: ...


def vision_inputs(status: TrackingStatus | None) -> tuple[bool, str]:
    """The mocap bridge's status (the vehicle's external-vision part; None: no bridge) as
    ``(vision_tracking_lost, vision_reason)`` of :class:`SafetyInputs`: lost once it tracked the
    vehicle and stopped."""
    if status is None or status.state != "lost":
        return False, ""
    return True, status.reason


@dataclass
class _RuleState:
    pending_since_s: float | None = None
    debounce_s: float = 0.0  # of the condition pending (the rule's debounce for its reason)
    clear_since_s: float | None = None
    latched: bool = False
    fired_at_s: float | None = None
    reason: str = ""
    vehicle_action: VehicleAction | None = None
    delivered: bool = False


@dataclass
class _Tracker:
    """First time a sub-condition was seen (for 'offline for X s')."""

    since: dict[str, float] = field(default_factory=dict)

    def age(self, key: str, present: bool, now: float) -> float | None:
        if not present:
            self.since.pop(key, None)
            return None
        start = self.since.setdefault(key, now)
        return now - start


class SafetyMonitor:
    """``SafetyMonitor(policy, hold_tolerance_m=..., min_battery_percent=...)``; call
    :meth:`evaluate` every tick with fresh inputs. The two keyword values are the mission's
    vehicle settings, used where the policy leaves the threshold unset."""

    def __init__(
        self,
        policy: FailsafePolicy | None = None,
        *,
        hold_tolerance_m: float | None = None,
        min_battery_percent: float | None = None,
        piloted: bool = False,
    ) -> None:
        self.policy = policy or FailsafePolicy()
        self.piloted = piloted
        """Piloted flight: no decision ever has a vehicle action (the pilot has the vehicle)."""
        self.drift_tolerance_m = self.policy.drift_tolerance_m or hold_tolerance_m or DEFAULT_DRIFT_TOLERANCE_M
        pct = self.policy.battery_min_percent
        if pct is None:
            pct = min_battery_percent if min_battery_percent is not None else DEFAULT_MIN_BATTERY_PERCENT
        self.battery_min_fraction = pct / 100.0
        self._lock = threading.Lock()
        self.reset()

    def reset(self) -> None:
        """Forget every latch and what was commanded (a new run)."""
        self._rules: dict[Rule, _RuleState] = {r: _RuleState() for r in Rule}
        self._offline = _Tracker()
        self.arm_commanded = False
        """retract_arm (or stop_arm) was issued."""
        self.vehicle_commanded: VehicleAction | None = None
        """The most severe vehicle action issued in this run (kept until :meth:`reset`)."""
        self.pilot_has_control = False
        self.px4_has_control = False
        """PX4's own failsafe took the vehicle: it is not commanded again (and no pilot did it)."""
        self.cleared: list[str] = []
        """Rules that cleared in the last evaluation."""

    # ------------------------------------------------------------------ state
    @property
    def active(self) -> list[str]:
        """Latched rules, in rule order."""
        return [r.value for r in RULE_ORDER if self._rules[r].latched]

    def is_active(self, rule: str) -> bool:
        return self._rules[Rule(rule)].latched

    # ------------------------------------------------------------------ conditions
    def _conditions(self, i: SafetyInputs) -> dict[Rule, tuple[str | None, float]]:
        """Each rule's raw condition now: (reason or None, debounce seconds)."""
        p = self.policy
        now = i.now_s
        out: dict[Rule, tuple[str | None, float]] = {}

        # pilot takeover: explicit flag (no debounce) or a mode mismatch (debounced)
        reason = None
        debounce = 0.0
        if i.px4_failsafe and not self._rules[Rule.pilot_takeover].latched:
            pass  # PX4's own mode: the px4_failsafe rule's, not a pilot's
        elif i.mode_changed_externally:
            reason = "flight mode changed outside the supervisor" + (
                f" (now {i.vehicle.flight_mode.value})" if i.vehicle is not None else ""
            )
        elif (
            i.expected_modes is not None
            and i.vehicle is not None
            and i.link_ok
            and i.vehicle.flight_mode not in i.expected_modes
        ):
            reason = (
                f"flight mode {i.vehicle.flight_mode.value}, expected "
                f"{' or '.join(sorted(m.value for m in i.expected_modes))}: the pilot (or PX4) took over"
            )
            debounce = p.takeover_debounce_s
        out[Rule.pilot_takeover] = (reason, debounce)

        reason = None
        if i.px4_failsafe:
            mode = i.vehicle.flight_mode.value if i.vehicle is not None else "?"
            reason = f"PX4's own failsafe took the vehicle (now {mode})"
        out[Rule.px4_failsafe] = (reason, 0.0)

        # link loss
        reason = None
        if i.vehicle_rx_s is not None:
            age = now - i.vehicle_rx_s
            if not i.link_ok:
                reason = "vehicle link down (MAVSDK disconnected)"
            elif age > p.link_loss_timeout_s:
                reason = f"no vehicle telemetry for {age:.1f} s (limit {p.link_loss_timeout_s:g} s)"
        out[Rule.link_loss] = (reason, 0.0)

        # loop stall
        reason = None
        if i.loop_stalled:
            reason = "supervisor event loop stalled (watchdog)"
        elif i.last_loop_beat_s is not None and now - i.last_loop_beat_s > p.loop_stall_timeout_s:
            reason = f"supervisor loop did not beat for {now - i.last_loop_beat_s:.2f} s"
        out[Rule.loop_stall] = (reason, 0.0)

        out[Rule.operator_abort] = ("operator abort" if i.operator_abort else None, 0.0)

        # servo fault: reported faults at once, missing/offline after a timeout
        reason = None
        m = i.manipulator
        if m is not None:
            problems: list[str] = []
            if m.fault and m.fault_kind != "tracking":  # a tracking trip is the tracking_error rule's
                problems.append(f"manipulator fault: {m.fault}")
            if m.status == MoveStatus.fault and not m.fault:
                problems.append("manipulator in fault state")
            listed = {s.role: s for s in m.servos}
            for role in i.expected_servos:
                s = listed.get(role)
                if s is not None and s.hardware_error:
                    problems.append(f"servo {role} hardware error 0x{s.hardware_error:02x}")
                off = s is None or not s.online
                off_for = self._offline.age(role, off and bool(m.servos), now)
                if off_for is not None and off_for >= p.servo_missing_timeout_s:
                    problems.append(f"servo {role} {'missing' if s is None else 'offline'} for {off_for:.1f} s")
            if i.manipulator_rx_s is not None and now - i.manipulator_rx_s > p.servo_missing_timeout_s:
                problems.append(f"no manipulator state for {now - i.manipulator_rx_s:.1f} s")
            reason = "; ".join(problems) or None
        out[Rule.servo_fault] = (reason, 0.0)

        # tracking error while the arm is driven
        reason = None
        debounce = p.tracking_error_debounce_s
        if m is not None and m.fault_kind == "tracking":
            reason = f"the controller stopped the arm: {m.fault}"  # its own hard limit, no debounce
            debounce = 0.0
        elif (
            m is not None
            and m.tracking_error_rad is not None
            and m.status in (MoveStatus.moving, MoveStatus.holding)
            and math.degrees(m.tracking_error_rad) > p.tracking_error_max_deg
        ):
            reason = f"tracking error {math.degrees(m.tracking_error_rad):.1f} deg > {p.tracking_error_max_deg:g} deg"
        out[Rule.tracking_error] = (reason, debounce)

        # drift from the hold target while manipulating
        reason = None
        v = i.vehicle
        if i.manipulating and i.hold_target_ned_m is not None and v is not None and v.position_ned_m is not None:
            d = math.dist(v.position_ned_m, i.hold_target_ned_m)
            if d > self.drift_tolerance_m:
                reason = f"vehicle {d:.2f} m from the hold target while manipulating (tolerance {self.drift_tolerance_m:g} m)"
        out[Rule.drift] = (reason, p.drift_debounce_s)

        # positioning lost while manipulating: the mocap's tracking, or PX4's estimate
        reason = None
        if i.manipulating:
            lost = []
            if i.vision_tracking_lost:
                lost.append("motion capture lost the vehicle" + (f" ({i.vision_reason})" if i.vision_reason else ""))
            # PX4 stopped reporting a position while its heartbeats go on (a position goes stale
            # 1.5 s after the last one: a link that drops makes the heartbeat at least that old)
            fresh = i.vehicle_rx_s is not None and now - i.vehicle_rx_s < POSITION_LOST_HEARTBEAT_MAX_S
            if v is not None and i.link_ok and fresh and v.position_ned_m is None:
                lost.append("PX4 has no local position estimate")
            reason = "; ".join(lost) or None
        out[Rule.positioning_lost] = (reason, p.positioning_lost_debounce_s)

        # battery
        reason = None
        if v is not None and v.battery_remaining is not None and v.battery_remaining < self.battery_min_fraction:
            reason = f"battery {v.battery_remaining * 100:.0f} % < {self.battery_min_fraction * 100:g} %"
        out[Rule.battery_low] = (reason, p.battery_debounce_s)

        # piloted flight: the pilot's mode must stay one the mission allows
        reason = None
        allowed = i.allowed_modes
        if allowed is not None and v is not None and i.link_ok and v.armed and not i.on_bench:
            reason = (
                None
                if v.flight_mode in allowed
                else f"flight mode {v.flight_mode.value}, the mission allows "
                f"{' or '.join(sorted(m.value for m in allowed))}: the pilot (or PX4) left the piloted mode"
            )
        out[Rule.mode_not_allowed] = (reason, p.takeover_debounce_s)
        return out

    # ------------------------------------------------------------------ evaluation
    def evaluate(self, inputs: SafetyInputs) -> list[SafetyDecision]:
        """New decisions for this snapshot (usually none). Updates latches and
        :attr:`cleared`."""
        with self._lock:
            return self._evaluate(inputs)

    def _evaluate(self, i: SafetyInputs) -> list[SafetyDecision]:
        now = i.now_s
        self.cleared = []
        firing: list[Rule] = []
        for rule, (reason, debounce) in self._conditions(i).items():
            st = self._rules[rule]
            if reason is not None:
                st.clear_since_s = None
                if st.pending_since_s is None:
                    st.pending_since_s = now
                st.debounce_s = debounce
                st.reason = reason
                if (
                    not st.latched and now - st.pending_since_s >= debounce - 1e-9
                ):  # (at next_due_s, whatever the rounding)
                    firing.append(rule)
            else:
                st.pending_since_s = None
                if st.latched and rule not in (Rule.pilot_takeover, Rule.px4_failsafe):
                    if st.clear_since_s is None:
                        st.clear_since_s = now
                    if now - st.clear_since_s >= self.policy.clear_after_s:
                        st.latched = False
                        st.clear_since_s = None
                        self.cleared.append(rule.value)

        def order(rule: Rule) -> tuple[int, int, int]:
            va = self.policy.vehicle_action(rule)
            return (0 if rule in BLOCKING_RULES else 1, -SEVERITY[va] if va else 0, RULE_ORDER.index(rule))

        decisions = [self._fire(rule, i) for rule in sorted(firing, key=order)]
        deferred = self._deliver_deferred(i)
        if deferred is not None:
            decisions.append(deferred)
        if not any(self._rules[r].latched for r in Rule):
            # everything cleared: the next fault retracts the arm again. The vehicle action stays:
            # the vehicle is still doing it (a battery reading that recovers under less load must
            # not let a later, milder rule turn an RTL into a hold).
            self.arm_commanded = False
        return decisions

    def next_due_s(self) -> float | None:
        """The clock time at which a pending condition's debounce ends (the earliest, of the rules
        not latched), or None: evaluating then, not at the next period, decides it on time (the
        supervisor's loop wakes for it)."""
        with self._lock:
            due = [
                st.pending_since_s + st.debounce_s
                for st in self._rules.values()
                if st.pending_since_s is not None and not st.latched
            ]
        return min(due) if due else None

    def _can_command_vehicle(self, i: SafetyInputs) -> bool:
        return (
            not self.piloted
            and i.flying
            and not self.pilot_has_control
            and not self.px4_has_control
            and not self._rules[Rule.link_loss].latched
            and not self._rules[Rule.pilot_takeover].latched
        )

    def _arm_action(self, i: SafetyInputs) -> list[SafetyAction]:
        if self.arm_commanded:
            return []
        if i.manipulator is not None and i.manipulator.stowed:
            return []  # nothing to do now; a later rule retracts if the arm leaves its stow
        self.arm_commanded = True
        return [SafetyAction.retract_arm if self.policy.retract_arm_first else SafetyAction.stop_arm]

    def _vehicle_action(self, action: VehicleAction | None, i: SafetyInputs) -> list[SafetyAction]:
        if action is None or not self._can_command_vehicle(i):
            return []
        if self.vehicle_commanded is not None and SEVERITY[action] <= SEVERITY[self.vehicle_commanded]:
            return []
        self.vehicle_commanded = action
        return [SafetyAction(action.value)]

    def _fire(self, rule: Rule, i: SafetyInputs) -> SafetyDecision:
        st = self._rules[rule]
        st.latched = True
        st.fired_at_s = i.now_s
        if rule is Rule.pilot_takeover:
            self.pilot_has_control = True
        if rule is Rule.px4_failsafe:
            self.px4_has_control = True
        st.vehicle_action = self.policy.vehicle_action(rule)
        arm = self._arm_action(i)
        vehicle = self._vehicle_action(st.vehicle_action, i)
        st.delivered = st.vehicle_action is None or bool(vehicle) or self._superseded(st.vehicle_action)
        reason = st.reason
        if st.vehicle_action is not None and not vehicle:
            reason += "; " + self._why_no_vehicle_action(st.vehicle_action, i)
        actions = [*arm, *vehicle] if self.policy.retract_arm_first else [*vehicle, *arm]
        return SafetyDecision(
            t_s=i.now_s, rule=rule.value, reason=reason, actions=actions, severity=RULE_SEVERITY[rule]
        )

    def _superseded(self, action: VehicleAction) -> bool:
        return self.vehicle_commanded is not None and SEVERITY[action] <= SEVERITY[self.vehicle_commanded]

    def _why_no_vehicle_action(self, action: VehicleAction, i: SafetyInputs) -> str:
        if self.piloted:
            return f"no {action.value}: piloted flight, the pilot has the vehicle (the arm retracts, the pilot lands)"
        if self.pilot_has_control:
            return f"no {action.value}: the pilot has the vehicle"
        if self.px4_has_control:
            return f"no {action.value}: PX4's own failsafe has the vehicle"
        if self._rules[Rule.link_loss].latched:
            return f"{action.value} deferred: vehicle link lost"
        if not i.flying:
            return f"no {action.value}: the vehicle is not flying"
        return f"no {action.value}: {self.vehicle_commanded.value if self.vehicle_commanded else '?'} already commanded"

    def _deliver_deferred(self, i: SafetyInputs) -> SafetyDecision | None:
        """A latched rule whose vehicle action could not be sent (link lost) gets it now."""
        if not self._can_command_vehicle(i):
            return None
        pending = [
            r
            for r in RULE_ORDER
            if self._rules[r].latched and not self._rules[r].delivered and self._rules[r].vehicle_action is not None
        ]
        if not pending:
            return None
        rule = max(pending, key=lambda r: (SEVERITY[self._rules[r].vehicle_action], -RULE_ORDER.index(r)))  # type: ignore[index]
        for r in pending:
            self._rules[r].delivered = True
        vehicle = self._vehicle_action(self._rules[rule].vehicle_action, i)
        if not vehicle:
            return None
        return SafetyDecision(
            t_s=i.now_s,
            rule=rule.value,
            reason=f"{self._rules[rule].reason} (deferred vehicle action, the vehicle can be commanded again)",
            actions=vehicle,
            severity=RULE_SEVERITY[rule],
        )

    # ------------------------------------------------------------------ from the watchdog thread
    def note_loop_stall(
        self, now_s: float, stalled_for_s: float, flying: bool, *, arm_stowed: bool = False
    ) -> SafetyDecision | None:
        """Called from the watchdog thread while the loop is blocked: latch ``loop_stall`` and
        return its decision (None if already latched). The supervisor's stall callback executes it
        without the loop (a direct retract on the servo bus) and logs it."""
        with self._lock:
            st = self._rules[Rule.loop_stall]
            if st.latched:
                return None
            st.reason = f"supervisor event loop blocked for {stalled_for_s:.2f} s (watchdog)"
            st.pending_since_s = now_s
            st.clear_since_s = None
            snapshot = SafetyInputs(
                now_s=now_s,
                vehicle=VehicleState(t_s=now_s, armed=flying, in_air=flying),
                manipulator=ManipulatorState(t_s=now_s, stowed=arm_stowed) if arm_stowed else None,
                on_bench=not flying,
            )
            return self._fire(Rule.loop_stall, snapshot)
