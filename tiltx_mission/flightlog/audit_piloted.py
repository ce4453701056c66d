"""The rule of piloted flight (``vehicle.control: pilot``, docs/piloted.md): the pilot flies the
vehicle, and we command it not at all — no vehicle command, no safety decision with a vehicle
action, no failsafe vehicle action, from the first record to the last."""

from __future__ import annotations

from tiltx_mission.flightlog.audit_context import AuditContext
from tiltx_mission.flightlog.audit_failsafe import VEHICLE_ACTIONS
from tiltx_mission.flightlog.audit_results import RuleResult


class PilotedNoVehicleCommand:
    """In a piloted log (the ``run`` metadata's ``control`` is ``pilot``): no ``vehicle_command``
    event that happened, no ``failsafe_vehicle_action`` event, and no safety decision whose
    actions include a vehicle action (hold, return to launch, land). Every mission event and
    decision is judged."""

    name = "piloted_no_vehicle_command"
    summary = "in piloted flight we send the vehicle no command at all"

    def check(self, ctx: AuditContext) -> RuleResult:
        res = RuleResult(self.name, "pass")
        if ctx.metadata.get("run", {}).get("control") != "pilot":
            res.conclude("not_applicable", "not a piloted flight")
            return res
        for r in ctx.events:
            res.checked += 1
            if r.did_not_happen():
                continue
            if r.kind == "vehicle_command":
                res.violate(r.t_s, f"vehicle command '{ctx.command(r)}' sent in piloted flight", r)
            elif r.kind == "failsafe_vehicle_action":
                res.violate(r.t_s, "a failsafe vehicle action in piloted flight (the pilot has the vehicle)", r)
        for d in ctx.decisions:
            res.checked += 1
            acts = [a for a in ctx.actions(d) if a in VEHICLE_ACTIONS]
            if acts:
                res.violate(
                    d.t_s,
                    f"safety decision '{ctx.decision_rule(d)}' asks the vehicle to {', '.join(acts)} in piloted flight",
                    d,
                )
        return res
