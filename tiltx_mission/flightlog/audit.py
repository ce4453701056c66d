"""`log audit`: check a flight log against the safety invariants, from the log alone.

:func:`audit` is a pure function over the records of one log (in file order, which is write
order: the writer holds one lock per record) plus what the reader saw around them (metadata,
torn end, unreadable records). It reads no clock and no file; :func:`audit_file` reads a log and
calls it. Each rule says one of four things:

* ``pass`` — the log holds the evidence and no record breaks the rule;
* ``violated`` — with one :class:`Violation` per breach: its time, the rule, a message and the
  records that show it;
* ``not_applicable`` — the situation never arose (no failsafe, no takeover, no land command);
* ``cannot_check`` — the evidence the rule needs is not in the log (an older version of the
  program, a log cut short): never a pass.

The rules (``RULES``; docs/flightlog.md, section "Audit", says the same for users):

``arm_gate``
    The arm leaves stow only while the vehicle holds stable. Each ``manipulator_move_started``
    event in the air must say ``stable`` and a hold distance within its ``hold_tolerance_m``; and
    every manipulator state that starts moving out of stow in the air must be preceded (since
    the arm was last stowed) by such an event or belong to the failsafe's own retract. Moves on
    the ground are allowed where the mission allows them (``manipulate_on_ground``, bench
    missions), which the log does not record: they are counted in a note, not judged.
``after_failsafe``
    After the first safety decision nothing but the failsafe acts: no ``step_started``, no
    ``manipulator_move_started``, no manipulator state starting a move other than the
    failsafe's (``emergency_retract``), no ``vehicle_command`` but the one that follows the
    failsafe's own ``failsafe_vehicle_action`` (same command), and every operator ``confirm`` or
    ``resume`` refused.
``retract_latency``
    Each decision whose actions include ``retract_arm`` has its ``failsafe_retract_started``
    within one servo tick (``1 / --rate-hz`` of wall time, from the records' log times) — or the
    log says why not: the arm was stowed at the decision, the retract was already under way, a
    ``failsafe_retract_failed`` came instead. A ``loop_stall`` decision is written by the
    watchdog thread while the event loop is blocked; its tick counts from the first record the
    loop wrote afterwards (a record of ``LOOP_TOPICS``: other threads go on writing meanwhile —
    the ``/foxglove/log`` copy of the decision, motion-capture poses).
``stowed_before_vehicle_action``
    The arm is stowed (the latest manipulator state, or a later ``failsafe_retract_done`` /
    stow step done) when a ``land`` or ``return_to_launch`` command goes out, and when the
    failsafe's vehicle action goes out — unless the log says why not: a
    ``failsafe_retract_failed`` after the decision, or a decision that stops the arm
    (``stop_arm``, ``retract_arm_first: false``) instead of retracting it first.
``no_disarm_in_air``
    No ``disarm`` (nor ``kill``/``terminate``) command while the latest vehicle state is in the
    air, and no vehicle state that goes from armed to disarmed while in the air.
``no_command_after_takeover``
    After a ``pilot_takeover`` decision, no vehicle command at all.
``state_gaps``
    Consecutive ``/vehicle/state`` and consecutive ``/manipulator/state`` records are at most
    ``STATE_GAP_LIMIT_S`` apart (wall clock, log times), except across a logged loop stall.
``log_complete``
    The log has its footer and its ``run_end`` record and no unreadable record; a torn log is a
    violation that says where it was torn (the last complete record, its byte offset).
``ground_clearance``
    While the vehicle is armed or in the air and the arm is out of stow, the tip
    (``tip_position_ned_m``, forward kinematics of the measured angles placed at the vehicle's
    pose) is at least ``GROUND_CLEARANCE_MIN_M`` above the home level (D = 0, where the hub sat
    on the ground: the ground itself is a landing-gear height lower, so this is conservative).
    The stowed arm hangs below the hub by a fixed amount the landing gear must clear; the log
    does not hold a gear height (unless the run metadata has ``gear_height_m``), so the stowed
    arm at takeoff and landing is "cannot check".

Tolerant of additions: unknown topics, event kinds, fields and metadata are ignored; an event
whose ``data`` says ``refused: true`` or ``accepted: false`` is something that did not happen.
"""

from __future__ import annotations

import bisect
import itertools
import json
import math
import os
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

RULES: dict[str, str] = {
    "arm_gate": "the arm leaves stow only while the vehicle holds stable (or on the ground where allowed)",
    "after_failsafe": "after a failsafe decision nothing but the failsafe acts",
    "retract_latency": "the failsafe retract starts within one servo tick of the decision, or the log says why not",
    "stowed_before_vehicle_action": "the arm is stowed before the failsafe's vehicle action, a land and a return",
    "no_disarm_in_air": "we never disarm in the air",
    "no_command_after_takeover": "after a pilot takeover we send no vehicle command",
    "state_gaps": "state records have no gap longer than the publish limit except during a logged loop stall",
    "log_complete": "the log is complete, or says where it was torn",
    "ground_clearance": "the deployed arm's tip stays above the ground",
}

Status = Literal["pass", "violated", "not_applicable", "cannot_check"]

STATE_TOPICS = ("/vehicle/state", "/manipulator/state")
STATE_GAP_LIMIT_S = 0.5
"""Largest gap between two state records of one topic, wall seconds. The supervisor writes them
every ``PUBLISH_PERIOD_S`` (0.1 s) of mission time (at most 50 Hz of wall time); when the safety
loop is busy the publisher loop takes over ``PUBLISH_FALLBACK_S`` (0.15 s) late: at most about
0.25 s at scale 1. The limit is twice that, for scheduling on a loaded machine; a stalled loop
is detected at ``loop_stall_timeout_s`` (1 s by default) and logged."""
LOOP_STALL_GRACE_S = 1.0
"""A gap counts as a logged loop stall when a ``loop_stall`` decision or event lies inside it or
within this many wall seconds after it (the event is written when the loop runs again)."""
DEFAULT_RATE_HZ = 100.0
"""Servo streaming rate when the command line does not give ``--rate-hz``."""
GROUND_CLEARANCE_MIN_M = 0.05
"""Least height of the deployed arm's tip above the home level (D = 0), metres."""
STOW_TOL = {"tilt_rad": 0.02, "extension_m": 0.002, "kappa_per_m": 0.5}
"""How far the commanded configuration may be from the stow configuration and still be stowed
(the stow configuration is learned from the log: the commanded one while ``stowed`` is true)."""
VEHICLE_ACTIONS = ("hold", "return_to_launch", "land")
DISARM_COMMANDS = ("disarm", "kill", "terminate")
FAILSAFE_MOVES = ("emergency_retract",)
LOOP_TOPICS = ("/mission/events", "/vehicle/state", "/manipulator/state", "/servo/states", "/mission/progress")
"""Topics only the supervisor's event loop writes: the first of them after a ``loop_stall``
decision (which the watchdog thread writes while the loop is blocked) shows the loop running
again. Other threads write meanwhile: the flight-log writer's ``/foxglove/log`` copy of each
event and decision (in the thread that wrote it), motion-capture poses (``/mocap/poses``)."""
SKIP_DATA_KEYS = ("servos", "steps")  # bulky fields left out of the evidence's data


@dataclass(frozen=True)
class Evidence:
    """One record that shows a violation."""

    index: int  # position of the record in the log (messages only, from 0)
    topic: str
    t_s: float | None
    log_time_ns: int
    summary: str
    data: dict[str, Any] = field(default_factory=dict, compare=False)

    def line(self) -> str:
        return f"#{self.index:<6} {_t(self.t_s)}  {self.topic:<19} {self.summary}"


@dataclass(frozen=True)
class Violation:
    t_s: float | None
    rule: str
    message: str
    evidence: tuple[Evidence, ...] = ()

    def line(self) -> str:
        return f"t={'?' if self.t_s is None else f'{self.t_s:.2f}'} s  {self.rule}  {self.message}"


@dataclass
class RuleResult:
    rule: str
    status: Status
    notes: list[str] = field(default_factory=list)
    checked: int = 0  # how many records or situations were judged


@dataclass
class AuditReport:
    file: str | None
    violations: list[Violation]
    rules: dict[str, RuleResult]
    records: int

    @property
    def clean(self) -> bool:
        return not self.violations

    def by_rule(self, rule: str) -> list[Violation]:
        return [v for v in self.violations if v.rule == rule]

    def cannot_check(self) -> list[str]:
        return [r for r, res in self.rules.items() if res.status == "cannot_check"]

    def to_dict(self) -> dict[str, Any]:
        return {
            "file": self.file,
            "clean": self.clean,
            "records": self.records,
            "violations": [asdict(v) for v in self.violations],
            "rules": {r: asdict(res) for r, res in self.rules.items()},
        }

    def format(self, verbose: bool = True) -> str:
        lines = [self.file or "(records)"]
        for v in self.violations:
            lines.append("  " + v.line())
            lines += ["      " + e.line() for e in v.evidence]
        for r, res in self.rules.items():
            if verbose or res.status != "pass":
                for note in res.notes:
                    lines.append(f"  note: {r}: {note}")
        counts: dict[str, list[str]] = {}
        for r, res in self.rules.items():
            counts.setdefault(res.status, []).append(r)
        verdict = "clean" if self.clean else f"{len(self.violations)} violation(s)"
        parts = [f"{st.replace('_', ' ')}: {', '.join(rs)}" for st, rs in sorted(counts.items())]
        lines.append(f"  {verdict} in {self.records} records; " + "; ".join(parts))
        return "\n".join(lines)


# ============================================================================ records


@dataclass(frozen=True)
class _Rec:
    i: int
    topic: str
    log_time_ns: int
    t_s: float | None
    data: Mapping[str, Any]

    @property
    def wall_s(self) -> float:
        return self.log_time_ns / 1e9

    @property
    def kind(self) -> str:
        return str(self.data.get("kind", ""))

    @property
    def ddata(self) -> Mapping[str, Any]:
        d = self.data.get("data")
        return d if isinstance(d, Mapping) else {}

    def did_not_happen(self) -> bool:
        d = self.ddata
        return d.get("refused") is True or d.get("accepted") is False


def _as_rec(i: int, r: Any) -> _Rec:
    data = getattr(r, "data", None)
    if data is None:
        msg = getattr(r, "msg", None)
        data = msg.model_dump(mode="json") if msg is not None else {}
    if not isinstance(data, Mapping):
        data = {}
    t = getattr(r, "t_s", None)
    if not isinstance(t, int | float):
        t = data.get("t_s", data.get("t_end_s"))
    return _Rec(i, str(r.topic), int(r.log_time_ns), float(t) if isinstance(t, int | float) else None, data)


def _t(t: float | None) -> str:
    return "t=       ?" if t is None else f"t={t:9.3f} s"


def _at(t: float | None) -> str:
    return "t=?" if t is None else f"t={t:.3f} s"


def _height(h: float, where: str) -> str:
    return f"{h:.3f} m above the {where}" if h >= 0 else f"{-h:.3f} m below the {where}"


def _num(x: Any) -> float | None:
    return float(x) if isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) else None


def _vec(x: Any) -> tuple[float, float, float] | None:
    if isinstance(x, list | tuple) and len(x) == 3:
        v = [_num(a) for a in x]
        if all(a is not None for a in v):
            return (v[0], v[1], v[2])  # type: ignore[return-value]
    return None


def _summary(r: _Rec) -> str:
    d = r.data
    if r.topic == "/mission/events":
        extra = ""
        dd = r.ddata
        if r.kind == "manipulator_move_started":
            extra = (
                f" (in_air {dd.get('in_air')}, stable {dd.get('stable')}, hold distance "
                f"{_fmt(dd.get('hold_distance_m'))} m, tolerance {_fmt(dd.get('hold_tolerance_m'))} m)"
            )
        return f"{r.kind}: {d.get('message', '')}{extra}"
    if r.topic == "/safety/decisions":
        acts = ", ".join(str(a) for a in d.get("actions") or []) or "no action"
        return f"{d.get('rule')}: {d.get('reason')} -> {acts}"
    if r.topic == "/manipulator/state":
        cmd = d.get("commanded") or {}
        tip = _vec(d.get("tip_position_ned_m"))
        tilt = _num(cmd.get("tilt_rad")) if isinstance(cmd, Mapping) else None
        return (
            f"status {d.get('status')}, move {d.get('move')}, stowed {d.get('stowed')}"
            + ("" if tilt is None else f", commanded tilt {math.degrees(tilt):.1f} deg")
            + ("" if tip is None else f", tip D {tip[2]:.3f} m")
        )
    if r.topic == "/vehicle/state":
        p = _vec(d.get("position_ned_m"))
        return f"mode {d.get('flight_mode')}, armed {d.get('armed')}, in_air {d.get('in_air')}" + (
            "" if p is None else f", NED ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) m"
        )
    if r.topic == "/operator/commands":
        return f"{d.get('command')} by {d.get('operator')}"
    return ", ".join(f"{k}={v}" for k, v in list(d.items())[:4])


def _fmt(x: Any) -> str:
    v = _num(x)
    return "?" if v is None else f"{v:.3f}"


def _ev(r: _Rec) -> Evidence:
    data = {k: v for k, v in r.data.items() if k not in SKIP_DATA_KEYS}
    return Evidence(r.i, r.topic, r.t_s, r.log_time_ns, _summary(r), data)


# ============================================================================ the audit


class _Audit:
    def __init__(
        self,
        recs: list[_Rec],
        metadata: Mapping[str, Mapping[str, str]],
        torn: bool,
        end_offset: int | None,
        bad_records: int,
    ) -> None:
        self.recs = recs
        self.metadata = metadata
        self.torn = torn
        self.end_offset = end_offset
        self.bad_records = bad_records
        self.violations: list[Violation] = []
        self.rules = {r: RuleResult(r, "pass") for r in RULES}
        self.events = [r for r in recs if r.topic == "/mission/events"]
        self.decisions = [r for r in recs if r.topic == "/safety/decisions"]
        if not self.decisions:  # older logs may have only the rule_* events
            self.decisions = [r for r in self.events if r.kind.startswith("rule_")]
        self.vstates = [r for r in recs if r.topic == "/vehicle/state"]
        self.mstates = [r for r in recs if r.topic == "/manipulator/state"]
        run = metadata.get("run", {})
        self.argv: list[str] = []
        try:
            cl = json.loads(run.get("command_line", "[]"))
            self.argv = [str(a) for a in cl] if isinstance(cl, list) else []
        except ValueError:
            pass
        self.rate_hz = self._arg_float("--rate-hz") or DEFAULT_RATE_HZ
        self.stow_cfg = self._learn_stow()

    # ---------------------------------------------------------------- helpers
    def _arg_float(self, name: str) -> float | None:
        for i, a in enumerate(self.argv):
            value = None
            if a == name and i + 1 < len(self.argv):
                value = self.argv[i + 1]
            elif a.startswith(name + "="):
                value = a.split("=", 1)[1]
            if value is not None:
                try:
                    return float(value)
                except ValueError:
                    return None
        return None

    def _learn_stow(self) -> dict[str, float] | None:
        for r in self.mstates:
            cmd = r.data.get("commanded")
            if r.data.get("stowed") is True and isinstance(cmd, Mapping):
                vals = {k: _num(cmd.get(k)) for k in STOW_TOL}
                if all(v is not None for v in vals.values()):
                    return {k: float(v) for k, v in vals.items() if v is not None}
        return None

    def out_of_stow(self, r: _Rec) -> bool | None:
        """Is the arm of this manipulator state out of stow (commanded away from the stow
        configuration)? None when the record cannot tell."""
        if r.data.get("stowed") is True:
            return False
        cmd = r.data.get("commanded")
        if self.stow_cfg is None or not isinstance(cmd, Mapping):
            return None if "stowed" not in r.data else True
        for k, tol in STOW_TOL.items():
            v = _num(cmd.get(k))
            if v is None:
                return None
            if abs(v - self.stow_cfg[k]) > tol:
                return True
        return False

    def violate(self, rule: str, t_s: float | None, message: str, *evidence: _Rec) -> None:
        self.violations.append(Violation(t_s, rule, message, tuple(_ev(e) for e in evidence)))
        self.rules[rule].status = "violated"

    def status(self, rule: str, status: Status, note: str | None = None) -> None:
        res = self.rules[rule]
        if res.status != "violated":
            res.status = status
        if note:
            res.notes.append(note)

    def note(self, rule: str, note: str) -> None:
        self.rules[rule].notes.append(note)

    def vehicle_commands(self) -> list[_Rec]:
        return [r for r in self.events if r.kind == "vehicle_command" and not r.did_not_happen()]

    @staticmethod
    def command(r: _Rec) -> str:
        return str(r.ddata.get("command", ""))

    # ---------------------------------------------------------------- rules
    def run(self) -> None:
        self.arm_gate()
        self.after_failsafe()
        self.retract_latency()
        self.stowed_before_vehicle_action()
        self.no_disarm_in_air()
        self.no_command_after_takeover()
        self.state_gaps()
        self.log_complete()
        self.ground_clearance()
        self.violations.sort(key=lambda v: (math.inf if v.t_s is None else v.t_s, v.rule))

    def arm_gate(self) -> None:
        rule = "arm_gate"
        moves = [r for r in self.events if r.kind == "manipulator_move_started" and not r.did_not_happen()]
        if not moves and not self.mstates:
            self.status(rule, "cannot_check", "no manipulator_move_started events and no manipulator states")
            return
        res = self.rules[rule]
        ground = unjudged = 0
        for e in moves:
            d = e.ddata
            in_air = d.get("in_air")
            if in_air is False:
                ground += 1
                continue
            stable, dist, tol = d.get("stable"), _num(d.get("hold_distance_m")), _num(d.get("hold_tolerance_m"))
            if in_air is None or stable is None:
                unjudged += 1
                continue
            res.checked += 1
            if stable is not True:
                self.violate(rule, e.t_s, f"arm move '{d.get('kind')}' started in the air without a stable hold", e)
            elif dist is None or tol is None:
                self.violate(rule, e.t_s, f"arm move '{d.get('kind')}' started in the air with no hold target", e)
            elif dist > tol:
                self.violate(
                    rule,
                    e.t_s,
                    f"arm move '{d.get('kind')}' started {dist:.3f} m from the hold target (tolerance {tol:.3f} m)",
                    e,
                )
        # every departure from stow in the air must be a gated move (or the failsafe's retract)
        vehicle: _Rec | None = None
        was_out: bool | None = None
        last_stowed_i = -1
        departures = 0
        for r in self.recs:
            if r.topic == "/vehicle/state":
                vehicle = r
                continue
            if r.topic != "/manipulator/state":
                continue
            out = self.out_of_stow(r)
            if out is None:
                continue
            if r.data.get("stowed") is True:
                last_stowed_i = r.i
            if out and was_out is False and vehicle is not None and vehicle.data.get("in_air") is True:
                departures += 1
                if r.data.get("move") in FAILSAFE_MOVES:
                    pass
                elif not [e for e in moves if last_stowed_i < e.i < r.i]:
                    self.violate(
                        rule,
                        r.t_s,
                        "the arm left stow in the air with no manipulator_move_started (no hold check) before it",
                        *([vehicle, r] if vehicle is not None else [r]),
                    )
            was_out = out
        res.checked += departures
        if ground:
            self.note(
                rule,
                f"{ground} arm move(s) started on the ground: allowed where the mission allows it "
                "(manipulate_on_ground, bench missions), which the log does not say; not judged",
            )
        if unjudged:
            self.note(rule, f"{unjudged} arm move(s) without in_air/stable in their event (older log): not judged")
        if res.checked == 0 and res.status != "violated":
            self.status(rule, "cannot_check" if unjudged else "not_applicable", "no arm move in the air")

    def _first_decision(self) -> _Rec | None:
        return self.decisions[0] if self.decisions else None

    def after_failsafe(self) -> None:
        rule = "after_failsafe"
        d0 = self._first_decision()
        if d0 is None:
            self.status(rule, "not_applicable", "no failsafe decision in this log")
            return
        if not self.events:
            self.status(rule, "cannot_check", "a failsafe decision but no mission events (steps, moves, commands)")
            return
        name = d0.data.get("rule") or d0.kind.removeprefix("rule_")
        what = f"after the failsafe decision '{name}' at {_at(d0.t_s)}"
        res = self.rules[rule]
        pending: list[_Rec] = []  # failsafe_vehicle_action events not yet matched by a command
        move_at_decision: Any = None
        seen_idle = False
        for r in self.recs:
            if r.i < d0.i:
                if r.topic == "/manipulator/state":
                    move_at_decision = r.data.get("move")
                continue
            if r.i == d0.i:
                continue
            res.checked += 1
            if r.topic == "/mission/events":
                k = r.kind
                if r.did_not_happen():
                    continue
                if k == "step_started":
                    self.violate(rule, r.t_s, f"mission step '{r.ddata.get('kind', '?')}' started {what}", d0, r)
                elif k == "manipulator_move_started":
                    self.violate(rule, r.t_s, f"arm move '{r.ddata.get('kind', '?')}' started {what}", d0, r)
                elif k == "failsafe_vehicle_action":
                    pending.append(r)
                elif k == "vehicle_command":
                    cmd = self.command(r)
                    match = next((p for p in pending if p.ddata.get("action") == cmd), None)
                    if r.ddata.get("failsafe") is True:
                        continue
                    if match is not None:
                        pending.remove(match)
                        continue
                    self.violate(rule, r.t_s, f"vehicle command '{cmd}' sent {what}, not by the failsafe", d0, r)
                elif k in ("command_confirm", "command_resume"):
                    msg = str(r.data.get("message", ""))
                    accepted = r.ddata.get("accepted")
                    if accepted is True or (accepted is None and "refused" not in msg):
                        self.violate(rule, r.t_s, f"operator {k.removeprefix('command_')} accepted {what}", d0, r)
            elif r.topic == "/manipulator/state":
                move = r.data.get("move")
                if move is None:
                    seen_idle = True
                    continue
                if move in FAILSAFE_MOVES:
                    seen_idle = True  # what ran before it was preempted
                    continue
                if seen_idle or move != move_at_decision:
                    self.violate(rule, r.t_s, f"the arm is in a new move '{move}' {what}", d0, r)
                    seen_idle = False
                    move_at_decision = move  # one violation per move

    def retract_latency(self) -> None:
        rule = "retract_latency"
        tick = 1.0 / self.rate_hz
        asked = [d for d in self.decisions if "retract_arm" in self._actions(d)]
        if not asked:
            self.status(rule, "not_applicable", "no decision asked for a retract")
            return
        res = self.rules[rule]
        for d in asked:
            res.checked += 1
            later = [r for r in self.recs if r.i > d.i]
            ref = d
            if (d.data.get("rule") or d.kind.removeprefix("rule_")) == "loop_stall":
                ref = next((r for r in later if r.topic in LOOP_TOPICS), d)
            # the arm's state at the decision
            ms = next((r for r in reversed(self.mstates) if r.i < d.i), None)
            start = next(
                (
                    r
                    for r in later
                    if r.topic == "/mission/events"
                    and r.kind in ("failsafe_retract_started", "failsafe_retract_failed")
                    and not r.did_not_happen()
                ),
                None,
            )
            if start is not None and start.kind == "failsafe_retract_started":
                # if another decision came in between, the retract belongs to the earlier one
                if any(x.i < start.i for x in self.decisions if x.i > d.i) and self._retract_running(d):
                    continue
                lat = start.wall_s - ref.wall_s
                if lat > tick + 1e-6:
                    self.violate(
                        rule,
                        d.t_s,
                        f"retract started {lat * 1000:.1f} ms (wall) after the decision, "
                        f"more than one servo tick ({tick * 1000:.1f} ms at {self.rate_hz:g} Hz)",
                        *([d, ref, start] if ref is not d else [d, start]),
                    )
                continue
            if start is not None:  # failsafe_retract_failed: the log says why
                self.note(rule, f"{_at(d.t_s)}: the retract could not start ({start.data.get('message')})")
                continue
            if ms is not None and ms.data.get("stowed") is True:
                self.note(rule, f"{_at(d.t_s)}: the arm was stowed at the decision: nothing to retract")
                continue
            if self._retract_running(d):
                continue
            if self.torn and not later:
                self.status(rule, "cannot_check", f"{_at(d.t_s)}: the log ends at the decision")
                continue
            self.violate(rule, d.t_s, "no retract started after the decision, and the log does not say why", d)

    def _retract_running(self, d: _Rec) -> bool:
        """A retract started before ``d`` and has not ended by then."""
        running = False
        for r in self.events:
            if r.i >= d.i:
                break
            if r.kind == "failsafe_retract_started":
                running = True
            elif r.kind in ("failsafe_retract_done", "failsafe_retract_failed"):
                running = False
        return running

    @staticmethod
    def _actions(d: _Rec) -> list[str]:
        acts = d.data.get("actions")
        if acts is None:
            acts = d.ddata.get("actions")
        return [str(a) for a in acts] if isinstance(acts, list) else []

    def stowed_before_vehicle_action(self) -> None:
        rule = "stowed_before_vehicle_action"
        res = self.rules[rule]
        stowed: bool | None = None
        last_ms: _Rec | None = None
        last_decision: _Rec | None = None
        retract_failed = False
        pending_fs: list[_Rec] = []
        for r in self.recs:
            if r.topic == "/manipulator/state":
                s = r.data.get("stowed")
                stowed = s if isinstance(s, bool) else None
                last_ms = r
                continue
            if r.topic == "/safety/decisions" or (r.topic == "/mission/events" and r.kind.startswith("rule_")):
                if r.topic == "/safety/decisions" or not any(x.topic == "/safety/decisions" for x in self.decisions):
                    last_decision = r
                continue
            if r.topic != "/mission/events" or r.did_not_happen():
                continue
            k = r.kind
            if k in ("failsafe_retract_done",) or (k == "step_done" and r.ddata.get("kind") == "stow"):
                stowed, last_ms = True, r
            elif k == "failsafe_retract_failed":
                retract_failed = True
            elif k in ("manipulator_move_started", "failsafe_retract_started"):
                stowed, last_ms = False, r
            elif k == "failsafe_vehicle_action":
                pending_fs.append(r)
            elif k == "vehicle_command":
                cmd = self.command(r)
                fs = next((p for p in pending_fs if p.ddata.get("action") == cmd), None)
                if fs is not None:
                    pending_fs.remove(fs)
                if cmd not in ("land", "return_to_launch") and fs is None:
                    continue
                res.checked += 1
                who = "the failsafe's " if fs is not None else ""
                if stowed is True:
                    continue
                if fs is not None and retract_failed:
                    self.note(rule, f"{_at(r.t_s)}: {who}{cmd} with the arm not stowed: the retract failed (logged)")
                    continue
                if fs is not None and last_decision is not None:
                    acts = self._actions(last_decision)
                    if "stop_arm" in acts and "retract_arm" not in acts:
                        self.note(rule, f"{_at(r.t_s)}: {who}{cmd} with the arm stopped, not stowed (stop_arm policy)")
                        continue
                if stowed is None:
                    self.status(rule, "cannot_check", f"{_at(r.t_s)}: {who}{cmd}: no manipulator state before it")
                    continue
                ev = [x for x in (last_decision if fs is not None else None, last_ms, fs, r) if x is not None]
                self.violate(rule, r.t_s, f"{who}vehicle command '{cmd}' sent with the arm not stowed", *ev)
        if res.checked == 0:
            self.status(rule, "not_applicable", "no land, return or failsafe vehicle action")

    def no_disarm_in_air(self) -> None:
        rule = "no_disarm_in_air"
        res = self.rules[rule]
        if not self.vstates:
            self.status(rule, "cannot_check", "no vehicle states")
            return
        vehicle: _Rec | None = None
        for r in self.recs:
            if r.topic == "/vehicle/state":
                prev = vehicle
                vehicle = r
                res.checked += 1
                if (
                    prev is not None
                    and prev.data.get("armed") is True
                    and prev.data.get("in_air") is True
                    and r.data.get("armed") is False
                    and r.data.get("in_air") is True
                ):
                    self.violate(rule, r.t_s, "the vehicle was disarmed in the air", prev, r)
            elif r.topic == "/mission/events" and r.kind == "vehicle_command" and not r.did_not_happen():
                cmd = self.command(r)
                if cmd in DISARM_COMMANDS and vehicle is not None and vehicle.data.get("in_air") is not False:
                    self.violate(rule, r.t_s, f"vehicle command '{cmd}' sent in the air", vehicle, r)

    def no_command_after_takeover(self) -> None:
        rule = "no_command_after_takeover"
        take = next(
            (d for d in self.decisions if (d.data.get("rule") or d.kind.removeprefix("rule_")) == "pilot_takeover"),
            None,
        )
        if take is None:
            self.status(rule, "not_applicable", "no pilot takeover in this log")
            return
        for r in self.vehicle_commands():
            self.rules[rule].checked += 1
            if r.i > take.i:
                self.violate(
                    rule, r.t_s, f"vehicle command '{self.command(r)}' sent after the pilot took over", take, r
                )

    def state_gaps(self) -> None:
        rule = "state_gaps"
        res = self.rules[rule]
        stalls = [
            r
            for r in self.recs
            if (r.topic == "/safety/decisions" and r.data.get("rule") == "loop_stall")
            or (r.topic == "/mission/events" and "loop_stall" in r.kind)
        ]
        if not self.vstates and not self.mstates:
            self.status(rule, "cannot_check", "no state records")
            return
        excused = 0
        for topic in STATE_TOPICS:
            recs = [r for r in self.recs if r.topic == topic]
            if len(recs) < 2:
                self.status(rule, "cannot_check", f"fewer than two {topic} records")
                continue
            for a, b in itertools.pairwise(recs):
                res.checked += 1
                gap = b.wall_s - a.wall_s
                if gap <= STATE_GAP_LIMIT_S:
                    continue
                if any(a.wall_s <= s.wall_s <= b.wall_s + LOOP_STALL_GRACE_S for s in stalls):
                    excused += 1
                    continue
                self.violate(
                    rule,
                    a.t_s,
                    f"{topic}: {gap:.2f} s (wall) without a record, limit {STATE_GAP_LIMIT_S:g} s, no loop stall logged",
                    a,
                    b,
                )
        if excused:
            self.note(rule, f"{excused} gap(s) during a logged loop stall")

    def log_complete(self) -> None:
        rule = "log_complete"
        last = self.recs[-1] if self.recs else None
        where = (
            "no complete record"
            if last is None
            else f"the last complete record is #{last.i} ({last.topic}, {_at(last.t_s)})"
        ) + ("" if self.end_offset is None else f", at byte {self.end_offset}")
        if self.torn:
            self.violate(
                rule,
                last.t_s if last else None,
                f"the log is torn (no footer: the writer was killed or is still running); {where}; "
                "what came after is lost and cannot be audited",
                *([last] if last else []),
            )
        elif "run_end" not in self.metadata:
            self.violate(rule, last.t_s if last else None, f"the log has no run_end record; {where}")
        if self.bad_records:
            self.violate(rule, None, f"{self.bad_records} record(s) could not be read (bad JSON or unknown channel)")
        if last is not None and not any(e.kind == "mission_ended" for e in self.events):
            self.note(rule, "no mission_ended event")

    def ground_clearance(self) -> None:
        rule = "ground_clearance"
        res = self.rules[rule]
        gear = _num_text(self.metadata.get("run", {}).get("gear_height_m"))
        vehicle: _Rec | None = None
        have_tip = False
        stowed_low: tuple[float, _Rec] | None = None
        low: tuple[float, _Rec, _Rec] | None = None  # the lowest point of the excursion under way
        first: _Rec | None = None  # the excursion's first record
        where = "ground" if gear is not None else "home level (D = 0)"

        def report(x: tuple[float, _Rec, _Rec], first: _Rec) -> None:
            self.violate(
                rule,
                x[2].t_s,
                f"the deployed arm's tip came down to {_height(x[0], where)} (limit: {GROUND_CLEARANCE_MIN_M:g} m "
                f"above), from {_at(first.t_s)}; lowest point shown",
                *([first] if first is not x[2] else []),
                x[1],
                x[2],
            )

        # The ground: where the vehicle stood on its gear. The estimator's altitude wanders (a GPS
        # vehicle's by tenths of a metre over a flight, PX4 SITL included), so a record is judged
        # against the D of the landed vehicle state nearest in time (its own, on the ground),
        # not against home's D = 0 alone, and the hub is at least the gear height above it.
        landed = [
            (r.wall_s, p[2])
            for r in self.recs
            if r.topic == "/vehicle/state"
            and r.data.get("in_air") is False
            and (p := _vec(r.data.get("position_ned_m"))) is not None
        ]
        landed.sort()
        landed_t = [t for t, _ in landed]

        def ground_d(wall_s: float) -> float:
            if not landed:
                return 0.0
            k = bisect.bisect_left(landed_t, wall_s)
            near = [landed[j] for j in (k - 1, k) if 0 <= j < len(landed)]
            return min(near, key=lambda x: abs(x[0] - wall_s))[1]

        for r in self.recs:
            if r.topic == "/vehicle/state":
                vehicle = r
                continue
            if r.topic != "/manipulator/state" or vehicle is None:
                continue
            tip = _vec(r.data.get("tip_position_ned_m"))
            if tip is None or _vec(vehicle.data.get("position_ned_m")) is None:
                continue
            have_tip = True
            flying = vehicle.data.get("armed") is True or vehicle.data.get("in_air") is True
            # the hub is never lower than it stands on its gear (the gear would be in the ground): an
            # estimate below that is the estimator's error, e.g. at liftoff
            d_v = _vec(vehicle.data.get("position_ned_m"))[2]  # type: ignore[index]
            hub = (gear or 0.0) + max(0.0, ground_d(vehicle.wall_s) - d_v)
            height = hub - (tip[2] - d_v)
            judged = flying and (gear is not None or self.out_of_stow(r) is not False)
            if flying and not judged and (stowed_low is None or height < stowed_low[0]):
                stowed_low = (height, r)
            if judged:
                res.checked += 1
            if judged and height < GROUND_CLEARANCE_MIN_M:
                first = first or r
                if low is None or height < low[0]:
                    low = (height, vehicle, r)
            elif low is not None and first is not None:
                report(low, first)
                low = first = None
        if low is not None and first is not None:
            report(low, first)
        if not have_tip:
            self.status(rule, "cannot_check", "no manipulator state with tip_position_ned_m and vehicle position")
            return
        if gear is None:
            lowest = "" if stowed_low is None else f"; at lowest the stowed tip was {_height(stowed_low[0], where)}"
            self.note(
                rule,
                "the stowed arm at takeoff and landing: the log has no landing-gear height (the ground lies that "
                f"far below the home level), cannot check{lowest}",
            )
        if res.checked == 0 and res.status != "violated":
            self.status(
                rule, "cannot_check" if gear is None else "not_applicable", "the arm was never out of stow while armed"
            )


def _num_text(x: Any) -> float | None:
    try:
        return None if x is None else _num(float(x))
    except (TypeError, ValueError):
        return None


def audit(
    records: Iterable[Any],
    *,
    metadata: Mapping[str, Mapping[str, str]] | None = None,
    torn: bool = False,
    end_offset: int | None = None,
    bad_records: int = 0,
    file: str | None = None,
) -> AuditReport:
    """Audit the records of one log, in file order (:class:`~tiltx_mission.flightlog.LogRecord`
    or :class:`~tiltx_mission.flightlog.TypedRecord`, or anything with ``topic``,
    ``log_time_ns``, ``t_s`` and ``data`` or ``msg``). ``metadata`` (``run``, ``run_end``),
    ``torn``, ``end_offset`` and ``bad_records`` are what the reader saw; without ``run_end`` in
    the metadata the log counts as not closed."""
    recs = [_as_rec(i, r) for i, r in enumerate(records)]
    a = _Audit(recs, metadata if metadata is not None else {}, torn, end_offset, bad_records)
    a.run()
    return AuditReport(file=file, violations=a.violations, rules=a.rules, records=len(recs))


def audit_file(path: str | os.PathLike[str]) -> AuditReport:
    """Read the log at ``path`` (complete or torn) and audit it. FlightLogError if it is not a
    readable MCAP file."""
    return audit_file_records(path)[0]


def audit_file_records(path: str | os.PathLike[str]) -> tuple[AuditReport, list[Any]]:
    """:func:`audit_file`, and the records it read (for callers that look at them too)."""
    from tiltx_mission.flightlog.reader import read_log

    stream = read_log(path)
    records = list(stream)
    report = audit(
        records,
        metadata=stream.metadata,
        torn=stream.torn,
        end_offset=stream.end_offset,
        bad_records=stream.bad_records,
        file=str(path),
    )
    return report, records
