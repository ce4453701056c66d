"""The rules of the failsafe and what follows its decisions: after a decision nothing but the
failsafe acts (:class:`AfterFailsafe`), its retract starts within a servo tick
(:class:`RetractLatency`), the arm is stowed before its vehicle action and before any land or
return (:class:`StowedBeforeVehicleAction`), and no vehicle command after a pilot takeover
(:class:`NoCommandAfterTakeover`). Each is a :class:`~.audit_context.Rule` over the
:class:`~.audit_context.AuditContext`; its docstring says what it checks."""

from __future__ import annotations

import math
from typing import Any

from tiltx_mission.flightlog.audit_context import FAILSAFE_MOVES, AuditContext
from tiltx_mission.flightlog.audit_records import _at, _num, _Rec
from tiltx_mission.flightlog.audit_results import RuleResult

VEHICLE_ACTIONS = ("hold", "return_to_launch", "land")
LOOP_TOPICS = ("/mission/events", "/vehicle/state", "/manipulator/state", "/servo/states", "/mission/progress")
"""Topics only the supervisor's event loop writes: the first of them after a ``loop_stall``
decision (which the watchdog thread writes while the loop is blocked) shows the loop running
again. Other threads write meanwhile: the flight-log writer's ``/foxglove/log`` copy of each
event and decision (in the thread that wrote it), motion-capture poses (``/mocap/poses``)."""


class AfterFailsafe:
    """After the first safety decision nothing but the failsafe acts: no ``step_started``, no
    ``manipulator_move_started``, no manipulator state starting a move other than the
    failsafe's (``emergency_retract``), no ``vehicle_command`` but the one that follows the
    failsafe's own ``failsafe_vehicle_action`` (same command), and every operator ``confirm`` or
    ``resume`` refused."""

    name = "after_failsafe"
    summary = "after a failsafe decision nothing but the failsafe acts"

    def check(self, ctx: AuditContext) -> RuleResult:
        res = RuleResult(self.name, "pass")
        d0 = ctx.decisions[0] if ctx.decisions else None
        if d0 is None:
            res.conclude("not_applicable", "no failsafe decision in this log")
            return res
        if not ctx.events:
            res.conclude("cannot_check", "a failsafe decision but no mission events (steps, moves, commands)")
            return res
        name = ctx.decision_rule(d0)
        what = f"after the failsafe decision '{name}' at {_at(d0.t_s)}"
        pending: list[_Rec] = []  # failsafe_vehicle_action events not yet matched by a command
        move_at_decision: Any = None
        seen_idle = False
        for r in ctx.recs:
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
                    res.violate(r.t_s, f"mission step '{r.ddata.get('kind', '?')}' started {what}", d0, r)
                elif k == "manipulator_move_started":
                    res.violate(r.t_s, f"arm move '{r.ddata.get('kind', '?')}' started {what}", d0, r)
                elif k == "failsafe_vehicle_action":
                    pending.append(r)
                elif k == "vehicle_command":
                    cmd = ctx.command(r)
                    match = next((p for p in pending if p.ddata.get("action") == cmd), None)
                    if r.ddata.get("failsafe") is True:
                        continue
                    if match is not None:
                        pending.remove(match)
                        continue
                    res.violate(r.t_s, f"vehicle command '{cmd}' sent {what}, not by the failsafe", d0, r)
                elif k in ("command_confirm", "command_resume"):
                    msg = str(r.data.get("message", ""))
                    accepted = r.ddata.get("accepted")
                    if accepted is True or (accepted is None and "refused" not in msg):
                        res.violate(r.t_s, f"operator {k.removeprefix('command_')} accepted {what}", d0, r)
            elif r.topic == "/manipulator/state":
                move = r.data.get("move")
                if move is None:
                    seen_idle = True
                    continue
                if move in FAILSAFE_MOVES:
                    seen_idle = True  # what ran before it was preempted
                    continue
                if seen_idle or move != move_at_decision:
                    res.violate(r.t_s, f"the arm is in a new move '{move}' {what}", d0, r)
                    seen_idle = False
                    move_at_decision = move  # one violation per move
        return res


class RetractLatency:
    """Each decision whose actions include ``retract_arm`` has its ``failsafe_retract_started``
    within one servo tick (``1 / --rate-hz`` of wall time, from the records' log times) — or the
    log says why not: the arm was stowed at the decision, the retract was already under way, a
    ``failsafe_retract_failed`` came instead. A ``loop_stall`` decision is written by the
    watchdog thread while the event loop is blocked; its tick counts from the first record the
    loop wrote afterwards (a record of ``LOOP_TOPICS``: other threads go on writing meanwhile —
    the ``/foxglove/log`` copy of the decision, motion-capture poses)."""

    name = "retract_latency"
    summary = "the failsafe retract starts within one servo tick of the decision, or the log says why not"

    def check(self, ctx: AuditContext) -> RuleResult:
        res = RuleResult(self.name, "pass")
        tick = 1.0 / ctx.rate_hz
        asked = [d for d in ctx.decisions if "retract_arm" in ctx.actions(d)]
        if not asked:
            res.conclude("not_applicable", "no decision asked for a retract")
            return res
        for d in asked:
            res.checked += 1
            later = [r for r in ctx.recs if r.i > d.i]
            ref = d
            if ctx.decision_rule(d) == "loop_stall":
                ref = next((r for r in later if r.topic in LOOP_TOPICS), d)
            # the arm's state at the decision
            ms = next((r for r in reversed(ctx.mstates) if r.i < d.i), None)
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
                if any(x.i < start.i for x in ctx.decisions if x.i > d.i) and _retract_running(ctx, d):
                    continue
                lat = start.wall_s - ref.wall_s
                if lat > tick + 1e-6:
                    res.violate(
                        d.t_s,
                        f"retract started {lat * 1000:.1f} ms (wall) after the decision, "
                        f"more than one servo tick ({tick * 1000:.1f} ms at {ctx.rate_hz:g} Hz)",
                        *([d, ref, start] if ref is not d else [d, start]),
                    )
                continue
            if start is not None:  # failsafe_retract_failed: the log says why
                res.note(f"{_at(d.t_s)}: the retract could not start ({start.data.get('message')})")
                continue
            if ms is not None and ms.data.get("stowed") is True:
                res.note(f"{_at(d.t_s)}: the arm was stowed at the decision: nothing to retract")
                continue
            if _retract_running(ctx, d):
                continue
            if ctx.torn and not later:
                res.conclude("cannot_check", f"{_at(d.t_s)}: the log ends at the decision")
                continue
            res.violate(d.t_s, "no retract started after the decision, and the log does not say why", d)
        return res


def _retract_running(ctx: AuditContext, d: _Rec) -> bool:
    """A retract started before ``d`` and has not ended by then."""
    running = False
    for r in ctx.events:
        if r.i >= d.i:
            break
        if r.kind == "failsafe_retract_started":
            running = True
        elif r.kind in ("failsafe_retract_done", "failsafe_retract_failed"):
            running = False
    return running


class StowedBeforeVehicleAction:
    """The arm is stowed (the latest manipulator state, or a later ``failsafe_retract_done`` /
    stow step done) when a ``land`` or ``return_to_launch`` command goes out, and when the
    failsafe's vehicle action goes out — unless the log says why not: a
    ``failsafe_retract_failed`` after the decision, or a decision that stops the arm
    (``stop_arm``, ``retract_arm_first: false``) instead of retracting it first."""

    name = "stowed_before_vehicle_action"
    summary = "the arm is stowed before the failsafe's vehicle action, a land and a return"

    def check(self, ctx: AuditContext) -> RuleResult:
        res = RuleResult(self.name, "pass")
        stowed: bool | None = None
        last_ms: _Rec | None = None
        last_decision: _Rec | None = None
        retract_failed = False
        pending_fs: list[_Rec] = []
        for r in ctx.recs:
            if r.topic == "/manipulator/state":
                s = r.data.get("stowed")
                stowed = s if isinstance(s, bool) else None
                last_ms = r
                continue
            if r.topic == "/safety/decisions" or (r.topic == "/mission/events" and r.kind.startswith("rule_")):
                if r.topic == "/safety/decisions" or not any(x.topic == "/safety/decisions" for x in ctx.decisions):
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
                cmd = ctx.command(r)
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
                    res.note(f"{_at(r.t_s)}: {who}{cmd} with the arm not stowed: the retract failed (logged)")
                    continue
                if fs is not None and last_decision is not None:
                    acts = ctx.actions(last_decision)
                    if "stop_arm" in acts and "retract_arm" not in acts:
                        res.note(f"{_at(r.t_s)}: {who}{cmd} with the arm stopped, not stowed (stop_arm policy)")
                        continue
                if stowed is None:
                    res.conclude("cannot_check", f"{_at(r.t_s)}: {who}{cmd}: no manipulator state before it")
                    continue
                ev = [x for x in (last_decision if fs is not None else None, last_ms, fs, r) if x is not None]
                res.violate(r.t_s, f"{who}vehicle command '{cmd}' sent with the arm not stowed", *ev)
        if res.checked == 0:
            res.conclude("not_applicable", "no land, return or failsafe vehicle action")
        return res


class NoCommandAfterTakeover:
    """After a ``pilot_takeover`` decision, no vehicle command at all."""

    name = "no_command_after_takeover"
    summary = "after a pilot takeover we send no vehicle command"

    def check(self, ctx: AuditContext) -> RuleResult:
        res = RuleResult(self.name, "pass")
        take = next((d for d in ctx.decisions if ctx.decision_rule(d) == "pilot_takeover"), None)
        if take is None:
            res.conclude("not_applicable", "no pilot takeover in this log")
            return res
        for r in ctx.vehicle_commands():
            res.checked += 1
            if r.i > take.i:
                res.violate(r.t_s, f"vehicle command '{ctx.command(r)}' sent after the pilot took over", take, r)
        return res


BACK_OUT_MOVES = ("emergency_retract", "stow", "retract")
"""The moves that back out of the insertions made before anything else (docs/manipulator.md)."""
BACK_OUT_TILT_TOL_RAD = math.radians(0.5)
BACK_OUT_EXT_TOL_M = 1e-3


class BackOutFirst:
    """An insertion, once started, is backed out of before the arm tilts: while the commanded
    extension is still more than ``BACK_OUT_EXT_TOL_M`` beyond where the insertion started (the
    tip further in than the entry), a back-out move — the failsafe's ``emergency_retract``, a
    ``stow``, a ``retract`` — keeps the insertion's tilt (within ``BACK_OUT_TILT_TOL_RAD``). An
    insertion starts with the first ``insert`` state after none (its entry: that state's
    commanded tilt and extension, at most one record of the insertion beyond where it began;
    consecutive insertions count as one, from the first entry) and ends once the commanded
    extension is back at its entry. Whether it completed or a fault or a cancel ended it part-way
    does not matter: the tip is inside either way. Other moves are not judged (a mission may move
    the arm with the tip inside on purpose)."""

    name = "back_out_first"
    summary = "after an insertion the arm backs out of it before it tilts"

    def check(self, ctx: AuditContext) -> RuleResult:
        res = RuleResult(self.name, "pass")
        entry: tuple[float, float, _Rec] | None = None  # (tilt, extension, first insert state) of the open one
        inserted = False
        for r in ctx.mstates:
            cmd = r.data.get("commanded")
            tilt = _num(cmd.get("tilt_rad")) if isinstance(cmd, dict) else None
            ext = _num(cmd.get("extension_m")) if isinstance(cmd, dict) else None
            move = r.data.get("move")
            inserted = inserted or move == "insert"
            if tilt is None or ext is None:
                continue
            if entry is None and move == "insert":
                # the first insert state: the insertion's tilt, and at most one record of its
                # motion beyond its entry (the state before may be of the move before, mid-way)
                entry = (tilt, ext, r)
            elif entry is not None and move != "insert" and ext <= entry[1] + BACK_OUT_EXT_TOL_M:
                entry = None  # back at (or behind) the entry
            elif entry is not None and move in BACK_OUT_MOVES:
                res.checked += 1
                if abs(tilt - entry[0]) > BACK_OUT_TILT_TOL_RAD:
                    res.violate(
                        r.t_s,
                        f"'{move}' tilted the arm to {math.degrees(tilt):.1f}° (the insertion's "
                        f"{math.degrees(entry[0]):.1f}°) with the tip {1000 * (ext - entry[1]):.1f} mm beyond the "
                        f"insertion's entry, which started {_at(entry[2].t_s)}: it did not back out first",
                        entry[2],
                        r,
                    )
                    entry = None  # one violation per insertion
        if not inserted:
            res.conclude("not_applicable", "no insertion in this log")
        return res
