"""What the dashboard knows, apart from how it is drawn: the latest state parts with the local
time each arrived, the link status, the log of events/safety decisions/link changes, and the
checks that decide what is shown as bad.

Staleness: each part (vehicle, manipulator, mission) is *stale* when it has not been refreshed for
``stale_after_s`` seconds of the dashboard's own clock (not the supervisor's ``t_s``, which may be
scaled simulated time). The supervisor is expected to publish every part at least once a second.
All times here come from the injected ``clock`` so tests and snapshots are deterministic.

The end of the run: a :class:`~tiltx_mission.messages.RunEnded` (the supervisor's last message)
sets :attr:`DashboardModel.run_ended`; the link closing after it (``LinkStatus(ended=True)``) is
not a loss. Once ended, nothing is stale: the panels show the run's final state.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from tiltx_mission.link.source import LinkStatus, Role
from tiltx_mission.messages import (
    CommandReply,
    EventLevel,
    EventMsg,
    HelloMsg,
    ManipulatorState,
    MissionProgress,
    PilotGuidance,
    RunEnded,
    SafetyMsg,
    ServoState,
    StateMsg,
    VehicleState,
)

PARTS = ("vehicle", "manipulator", "mission")

HW_ERROR_BITS = {0: "volt", 2: "heat", 3: "enc", 4: "shock", 5: "load"}
"""Dynamixel Hardware Error Status (register 70) bits, short names for the servo table."""

SERVO_TEMP_WARN_C = 60.0
SERVO_TEMP_BAD_C = 70.0  # XL330 Temperature Limit default
SERVO_VOLT_RANGE_V = (3.7, 6.0)  # XL330 operating range
BATTERY_WARN = 0.30
BATTERY_BAD = 0.20


def hardware_error_names(bits: int) -> list[str]:
    names = [name for bit, name in HW_ERROR_BITS.items() if bits & (1 << bit)]
    other = bits & ~sum(1 << b for b in HW_ERROR_BITS)
    if other:
        names.append(f"0x{other:02x}")
    return names


def servo_problems(s: ServoState, current_limit_a: float | None = None) -> dict[str, str]:
    """Field → severity ('bad' or 'warn') for what is wrong with one servo."""
    out: dict[str, str] = {}
    if not s.online:
        out["online"] = "bad"
    if s.hardware_error or s.alert:
        out["error"] = "bad"
    if s.temperature_c is not None:
        if s.temperature_c >= SERVO_TEMP_BAD_C:
            out["temperature"] = "bad"
        elif s.temperature_c >= SERVO_TEMP_WARN_C:
            out["temperature"] = "warn"
    if s.voltage_v is not None and not (SERVO_VOLT_RANGE_V[0] <= s.voltage_v <= SERVO_VOLT_RANGE_V[1]):
        out["voltage"] = "bad"
    if current_limit_a is not None and s.current_a is not None and abs(s.current_a) >= 0.9 * current_limit_a:
        out["current"] = "warn"
    return out


@dataclass(frozen=True)
class LogLine:
    """One line of the dashboard's log: an event, a safety decision, a link change or a reply."""

    kind: str  # event, safety, link, command
    level: EventLevel
    t_s: float | None
    source: str
    text: str


class DashboardModel:
    def __init__(self, clock: Callable[[], float], stale_after_s: float = 2.0, max_log: int = 1000) -> None:
        self.clock = clock
        self.stale_after_s = stale_after_s
        self.vehicle: VehicleState | None = None
        self.manipulator: ManipulatorState | None = None
        self.mission: MissionProgress | None = None
        self.guidance: PilotGuidance | None = None  # piloted flight: what the pilot is told
        self.received_at: dict[str, float | None] = dict.fromkeys(PARTS)
        self.connected = False
        self.ever_connected = False
        self.role: Role | None = None
        self.hello: HelloMsg | None = None
        self.link_reason = "connecting"
        self.link_attempts = 0
        self.lost_at: float | None = None
        self.last_rx_at: float | None = None
        self.last_reply: CommandReply | None = None
        self.log: deque[LogLine] = deque(maxlen=max_log)
        self._seen: deque[tuple[object, ...]] = deque(maxlen=2000)
        self._seen_set: set[tuple[object, ...]] = set()
        self.log_serial = 0  # bumps with every line appended (widgets compare it)
        self.run_ended: RunEnded | None = None

    # ------------------------------------------------------------------ input
    def apply(self, item: object) -> None:
        now = self.clock()
        if isinstance(item, LinkStatus):
            self._apply_status(item, now)
            return
        self.last_rx_at = now
        if isinstance(item, StateMsg):
            for part in PARTS:
                value = getattr(item, part)
                if value is not None:
                    setattr(self, part, value)
                    self.received_at[part] = now
            if item.guidance is not None:
                self.guidance = item.guidance
        elif isinstance(item, EventMsg):
            e = item.event
            if self._first_time(("event", e.t_s, e.source, e.kind, e.message)):
                self._append(LogLine("event", e.level, e.t_s, e.source, e.message))
        elif isinstance(item, SafetyMsg):
            d = item.decision
            if self._first_time(("safety", d.t_s, d.rule, d.reason)):
                actions = ", ".join(a.value for a in d.actions) or "none"
                self._append(LogLine("safety", d.severity, d.t_s, "safety", f"{d.rule}: {d.reason} → {actions}"))
        elif isinstance(item, HelloMsg):
            self.hello = item
            self.role = item.role
        elif isinstance(item, RunEnded):
            self.run_ended = item
            level = EventLevel.info if item.outcome == "completed" else EventLevel.warning
            self._append(LogLine("link", level, item.t_s, "supervisor", ended_text(item)))

    def _apply_status(self, st: LinkStatus, now: float) -> None:
        self.link_attempts = st.attempt
        if st.connected:
            was = self.connected
            self.connected = True
            self.ever_connected = True
            self.role = st.role
            self.link_reason = ""
            self.lost_at = None
            if not was:
                self._append(LogLine("link", EventLevel.info, None, "link", f"link up ({st.role or '?'})"))
        elif st.ended or self.run_ended is not None:
            # the supervisor closed the link because the run is over: not a loss
            if self.run_ended is None:
                self.run_ended = RunEnded(outcome="unknown", reason=st.reason)
            if self.connected:
                self._append(LogLine("link", EventLevel.info, None, "link", "link closed by the supervisor (run over)"))
            self.connected = False
            self.link_reason = st.reason
        else:
            if self.connected or self.lost_at is None:
                self.lost_at = now
            if self.connected or st.reason != self.link_reason:
                self._append(LogLine("link", EventLevel.warning, None, "link", f"link down: {st.reason}"))
            self.connected = False
            self.link_reason = st.reason

    def note_reply(self, command: str, reply: CommandReply | None, error: str | None = None) -> None:
        self.last_reply = reply
        if reply is not None:
            verdict = "accepted" if reply.accepted else "REFUSED"
            text = f"{command} {verdict}" + (f": {reply.reason}" if reply.reason else "")
            level = EventLevel.info if reply.accepted else EventLevel.warning
        else:
            text, level = f"{command} not delivered: {error}", EventLevel.error
        self._append(LogLine("command", level, None, "operator", text))

    def note(self, text: str, level: EventLevel = EventLevel.info) -> None:
        self._append(LogLine("command", level, None, "operator", text))

    def _first_time(self, key: tuple[object, ...]) -> bool:
        # The server resends its backlog after a reconnect: show each event once.
        if key in self._seen_set:
            return False
        if len(self._seen) == self._seen.maxlen:
            self._seen_set.discard(self._seen[0])
        self._seen.append(key)
        self._seen_set.add(key)
        return True

    def _append(self, line: LogLine) -> None:
        self.log.append(line)
        self.log_serial += 1

    # ------------------------------------------------------------------ derived
    def age(self, part: str) -> float | None:
        at = self.received_at[part]
        return None if at is None else max(0.0, self.clock() - at)

    @property
    def ended(self) -> bool:
        return self.run_ended is not None

    def stale(self, part: str) -> bool:
        if self.run_ended is not None:
            return False  # the final state: it will not be refreshed, and it is not out of date
        a = self.age(part)
        return a is not None and (a > self.stale_after_s or not self.connected)

    def link_age(self) -> float | None:
        return None if self.last_rx_at is None else max(0.0, self.clock() - self.last_rx_at)

    def down_for(self) -> float | None:
        return None if self.lost_at is None else max(0.0, self.clock() - self.lost_at)

    def hold_distance_m(self) -> float | None:
        m, v = self.mission, self.vehicle
        if m is None:
            return None
        if m.hold_distance_m is not None:
            return m.hold_distance_m
        if m.hold_target_ned_m is not None and v is not None and v.position_ned_m is not None:
            return math.dist(m.hold_target_ned_m, v.position_ned_m)
        return None

    @property
    def waiting_prompt(self) -> str | None:
        m = self.mission
        if m is None:
            return None
        if m.state.value == "waiting_confirm" or m.prompt:
            return m.prompt or "a step waits for confirmation"
        return None


def ended_text(e: RunEnded) -> str:
    """``mission ended: failsafe (exit 4): tracking_error: ...`` (the log line)."""
    code = "" if e.exit_code is None else f" (exit {e.exit_code})"
    return f"mission ended: {e.outcome}{code}" + (f": {e.reason}" if e.reason else "")
