"""The rules of the log itself: no gap in the state records longer than the publish limit except
during a logged loop stall (``state_gaps``), and a complete log, or one that says where it was
torn (``log_complete``). What each rule checks: the module docstring of
:mod:`tiltx_mission.flightlog.audit`."""

from __future__ import annotations

import itertools

from tiltx_mission.flightlog.audit_core import _AuditCore
from tiltx_mission.flightlog.audit_records import _at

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


class LogRules(_AuditCore):
    """``state_gaps``, ``log_complete`` (see the module docstring)."""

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
