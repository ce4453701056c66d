"""The audit's rule for positioning (issue #24): motion capture or PX4's estimate lost.

:class:`PositioningLost`: after a ``positioning_lost`` decision, the arm retracts before any
vehicle action, and PX4's own failsafe mode change is PX4's, not a pilot's takeover.
"""

from __future__ import annotations

from tiltx_mission.flightlog.audit_context import AuditContext
from tiltx_mission.flightlog.audit_records import _Rec
from tiltx_mission.flightlog.audit_results import RuleResult


def _at(t: float | None) -> str:
    return "t=?" if t is None else f"t={t:.2f} s"


class PositioningLost:
    """After the first ``positioning_lost`` decision that asks for a retract, no vehicle command
    goes out until the failsafe's retract has ended (``failsafe_retract_done``, or
    ``failsafe_retract_failed``: the log says why). And a flight mode PX4's own failsafe chose
    (``mode_changed_by_vehicle`` with reason ``failsafe``) is not judged a pilot's: no
    ``pilot_takeover`` decision follows it unless a mode change by someone else
    (``mode_changed_externally``) came in between; after it, as after a takeover, we send no
    vehicle command."""

    name = "positioning_lost"
    summary = "positioning lost: the arm retracts before any vehicle action; PX4's failsafe is not a pilot's"

    def check(self, ctx: AuditContext) -> RuleResult:
        res = RuleResult(self.name, "pass")
        lost = next(
            (
                d
                for d in ctx.decisions
                if ctx.decision_rule(d) == "positioning_lost" and "retract_arm" in ctx.actions(d)
            ),
            None,
        )
        px4 = [e for e in ctx.events if e.kind == "mode_changed_by_vehicle" and e.ddata.get("reason") == "failsafe"]
        if lost is None and not px4:
            res.conclude("not_applicable", "no positioning_lost decision with a retract, no PX4 failsafe mode")
            return res
        if lost is not None:
            retract_ended: _Rec | None = None
            for r in ctx.events:
                if r.i <= lost.i:
                    continue
                if r.kind in ("failsafe_retract_done", "failsafe_retract_failed") and retract_ended is None:
                    retract_ended = r
                    if r.kind == "failsafe_retract_failed":
                        res.note(f"{_at(r.t_s)}: the failsafe's retract failed (logged)")
                elif r.kind == "vehicle_command" and not r.did_not_happen():
                    res.checked += 1
                    if retract_ended is None:
                        what = f"vehicle command '{ctx.command(r)}'"
                        res.violate(r.t_s, f"{what} sent after positioning was lost, before the arm retracted", lost, r)
            if res.checked == 0:
                res.note(f"{_at(lost.t_s)}: positioning lost; no vehicle command after it")
        if px4:
            first = px4[0]
            judged = 0
            pilot = next((e for e in ctx.events if e.kind == "mode_changed_externally" and e.i > first.i), None)
            for d in ctx.decisions:
                if d.i <= first.i or ctx.decision_rule(d) != "pilot_takeover":
                    continue
                judged += 1
                if pilot is None or pilot.i > d.i:
                    res.violate(d.t_s, "PX4's own failsafe mode change was judged a pilot takeover", first, d)
            for r in ctx.vehicle_commands():
                if r.i > first.i:
                    judged += 1
                    what = f"vehicle command '{ctx.command(r)}'"
                    res.violate(r.t_s, f"{what} sent after PX4's failsafe took the vehicle", first, r)
            if judged == 0:
                res.note(
                    f"{_at(first.t_s)}: PX4's failsafe took the vehicle; no takeover decision, no command after it"
                )
            res.checked += judged
        return res


__all__ = ["PositioningLost"]
