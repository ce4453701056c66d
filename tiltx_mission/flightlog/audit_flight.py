"""The rules of the flight itself: the arm leaves stow in the air only from a stable hold
(:class:`ArmGate`), no disarm in the air (:class:`NoDisarmInAir`), the deployed arm's tip above
the ground (:class:`GroundClearance`). Each is a :class:`~.audit_context.Rule` over the
:class:`~.audit_context.AuditContext`; its docstring says what it checks."""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

from tiltx_mission.flightlog.audit_context import FAILSAFE_MOVES, AuditContext
from tiltx_mission.flightlog.audit_records import _at, _height, _num, _num_text, _Rec, _vec
from tiltx_mission.flightlog.audit_results import RuleResult

GROUND_CLEARANCE_MIN_M = 0.05
"""Least height of the deployed arm's tip above the home level (D = 0), metres."""
DISARM_COMMANDS = ("disarm", "kill", "terminate")


class ArmGate:
    """The arm leaves stow only while the vehicle holds stable. Each ``manipulator_move_started``
    event in the air must say ``stable`` and a hold distance within its ``hold_tolerance_m``; and
    every manipulator state that starts moving out of stow in the air must be preceded (since
    the arm was last stowed) by such an event or belong to the failsafe's own retract. Moves on
    the ground are allowed where the mission allows them (``manipulate_on_ground``, bench
    missions), which the log does not record: they are counted in a note, not judged."""

    name = "arm_gate"
    summary = "the arm leaves stow only while the vehicle holds stable (or on the ground where allowed)"

    def check(self, ctx: AuditContext) -> RuleResult:
        res = RuleResult(self.name, "pass")
        moves = [r for r in ctx.events if r.kind == "manipulator_move_started" and not r.did_not_happen()]
        if not moves and not ctx.mstates:
            res.conclude("cannot_check", "no manipulator_move_started events and no manipulator states")
            return res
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
                res.violate(e.t_s, f"arm move '{d.get('kind')}' started in the air without a stable hold", e)
            elif dist is None or tol is None:
                res.violate(e.t_s, f"arm move '{d.get('kind')}' started in the air with no hold target", e)
            elif dist > tol:
                res.violate(
                    e.t_s,
                    f"arm move '{d.get('kind')}' started {dist:.3f} m from the hold target (tolerance {tol:.3f} m)",
                    e,
                )
        # every departure from stow in the air must be a gated move (or the failsafe's retract)
        vehicle: _Rec | None = None
        was_out: bool | None = None
        last_stowed_i = -1
        departures = 0
        for r in ctx.recs:
            if r.topic == "/vehicle/state":
                vehicle = r
                continue
            if r.topic != "/manipulator/state":
                continue
            out = ctx.out_of_stow(r)
            if out is None:
                continue
            if r.data.get("stowed") is True:
                last_stowed_i = r.i
            if out and was_out is False and vehicle is not None and vehicle.data.get("in_air") is True:
                departures += 1
                if r.data.get("move") in FAILSAFE_MOVES:
                    pass
                elif not [e for e in moves if last_stowed_i < e.i < r.i]:
                    res.violate(
                        r.t_s,
                        "the arm left stow in the air with no manipulator_move_started (no hold check) before it",
                        *([vehicle, r] if vehicle is not None else [r]),
                    )
            was_out = out
        res.checked += departures
        if ground:
            res.note(
                f"{ground} arm move(s) started on the ground: allowed where the mission allows it "
                "(manipulate_on_ground, bench missions), which the log does not say; not judged",
            )
        if unjudged:
            res.note(f"{unjudged} arm move(s) without in_air/stable in their event (older log): not judged")
        if res.checked == 0 and res.status != "violated":
            res.conclude("cannot_check" if unjudged else "not_applicable", "no arm move in the air")
        return res


class NoDisarmInAir:
    """No ``disarm`` (nor ``kill``/``terminate``) command while the latest vehicle state is in
    the air, and no vehicle state that goes from armed to disarmed while in the air.

    After a link loss (a state whose heartbeat is over ``FRESH_HEARTBEAT_S`` old) MAVSDK's streams
    come back in any order: the first heartbeat's armed state can come before the landed state of
    a landing during the loss. So for ``RESYNC_S`` after the link came back a disarm "in the air"
    is judged at the first state after that time: it was in the air if that state is still
    disarmed in the air."""

    name = "no_disarm_in_air"
    summary = "we never disarm in the air"
    FRESH_HEARTBEAT_S = 1.5
    RESYNC_S = 1.5

    def check(self, ctx: AuditContext) -> RuleResult:
        res = RuleResult(self.name, "pass")
        if not ctx.vstates:
            res.conclude("cannot_check", "no vehicle states")
            return res
        vehicle: _Rec | None = None
        pending: _Rec | None = None  # the armed, flying state before a disarm seen while resyncing
        stale = False
        link_back_t = -math.inf  # when the link last came back after a loss
        for r in ctx.recs:
            if r.topic == "/vehicle/state":
                prev = vehicle
                vehicle = r
                res.checked += 1
                age = r.data.get("heartbeat_age_s")
                if isinstance(age, (int, float)) and age > self.FRESH_HEARTBEAT_S:
                    stale = True
                elif stale:
                    stale, link_back_t = False, r.t_s if r.t_s is not None else -math.inf
                # (a record without a mission time is judged by the heartbeat alone)
                settled = not stale and (r.t_s is None or r.t_s - link_back_t >= self.RESYNC_S)
                disarmed_in_air = r.data.get("armed") is False and r.data.get("in_air") is True
                if pending is not None:
                    if settled:
                        if disarmed_in_air:
                            res.violate(
                                r.t_s, "the vehicle was disarmed in the air (after the link came back)", pending, r
                            )
                        else:
                            res.note(f"t={r.t_s:.2f} s: a disarm seen as the link came back was on the ground")
                        pending = None
                elif (
                    prev is not None
                    and prev.data.get("armed") is True
                    and prev.data.get("in_air") is True
                    and disarmed_in_air
                ):
                    if settled:
                        res.violate(r.t_s, "the vehicle was disarmed in the air", prev, r)
                    else:
                        pending = prev
            elif r.topic == "/mission/events" and r.kind == "vehicle_command" and not r.did_not_happen():
                cmd = ctx.command(r)
                if cmd in DISARM_COMMANDS and vehicle is not None and vehicle.data.get("in_air") is not False:
                    res.violate(r.t_s, f"vehicle command '{cmd}' sent in the air", vehicle, r)
        if pending is not None and vehicle is not None and vehicle.data.get("in_air") is not False:
            res.violate(
                pending.t_s, "the vehicle was disarmed in the air (no later state says it landed)", pending, vehicle
            )
        return res


@dataclass(frozen=True)
class GroundClearance:
    """While the vehicle is armed or in the air and the arm is out of stow, the tip
    (``tip_position_ned_m``, forward kinematics of the measured angles placed at the vehicle's
    pose) is at least ``min_m`` (``GROUND_CLEARANCE_MIN_M``) above the home level (D = 0, where
    the hub sat on the ground: the ground itself is a landing-gear height lower, so this is
    conservative). The stowed arm hangs below the hub by a fixed amount the landing gear must
    clear; the log does not hold a gear height (unless the run metadata has ``gear_height_m``),
    so the stowed arm at takeoff and landing is "cannot check"."""

    name = "ground_clearance"
    summary = "the deployed arm's tip stays above the ground"
    min_m: float = GROUND_CLEARANCE_MIN_M

    def check(self, ctx: AuditContext) -> RuleResult:
        res = RuleResult(self.name, "pass")
        min_m = self.min_m
        gear = _num_text(ctx.metadata.get("run", {}).get("gear_height_m"))
        vehicle: _Rec | None = None
        have_tip = False
        stowed_low: tuple[float, _Rec] | None = None
        low: tuple[float, _Rec, _Rec] | None = None  # the lowest point of the excursion under way
        first: _Rec | None = None  # the excursion's first record
        where = "ground" if gear is not None else "home level (D = 0)"

        def report(x: tuple[float, _Rec, _Rec], first: _Rec) -> None:
            res.violate(
                x[2].t_s,
                f"the deployed arm's tip came down to {_height(x[0], where)} (limit: {min_m:g} m "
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
            for r in ctx.recs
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

        for r in ctx.recs:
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
            judged = flying and (gear is not None or ctx.out_of_stow(r) is not False)
            if flying and not judged and (stowed_low is None or height < stowed_low[0]):
                stowed_low = (height, r)
            if judged:
                res.checked += 1
            if judged and height < min_m:
                first = first or r
                if low is None or height < low[0]:
                    low = (height, vehicle, r)
            elif low is not None and first is not None:
                report(low, first)
                low = first = None
        if low is not None and first is not None:
            report(low, first)
        if not have_tip:
            res.conclude("cannot_check", "no manipulator state with tip_position_ned_m and vehicle position")
            return res
        if gear is None:
            lowest = "" if stowed_low is None else f"; at lowest the stowed tip was {_height(stowed_low[0], where)}"
            res.note(
                "the stowed arm at takeoff and landing: the log has no landing-gear height (the ground lies that "
                f"far below the home level), cannot check{lowest}",
            )
        if res.checked == 0 and res.status != "violated":
            res.conclude(
                "cannot_check" if gear is None else "not_applicable", "the arm was never out of stow while armed"
            )
        return res
