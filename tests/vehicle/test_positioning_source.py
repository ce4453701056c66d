"""The mission's positioning source (vehicle.positioning) and `validate`'s warning when a hold
or drift tolerance is tighter than that source lets PX4 hold (issue 15, item 6)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from pydantic import ValidationError

from tiltx_mission.commands.validate import tolerance_warnings
from tiltx_mission.mission.schema import Mission
from tiltx_mission.vehicle.hold import HOLD_ACCURACY_M

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute

ROOT = Path(__file__).parents[2]
SITL_MISSIONS = sorted((ROOT / "tests" / "sitl" / "missions").glob("*.yaml"))


def mission(vehicle: dict[str, object], failsafe: dict[str, object] | None = None, **extra: object) -> Mission:
    return Mission.model_validate(
        {
            "mission": "m",
            "vehicle": vehicle,
            "failsafe": failsafe or {},
            "steps": [{"do": "preflight"}, {"do": "hold", "tolerance_m": 0.2}],
            **extra,
        }
    )


def test_the_positioning_source_is_explicit_and_gps_by_default() -> None:
    assert Mission.model_validate({"mission": "m", "steps": [{"do": "preflight"}]}).vehicle.positioning == "gps"
    for source in ("gps", "rtk", "mocap-vision"):
        assert mission({"positioning": source}).vehicle.positioning == source
    with pytest.raises(ValidationError):
        mission({"positioning": "compass"})
    assert HOLD_ACCURACY_M["gps"] > HOLD_ACCURACY_M["rtk"] > HOLD_ACCURACY_M["mocap-vision"] > 0


def test_tolerances_tighter_than_the_source_are_warned_about() -> None:
    m = mission({"positioning": "gps", "hold_tolerance_m": 0.15}, {"drift_tolerance_m": 0.25})
    warnings = tolerance_warnings(m)
    assert len(warnings) == 3, warnings  # the vehicle's hold, the drift rule, the hold step's own
    assert any(w.startswith("vehicle.hold_tolerance_m 0.15 m is tighter than a gps vehicle holds") for w in warnings)
    assert any(w.startswith("failsafe.drift_tolerance_m 0.25 m") for w in warnings)
    assert any(w.startswith("steps[1].tolerance_m 0.2 m") for w in warnings)
    assert all("\n" not in w for w in warnings)
    assert tolerance_warnings(mission({"positioning": "mocap-vision", "hold_tolerance_m": 0.15})) == []
    assert tolerance_warnings(mission({"positioning": "gps"}, flies=False)) == []  # a bench does not hold


def test_validate_prints_the_warning_and_still_passes(tmp_path: Path) -> None:
    text = (ROOT / "missions" / "wall_inspection.yaml").read_text()
    gps = tmp_path / "wall_gps.yaml"
    gps.write_text(text.replace("positioning: mocap-vision", "positioning: gps"))
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "tiltx_mission",
            "validate",
            "-q",
            str(gps),
            str(ROOT / "missions" / "wall_inspection.yaml"),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    lines = r.stderr.splitlines()
    assert any(ln.startswith(f"{gps}: warning: vehicle.hold_tolerance_m 0.15 m") for ln in lines), r.stderr
    assert not any("wall_inspection.yaml: warning" in ln for ln in lines), r.stderr  # mocap-vision: 0.15 m is fine
    assert "Traceback" not in r.stderr


@pytest.mark.parametrize("path", SITL_MISSIONS, ids=[p.stem for p in SITL_MISSIONS])
def test_sitl_missions_use_a_gps_vehicles_tolerance(path: Path) -> None:
    """The SITL missions fly SIH, a GPS vehicle: their tolerances are a GPS vehicle's."""
    from tiltx_mission.mission.plan import load_mission

    m = load_mission(path).mission
    if not m.flies:
        return  # a bench mission does not hold
    assert m.vehicle.positioning == "gps"
    assert tolerance_warnings(m) == []
