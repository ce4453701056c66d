"""End to end: a `tip_target` with `closed_loop: true` on the emulated bench. With a calibrated
profile (here the shipped arm's own model) the tip lands within 2 mm at once; with the shipped
profile (constant curvature) the corrections are bounded and logged, each with its error."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tiltx_mission.analysis.calibration import write_profile
from tiltx_mission.analysis.logio import load_log
from tiltx_mission.flightlog import read_typed
from tiltx_mission.flightlog.audit import audit_file
from tiltx_mission.mocap.align import relative_track
from tiltx_mission.profile import default_profile

# serial: the emulated bench's mocap frames must come without a 75 ms wall-clock gap (0.3 s of mission
# time at --time-scale 4) at the end of the step (a busy neighbour left that window empty): it runs
# alone (tests/run_suite.sh).
pytestmark = pytest.mark.serial

MISSION = Path(__file__).parent / "missions" / "bench_tip_closed_loop.yaml"
TARGET = np.array([178.8, 29.3, -396.7]) / 1000


def _run(tmp_path: Path, *extra: str) -> tuple[Path, list]:  # type: ignore[type-arg]
    log = tmp_path / "run.mcap"
    r = subprocess.run(
        [sys.executable, "-m", "tiltx_mission", "run", str(MISSION), "--auto-confirm", "--time-scale", "4",
         "--log", str(log), "--no-link", "-q", *extra],
        capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    assert not audit_file(log).violations
    events = [x.msg for x in read_typed(log) if x.topic == "/mission/events"]
    return log, [e for e in events if e.kind in ("tip_correction", "tip_correction_done")]


@pytest.mark.slow
def test_closed_loop_with_the_calibrated_model_lands_within_2_mm(tmp_path: Path) -> None:
    p = default_profile()
    cal = write_profile(p.model_copy(update={"name": "shipped-arm-model", "calibrated": True}),
                        tmp_path / "cal.yaml")  # fmt: skip
    log, ev = _run(tmp_path, "--profile", str(cal))
    done = ev[-1]
    assert done.kind == "tip_correction_done" and done.data["within_tolerance"] is True, [e.message for e in ev]
    errs = done.data["errors_m"]
    assert len(errs) == 1 and errs[0] < 2e-3  # open loop already: the calibrated model lands it
    # the mocap says so too, at the end of the step
    data = load_log(log)
    t, pos, _ = relative_track(data.mocap)
    t_done = done.t_s
    near = pos[(t > t_done - 0.3) & (t <= t_done)]
    assert len(near) and np.linalg.norm(near.mean(axis=0) - TARGET) < 2e-3


@pytest.mark.slow
def test_closed_loop_on_constant_curvature_is_bounded_and_logged(tmp_path: Path) -> None:
    _, ev = _run(tmp_path)
    its = [e for e in ev if e.kind == "tip_correction"]
    done = ev[-1]
    assert done.kind == "tip_correction_done"
    assert 1 <= len(its) <= 6 and [e.data["iteration"] for e in its] == list(range(len(its)))
    assert its[0].data["error_m"] > 5e-3  # constant curvature misses the physical arm's tip
    errs = done.data["errors_m"]
    assert errs == [e.data["error_m"] for e in its]
    if done.data["within_tolerance"]:
        assert errs[-1] <= 2e-3
    else:
        assert len(its) == 6 and "corrections" in done.message
    assert min(errs) < errs[0]  # the corrections help
