"""The plan compiler's calibrated-model side: hover plans, tip targets and insertions on a
calibrated profile (``kinematics.tip.is_calibrated``), constant curvature the fallback.

* **Hover plans** (:meth:`CalibratedPlanning.hover`): per target, once; on a calibrated profile,
  for a target an ``approach`` step flies to,
  :func:`~tiltx_mission.mission.approach_calibrated.plan_calibrated_hover` (the arm pose at hover
  with the bend against the sag, the hover point from the calibrated tip), else — and as the
  fallback, the reason logged as a warning — :func:`~tiltx_mission.mission.approach.plan_hover`
  (a target no approach flies to, e.g. one a bench insert only takes its direction from, keeps
  the constant-curvature check it had).
* **The approach line.** After an ``approach`` planned on the calibrated model the arm's steps
  in front of the target follow that model:

  - a ``tilt`` to the hover tilt, the arm straight at the hover extension, goes to the hover
    pose (that tilt and the bend): the calibrated tip ``standoff`` short of the target;
  - an ``extend`` from a pose on the line is the calibrated line along the target's direction
    by the extension asked beyond the hover's plus what the line already ran (what constant
    curvature's straight arm does by extending): the step carries ``insert_distance_m`` and
    ``insert_direction_u`` and the executor runs it as an insertion;
  - an ``insert`` from a pose on the line goes along the target's direction (not the tip
    tangent, which the sag turns down);
  - a ``retract`` backs out along the lines to the hover pose and straightens there (what the
    controller does).

  Any other arm step, a line that falls back, or a ``goto`` leaves the line.
* **Insertions** (:meth:`CalibratedPlanning.insertion`): the calibrated model's line
  (:func:`~tiltx_mission.kinematics.insertion.plan_insertion`, the controller's planner) or None
  (the controller then takes the constant-curvature line; the reason is logged). The step keeps
  the line planned (:attr:`PlanStep.insert_line
  <tiltx_mission.mission.plan.PlanStep.insert_line>`, a
  :class:`~tiltx_mission.manipulator.insertion.PlannedLine`, followed or not): the controller
  runs it as it is when the arm starts there, so a run solves no statics for its insertions (on
  a Pi that is seconds of CPU a line).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from tiltx_mission.errors import LimitError
from tiltx_mission.mission import schema as S
from tiltx_mission.mission.approach import HoverPlan, plan_hover

if TYPE_CHECKING:
    from tiltx_mission.kinematics.insertion import InsertionLine
    from tiltx_mission.kinematics.tip import TipSolver
    from tiltx_mission.manipulator.insertion import PlannedLine
    from tiltx_mission.mission.plan import ArmGoal, _Compiler

log = logging.getLogger("tiltx_mission.mission.plan")
SAME = 1e-9


@dataclass
class _Aim:
    """An approach planned on the calibrated model, and where the arm is on its line."""

    target: str
    hover: HoverPlan
    direction_u: tuple[float, float, float]
    on_line: ArmGoal | None = None
    """the arm's goal while it is on the line (the hover pose or a line's end), else None"""
    run_m: float = 0.0
    """how far the arm's steps have run along the line from the hover pose"""
    inserts: int = 0
    """insert steps on the line since the hover pose (the retract backs out of them)"""


class CalibratedPlanning:
    def __init__(self, compiler: _Compiler) -> None:
        from tiltx_mission.kinematics.tip import is_calibrated

        self.c = compiler
        self.on = is_calibrated(compiler.profile)
        self._solver: TipSolver | None = None
        self.hovers: dict[str, HoverPlan] = {}
        self.aim: _Aim | None = None
        self._stepped = False
        self.planned: PlannedLine | None = None
        """the last insertion line planned (followed or not), for the step to keep: the controller
        runs it at run time instead of solving statics (:meth:`take_planned`)"""

    def take_planned(self) -> PlannedLine | None:
        """The line :meth:`insertion` planned last, once (None when it planned none since)."""
        out, self.planned = self.planned, None
        return out

    @property
    def solver(self) -> TipSolver:
        from tiltx_mission.kinematics.tip import TipSolver

        if self._solver is None:
            self._solver = TipSolver(self.c.profile)
        return self._solver

    # -- hover plans
    def hover(self, name: str, tgt: S.Target) -> HoverPlan:
        """The target's hover plan (computed once per target): on a calibrated profile the
        calibrated model's for a target an ``approach`` step flies to; constant curvature's for
        the others (a target only an insert takes its direction from: no hover) and otherwise."""
        hp = self.hovers.get(name)
        if hp is not None:
            return hp
        if not self.on or name not in approached_targets(self.c.m.steps):
            hp = plan_hover(tgt, self.c.profile, self.c.model)
        else:
            from tiltx_mission.mission.approach_calibrated import plan_calibrated_hover

            hp = plan_calibrated_hover(tgt, self.c.profile, self.solver, self.c.model)
            if hp.reason is not None:
                log.warning(
                    "%s: approach: the constant-curvature hover will be used (the fallback): %s",
                    self.c.where(("targets", name)),
                    hp.reason,
                )
            elif hp.bend_note is not None:
                log.warning("%s: approach: %s", self.c.where(("targets", name)), hp.bend_note)
        self.hovers[name] = hp
        return hp

    # -- the approach line
    def approached(self, name: str, hp: HoverPlan) -> None:
        self.aim = None
        if hp.model == "physical":
            from tiltx_mission.mission.approach_calibrated import direction_u

            d_u, _ = direction_u(self.c.m.targets[name])
            self.aim = _Aim(name, hp, (float(d_u[0]), float(d_u[1]), float(d_u[2])))

    def left(self) -> None:
        """The vehicle moved: no approach line any more."""
        self.aim = None

    def _on_line(self, arm: ArmGoal) -> bool:
        a = self.aim
        return a is not None and a.on_line is not None and arm == a.on_line

    def tilt_goal(self, arm: ArmGoal, tilt_rad: float) -> ArmGoal | None:
        """The hover pose for a tilt to the hover tilt of a straight arm at the hover extension."""
        a = self.aim
        if a is None or a.on_line is not None:
            return None
        hp = a.hover
        if abs(tilt_rad - hp.tilt_rad) > SAME or abs(arm.extension_m - hp.extension_at_hover_m) > SAME:
            return None
        if abs(arm.kappa_per_m) > SAME:
            return None
        from tiltx_mission.mission.plan import ArmGoal

        self._stepped = True
        a.run_m, a.inserts = 0.0, 0
        return ArmGoal(*hp.arm_config)

    def line_direction(self, arm: ArmGoal, target: str | None) -> tuple[float, float, float] | None:
        """An insert's direction from a pose on the line (the approach's target's)."""
        a = self.aim
        if a is None or not self._on_line(arm) or target not in (None, a.target):
            return None
        return a.direction_u

    def extend_line(
        self, where: tuple[int | str, ...], arm: ArmGoal, extension_m: float
    ) -> tuple[float, tuple[float, float, float], InsertionLine | None] | None:
        """(distance, direction, the calibrated line or None for no move) of an extend from a
        pose on the line; None when the arm is not on it or the line falls back (logged)."""
        a = self.aim
        if a is None or not self._on_line(arm):
            return None
        dist = extension_m - (a.hover.extension_at_hover_m + a.run_m)
        if abs(dist) <= SAME:
            self._stepped = True
            return 0.0, a.direction_u, None
        line = self.insertion(where, dist, a.direction_u, what="extend")
        if line is None:
            return None
        self._stepped = True
        a.run_m += dist
        return dist, a.direction_u, line

    def inserted(self, dist: float, line: Any) -> None:
        """An insert step planned from ``arm`` (its line, or None for constant curvature)."""
        a = self.aim
        if a is None or a.on_line is None or line is None:
            return
        self._stepped = True
        a.run_m += dist
        a.inserts += 1

    def retract_goal(self, arm: ArmGoal, before_insert: list[ArmGoal]) -> ArmGoal | None:
        """Back along the lines to the hover pose, straightened (pops the inserts' entries)."""
        a = self.aim
        if a is None or not self._on_line(arm) or a.run_m == 0.0:
            return None
        for _ in range(min(a.inserts, len(before_insert))):
            before_insert.pop()
        a.run_m, a.inserts = 0.0, 0
        return _straight(a.hover)

    def after(self, new: ArmGoal) -> None:
        """After every arm step: on the line when the step was one of the line's."""
        if self.aim is not None:
            self.aim.on_line = new if self._stepped else None
        self._stepped = False

    # -- insertions and tip targets
    def insertion(
        self,
        where: tuple[int | str, ...],
        dist: float,
        direction_u: tuple[float, float, float] | None = None,
        what: str = "insert",
    ) -> InsertionLine | None:
        """On a calibrated profile, the insertion the controller will run from the arm's goal now:
        the calibrated model's line, or None (not calibrated, or that model cannot follow the
        line: the controller then takes the constant-curvature line; the reason is logged)."""
        if not self.on:
            return None
        from tiltx_mission.kinematics.insertion import plan_insertion

        start = self.c.arm_vec()
        line = plan_insertion(self.solver, start, dist, direction_u)
        from tiltx_mission.manipulator.insertion import PlannedLine

        s = tuple(float(x) for x in start)
        self.planned = PlannedLine((s[0], s[1], s[2], s[3]), float(dist), direction_u, line)
        if line.ok:
            return line
        log.warning(
            "%s: %s: the constant-curvature line will be used (the fallback): %s",
            self.c.where(where),
            what,
            line.reason,
        )
        return None

    def tip_target(self, point_u: np.ndarray, tilt: float | None, where: tuple[int | str, ...]) -> ArmGoal | None:
        """A tip target on the calibrated physical model (constant curvature the start and the
        fallback, logged); reports the problem and returns None when unreachable."""
        from tiltx_mission.mission.plan import ArmGoal

        try:
            tip = self.solver.solve(point_u, tilt_rad=tilt)
        except LimitError as exc:
            self.c.problem(where, f"tip target unreachable: {exc}")
            return None
        if tip.reason is not None:
            log.warning(
                "%s: tip target: constant-curvature solution used (the calibrated model's tip would miss "
                "by %.1f mm): %s",
                self.c.where(where),
                1e3 * (tip.cc_physical_error_m or 0.0),
                tip.reason,
            )
        return ArmGoal(*tip.config)


def approached_targets(steps: list[Any]) -> set[str]:
    """The targets the ``approach`` steps of ``steps`` (repeats included) fly to."""
    out: set[str] = set()
    for st in steps:
        if isinstance(st, S.Repeat):
            out |= approached_targets(st.steps)
        elif getattr(st, "do", None) == "approach":
            out.add(st.target)
    return out


def _straight(hp: HoverPlan) -> ArmGoal:
    from tiltx_mission.mission.plan import ArmGoal

    return ArmGoal(hp.tilt_rad, hp.extension_at_hover_m, 0.0, hp.phi_rad)


__all__ = ["CalibratedPlanning", "approached_targets"]
