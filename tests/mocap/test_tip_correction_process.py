"""The closed-loop tip correction on a calibrated profile runs the physical model in a worker
process (never in a thread of the supervisor's: it held the GIL against the event loop), and a
correction there is the one the supervisor's process would have made; the bring-up starts that
worker early only for a plan whose correction will use it."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from tiltx_mission.kinematics.solver_process import SolverProcess, needs_process
from tiltx_mission.kinematics.tip import TipCorrector, TipSolver
from tiltx_mission.mocap.tip_correction import _predict, _update, corrects_on_worker
from tiltx_mission.profile import default_profile


async def test_a_correction_in_the_worker_process_is_the_one_made_here() -> None:
    p = default_profile()
    cal = p.model_copy(update={"name": "shipped-arm-model", "calibrated": True})
    assert needs_process(cal) and not needs_process(p)
    c0 = (np.radians(90.0), 0.04, 2.0, 0.3)
    here = TipSolver(cal)
    target = here.predict_u(np.array(c0))
    proc = SolverProcess(cal)
    try:
        there = await proc.call(_predict, np.array(c0))
        assert await proc.pid() != os.getpid()
        np.testing.assert_allclose(there, target, atol=1e-6)
        measured = target + np.array([4e-3, -2e-3, 1e-3])  # the arm missed by 4.6 mm
        a = TipCorrector(here, target, c0[0])
        b = TipCorrector(None, target, c0[0])  # type: ignore[arg-type]  # (the worker's solver is used)
        nxt_a = a.update(measured, c0)
        nxt_b, b = await proc.call(_update, b, measured, c0)
        assert nxt_a is not None and nxt_b is not None
        np.testing.assert_allclose(nxt_b, nxt_a, atol=1e-5)
        assert b.errors_m == a.errors_m and b.corrections == 1 and b.solver is None
        assert proc.calls == 3  # (pid, predict, update): each in the worker
        np.testing.assert_allclose(b.aim_u, a.aim_u)
        # the second correction learns from the first (Broyden), in the worker as here
        m2 = measured - np.array([3e-3, -1e-3, 0.5e-3])
        nxt_a2 = a.update(m2, nxt_a)
        nxt_b2, b = await proc.call(_update, b, m2, nxt_b)
        np.testing.assert_allclose(b.gain, a.gain, atol=1e-9)
        assert (nxt_a2 is None) == (nxt_b2 is None)
        if nxt_a2 is not None:
            np.testing.assert_allclose(nxt_b2, nxt_a2, atol=1e-5)
    finally:
        proc.close()


def test_the_bring_up_starts_the_worker_only_for_a_closed_loop_target_on_a_calibrated_profile(
    tmp_path: Path,
) -> None:
    """``corrects_on_worker``: the plan has a closed-loop ``tip_target``, the profile is calibrated
    and motion capture runs (else the correction never calls the worker: no process is started)."""
    from tiltx_mission.analysis.calibration import write_profile
    from tiltx_mission.mission.plan import load_mission

    missions = Path(__file__).parents[1] / "calibration" / "missions"
    p = default_profile()
    cal = write_profile(p.model_copy(update={"name": "shipped-arm-model", "calibrated": True}), tmp_path / "cal.yaml")
    closed = load_mission(missions / "bench_tip_closed_loop.yaml", profile=cal)
    tap = object()  # (the run's tip track: only whether there is one counts)
    assert corrects_on_worker(closed, tap)
    assert not corrects_on_worker(closed, None)  # no motion capture: the step stays open loop
    assert not corrects_on_worker(load_mission(missions / "bench_tip_closed_loop.yaml"), tap)  # default profile
    text = (missions / "bench_tip_closed_loop.yaml").read_text().replace("closed_loop: true", "closed_loop: false")
    (tmp_path / "open.yaml").write_text(text)
    assert not corrects_on_worker(load_mission(tmp_path / "open.yaml", profile=cal), tap)
