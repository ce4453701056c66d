"""The rules of the failsafe and what follows its decisions: after a decision nothing but the
failsafe acts (``after_failsafe``), its retract starts within a servo tick
(``retract_latency``), the arm is stowed before its vehicle action and before any land or return
(``stowed_before_vehicle_action``), and no vehicle command after a pilot takeover
(``no_command_after_takeover``). What each rule checks: the module docstring of
:mod:`tiltx_mission.flightlog.audit`."""

from __future__ import annotations

from typing import Any

from tiltx_mission.flightlog.audit_core import FAILSAFE_MOVES, _AuditCore
from tiltx_mission.flightlog.audit_records import _at, _Rec

VEHICLE_ACTIONS = ("hold", "return_to_launch", "land")
LOOP_TOPICS = ("/mission/events", "/vehicle/state", "/manipulator/state", "/servo/states", "/mission/progress")
"""Topics only the supervisor's event loop writes: the first of them after a ``loop_stall``
decision (which the watchdog thread writes while the loop is blocked) shows the loop running
again. Other threads write meanwhile: the flight-log writer's ``/foxglove/log`` copy of each
event and decision (in the thread that wrote it), motion-capture poses (``/mocap/poses``)."""


class FailsafeRules(_AuditCore):
    """``after_failsafe``, ``retract_latency``, ``stowed_before_vehicle_action``,
    ``no_command_after_takeover`` (see the module docstring)."""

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
