"""Closed-loop tip correction with live motion capture (a ``tip_target`` with ``closed_loop: true``).

After the step's move, the executor calls :func:`correct_tip`: it waits for the arm to settle,
averages the mocap tip (``T_UE`` of the live {U} and {E} bodies, :class:`~.sim_bench.TipTap`)
over a short window, and, while the tip is more than 2 mm from the target, moves the arm to the
configuration of :class:`~tiltx_mission.kinematics.tip.TipCorrector` (the IK aimed past the
target by the learned error; on the calibrated physical model when the profile has one), at most
5 corrections. Every measurement is a ``tip_correction`` event with the error; the last one says
whether the tip is within tolerance, or why not (no mocap, the corrections used up). The step does
not fail on a miss: the arm stays at the best configuration measured.

The target: the step's ``point_u_mm``, or for a named target the tip the plan's model predicts for
the step's goal (the point it aimed at).

On a calibrated profile the model's statics run in the run's worker process
(``Supervisor.solver_process``, :class:`~tiltx_mission.kinematics.solver_process.SolverProcess`,
shared with the controller's insertion lines), never in the supervisor's: a thread holds the GIL
against the loop (the servo ticks, the state records). The bring-up starts that worker before
the mission when :func:`corrects_on_worker` says a step will need it, so the first correction
does not wait for a process to start; a constant-curvature profile's closed form is cheap enough
to call on the loop (and no process is started).
"""

from __future__ import annotations

import asyncio
import math
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from tiltx_mission.kinematics.solver_process import SolverProcess, needs_process
from tiltx_mission.kinematics.tip import TipCorrector, TipSolver
from tiltx_mission.messages import ArmConfig, EventLevel

if TYPE_CHECKING:
    from tiltx_mission.mission.plan import Plan

SETTLE_S = 0.3
"""mission seconds after a move before the tip is measured"""
WINDOW_S = 0.3
"""mission seconds of mocap frames averaged per measurement"""
WAIT_WALL_S = 3.0
"""wall seconds to wait for the frames of a window (the emulated bench delivers in batches)"""
TOLERANCE_M = 2e-3
MAX_ITERATIONS = 5


def corrects_on_worker(plan: Plan, mocap_tip: Any) -> bool:
    """Whether a run of ``plan`` will correct a tip in the worker process: a ``tip_target`` with
    ``closed_loop: true`` on a calibrated profile, with live motion capture (``mocap_tip``, the
    run's tip track; without it the step stays open loop)."""
    return (
        mocap_tip is not None
        and needs_process(plan.profile)
        and any(s.kind == "tip_target" and getattr(s.step, "closed_loop", False) for s in plan.steps)
    )


async def measure_tip(ex: Any, tap: Any) -> np.ndarray | None:
    """The mean mocap tip in {U} over [now + SETTLE_S, + WINDOW_S], or None without frames."""
    clock = ex.clock
    t0 = clock.now() + SETTLE_S
    t1 = t0 + WINDOW_S
    await ex.pausable_sleep(SETTLE_S + WINDOW_S)
    deadline = time.monotonic() + WAIT_WALL_S
    while True:
        t, p = tap.since(t0)
        if len(t) and t.max() >= t1 - 1e-9:
            # no frame inside the window (a loaded machine: the emulated bench's frames came with a
            # gap) but later ones: the first frame after the window's start
            sel = t <= max(t1, float(t.min()))
            return np.asarray(p[sel].mean(axis=0), dtype=float)
        if time.monotonic() > deadline:
            return np.asarray(p.mean(axis=0), dtype=float) if len(t) else None
        await asyncio.sleep(0.02)


def _predict(solver: TipSolver, config: np.ndarray) -> np.ndarray:
    """In the worker process: the tip the model predicts for ``config``."""
    return np.asarray(solver.predict_u(config), dtype=float)


def _update(
    solver: TipSolver, corr: TipCorrector, measured: np.ndarray, current: tuple[float, float, float, float]
) -> tuple[tuple[float, float, float, float] | None, TipCorrector]:
    """In the worker process: one correction; the corrector comes and goes without its solver
    (the worker's own, whose warm start carries over)."""
    corr.solver = solver
    try:
        nxt = corr.update(measured, current)
    finally:
        corr.solver = None  # type: ignore[assignment]
    return nxt, corr


async def correct_tip(ex: Any, step: Any) -> TipCorrector | None:
    """Correct the tip of a finished ``tip_target`` step (see the module doc)."""
    sup = ex.sup
    tap = getattr(sup, "mocap_tip", None)
    if tap is None:
        sup.event(
            "mission",
            "tip_correction",
            "closed loop: no live motion capture (run --mocap-config, or the emulated bench): left open loop",
            level=EventLevel.warning,
        )
        return None
    profile = ex.plan.profile
    # the calibrated model's statics in the run's worker process (see the module doc); constant
    # curvature's closed form is cheap enough to call here
    if needs_process(profile):
        assert sup.solver_process is not None, "the run's worker process is made at bring-up"
        return await _correct(ex, step, step.goal, sup.solver_process, None)
    return await _correct(ex, step, step.goal, None, TipSolver(profile))


async def _correct(ex: Any, step: Any, goal: Any, proc: SolverProcess | None, solver: TipSolver | None) -> TipCorrector:
    sup = ex.sup
    tap = sup.mocap_tip
    c0 = (goal.tilt_rad, goal.extension_m, goal.kappa_per_m, goal.phi_rad)
    if step.step.point_u_mm is not None:
        target = np.asarray(step.step.point_u_mm, dtype=float) / 1000.0
    elif proc is not None:
        target = await proc.call(_predict, np.array(c0))
    else:
        assert solver is not None
        target = solver.predict_u(np.array(c0))
    corr = TipCorrector(solver, target, goal.tilt_rad, tolerance_m=TOLERANCE_M, max_iterations=MAX_ITERATIONS)  # type: ignore[arg-type]
    best: tuple[float, tuple[float, float, float, float]] = (math.inf, c0)
    current = c0
    while True:
        measured = await measure_tip(ex, tap)
        if measured is None:
            sup.event(
                "mission",
                "tip_correction",
                f"closed loop: no motion capture frames of the tip within {WAIT_WALL_S:g} s: stopped "
                f"after {corr.corrections} correction(s)",
                level=EventLevel.warning,
            )
            return corr
        if proc is not None:
            nxt, corr = await proc.call(_update, corr, measured, current)
        else:
            nxt = corr.update(measured, current)
        err = corr.errors_m[-1]
        if err < best[0]:
            best = (err, current)
        k = len(corr.errors_m) - 1
        data = {
            "iteration": k,
            "error_m": err,
            "target_u_m": [float(x) for x in corr.target_u],
            "measured_u_m": [float(x) for x in measured],
            "config": list(current),
        }
        sup.event("mission", "tip_correction", f"closed loop: iteration {k}, tip {err * 1e3:.2f} mm from the target",
                  data=data)  # fmt: skip
        if nxt is None:
            break
        current = nxt
        sup.latch.check("closed-loop tip correction")
        await sup.controller.move_to(ArmConfig(tilt_rad=nxt[0], extension_m=nxt[1], kappa_per_m=nxt[2], phi_rad=nxt[3]))
    if corr.done:
        msg = f"closed loop: tip within {TOLERANCE_M * 1e3:g} mm ({corr.errors_m[-1] * 1e3:.2f} mm) after {corr.corrections} correction(s)"
        level = EventLevel.info
    else:
        why = "; ".join(dict.fromkeys(corr.reasons)) or "the arm does not follow the corrections closely enough"
        msg = (
            f"closed loop: tip still {corr.errors_m[-1] * 1e3:.2f} mm from the target after {corr.corrections} "
            f"corrections (best {best[0] * 1e3:.2f} mm): {why}"
        )
        level = EventLevel.warning
        if best[1] != current and best[0] < corr.errors_m[-1]:
            c = best[1]
            await sup.controller.move_to(ArmConfig(tilt_rad=c[0], extension_m=c[1], kappa_per_m=c[2], phi_rad=c[3]))
    sup.event("mission", "tip_correction_done", msg, level=level,
              data={"errors_m": corr.errors_m, "within_tolerance": corr.done})  # fmt: skip
    return corr


__all__ = ["MAX_ITERATIONS", "TOLERANCE_M", "correct_tip", "corrects_on_worker", "measure_tip"]
