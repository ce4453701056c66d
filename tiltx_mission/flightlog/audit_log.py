"""The rules of the log itself: no gap in the state records longer than the publish limit except
during a logged loop stall (``state_gaps``), and a complete log, or one that says where it was
torn (``log_complete``): :class:`StateGaps`, :class:`LogComplete`. Each is a
:class:`~.audit_context.Rule` over the :class:`~.audit_context.AuditContext`; its docstring says
what it checks."""

from __future__ import annotations

import itertools
from dataclasses import dataclass

from tiltx_mission.flightlog.audit_context import AuditContext
from tiltx_mission.flightlog.audit_records import _at
from tiltx_mission.flightlog.audit_results import RuleResult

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


@dataclass(frozen=True)
class StateGaps:
    """Consecutive ``/vehicle/state`` and consecutive ``/manipulator/state`` records are at most
    ``limit_s`` (``STATE_GAP_LIMIT_S``) apart (wall clock, log times), except across a logged
    loop stall."""

    name = "state_gaps"
    summary = "state records have no gap longer than the publish limit except during a logged loop stall"
    limit_s: float = STATE_GAP_LIMIT_S

    def check(self, ctx: AuditContext) -> RuleResult:
        res = RuleResult(self.name, "pass")
        limit_s = self.limit_s
        stalls = [
            r
            for r in ctx.recs
            if (r.topic == "/safety/decisions" and r.data.get("rule") == "loop_stall")
            or (r.topic == "/mission/events" and "loop_stall" in r.kind)
        ]
        if not ctx.vstates and not ctx.mstates:
            res.conclude("cannot_check", "no state records")
            return res
        excused = 0
        for topic in STATE_TOPICS:
            recs = [r for r in ctx.recs if r.topic == topic]
            if len(recs) < 2:
                res.conclude("cannot_check", f"fewer than two {topic} records")
                continue
            for a, b in itertools.pairwise(recs):
                res.checked += 1
                gap = b.wall_s - a.wall_s
                if gap <= limit_s:
                    continue
                if any(a.wall_s <= s.wall_s <= b.wall_s + LOOP_STALL_GRACE_S for s in stalls):
                    excused += 1
                    continue
                res.violate(
                    a.t_s,
                    f"{topic}: {gap:.2f} s (wall) without a record, limit {limit_s:g} s, no loop stall logged",
                    a,
                    b,
                )
        if excused:
            res.note(f"{excused} gap(s) during a logged loop stall")
        return res


class LogComplete:
    """The log has its footer and its ``run_end`` record and no unreadable record; a torn log is
    a violation that says where it was torn (the last complete record, its byte offset)."""

    name = "log_complete"
    summary = "the log is complete, or says where it was torn"

    def check(self, ctx: AuditContext) -> RuleResult:
        res = RuleResult(self.name, "pass")
        last = ctx.recs[-1] if ctx.recs else None
        where = (
            "no complete record"
            if last is None
            else f"the last complete record is #{last.i} ({last.topic}, {_at(last.t_s)})"
        ) + ("" if ctx.end_offset is None else f", at byte {ctx.end_offset}")
        if ctx.torn:
            res.violate(
                last.t_s if last else None,
                f"the log is torn (no footer: the writer was killed or is still running); {where}; "
                "what came after is lost and cannot be audited",
                *([last] if last else []),
            )
        elif "run_end" not in ctx.metadata:
            res.violate(last.t_s if last else None, f"the log has no run_end record; {where}")
        if ctx.bad_records:
            res.violate(None, f"{ctx.bad_records} record(s) could not be read (bad JSON or unknown channel)")
        if last is not None and not any(e.kind == "mission_ended" for e in ctx.events):
            res.note("no mission_ended event")
        return res
