"""The arm and the ground (issue #16): the tip's height above the ground from the hub height and
forward kinematics, and the plan's checks of takeoff, landing, low flight and the retract sweep."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from tiltx_mission.kinematics import ArmModel
from tiltx_mission.mission.ground import lowest, sweep, tip_heights_above_ground_m
from tiltx_mission.mission.plan import MissionError, load_mission
from tiltx_mission.profile import default_profile_path, load_profile

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute

ROOT = Path(__file__).resolve().parents[2]
SHORT = ROOT / "tests/supervisor/missions/short_flight.yaml"


def _profile(tmp_path: Path, gear_mm: float, stow_tilt_deg: float | None = None) -> Path:
    text = default_profile_path().read_text()
    text = text.replace("  gear_height_mm: 450 ", f"  gear_height_mm: {gear_mm:g} ")
    assert f"gear_height_mm: {gear_mm:g}" in text
    if stow_tilt_deg is not None:
        text = text.replace("geometry:\n", f"geometry:\n  stow_tilt_deg: {stow_tilt_deg:g}\n", 1)
    p = tmp_path / "profile.yaml"
    p.write_text(text)
    return p


def test_stowed_tip_hangs_hinge_plus_telescope_plus_section_below_the_hub() -> None:
    model = ArmModel(load_profile(None))
    g = model.profile.geometry
    below = (g.hinge_offset.z_mm + g.telescope_fixed_length_mm + g.section_length_mm) / 1000.0
    assert below == pytest.approx(0.371)
    h = tip_heights_above_ground_m(model, np.array([[0.0, 0.0, 0.0, 0.0]]), 0.45)
    assert h[0] == pytest.approx(0.45 - below)
    # at tilt 90 the straight arm points forward: the tip is at the hinge's height
    h90 = tip_heights_above_ground_m(model, np.array([[math.pi / 2, 0.0, 0.0, 0.0]]), 0.45)
    assert h90[0] == pytest.approx(0.45 - g.hinge_offset.z_mm / 1000.0)


def test_sweep_and_lowest() -> None:
    model = ArmModel(load_profile(None))
    path = sweep([math.pi / 2, 0.075, 0.0, 0.0], [0.0, 0.075, 0.0, 0.0], 13)
    assert path.shape == (13, 4) and path[0, 0] == pytest.approx(math.pi / 2) and path[-1, 0] == 0.0
    h, cfg, by = lowest(model, path, 1.0)
    assert cfg[0] == 0.0 and by == "constant_curvature"  # straight down is the lowest
    assert h == pytest.approx(1.0 - 0.371 - 0.075)


def test_clearing_tilt() -> None:
    model = ArmModel(load_profile(None))
    t = model.clearing_tilt_rad(0.25, 0.05)
    assert t is not None and math.degrees(t) == pytest.approx(round(math.degrees(t)))  # whole degrees
    h_at = tip_heights_above_ground_m(model, np.array([[t, 0.0, 0.0, 0.0]]), 0.25)[0]
    h_before = tip_heights_above_ground_m(model, np.array([[t - math.radians(1), 0.0, 0.0, 0.0]]), 0.25)[0]
    assert h_at >= 0.05 > h_before
    assert model.clearing_tilt_rad(0.45, 0.05) == 0.0  # the default gear: straight down clears
    assert model.clearing_tilt_rad(0.02, 0.05) is None  # the hinge itself is 40 mm below the hub


def test_the_shipped_missions_clear_the_ground_with_the_default_gear() -> None:
    for m in [*sorted((ROOT / "missions").glob("*.yaml")), SHORT]:
        plan = load_mission(m)
        assert ArmModel(plan.profile).stowed.tilt_rad == 0.0  # straight down: it clears


def test_short_landing_gear_gets_a_stow_that_clears_the_ground(tmp_path: Path) -> None:
    """On 250 mm of gear the arm straight down would be 121 mm into the ground: the stow is the
    smallest whole-degree tilt whose tip clears it by min_ground_clearance_mm (62°), and the plan's
    takeoff, landing and retract sweeps pass with it; validate says so."""
    import subprocess
    import sys

    prof = _profile(tmp_path, 250)
    plan = load_mission(SHORT, profile=prof)
    model = ArmModel(plan.profile)
    st = model.stowed
    assert math.degrees(st.tilt_rad) == pytest.approx(62.0)
    assert (st.extension_m, st.kappa_per_m) == (0.0, 0.0)
    h = tip_heights_above_ground_m(model, np.array([st.as_tuple()]), 0.25)[0]
    assert h >= 0.05 and h - 0.05 < 0.01
    out = subprocess.run(
        [sys.executable, "-m", "tiltx_mission", "validate", str(SHORT), "--profile", str(prof)],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert out.returncode == 0, out.stderr
    assert (
        "stow: tilt 62 deg, chosen so that the tip clears the ground by 50 mm on 250 mm of landing gear" in out.stdout
    )


def test_a_stow_set_in_the_profile_that_does_not_clear_is_refused(tmp_path: Path) -> None:
    with pytest.raises(MissionError) as e:
        load_mission(SHORT, profile=_profile(tmp_path, 250, stow_tilt_deg=0))
    text = "\n".join(e.value.problems)
    assert "'takeoff': the arm's tip would come to -121 mm above the ground on the ground" in text
    assert "'land'" in text
    assert "gear_height_mm 250" in text and "a stow at tilt 62 deg or more would clear it" in text


def test_gear_too_short_for_any_stow_is_refused(tmp_path: Path) -> None:
    with pytest.raises(MissionError) as e:
        load_mission(SHORT, profile=_profile(tmp_path, 60))
    assert "no tilt clears it: the landing gear is too short for the arm" in "\n".join(e.value.problems)


def test_a_stow_outside_the_tilt_range_is_a_profile_error(tmp_path: Path) -> None:
    from tiltx_mission.errors import ConfigError

    with pytest.raises(ConfigError, match=r"stow_tilt_deg \(120\) is outside the tilt range"):
        load_profile(_profile(tmp_path, 450, stow_tilt_deg=120))


def test_low_hover_with_the_arm_down_and_the_drift_allowed(tmp_path: Path) -> None:
    mission = tmp_path / "low.yaml"
    mission.write_text(
        """
mission: low_hover
flies: true
vehicle:
  takeoff_altitude_m: 1.0
  hold_stable_s: 1
failsafe:
  drift_tolerance_m: 1.0
steps:
  - do: preflight
  - do: arm
  - do: takeoff
  - do: hold
  - do: extend
    extension_mm: 75
  - do: stow
  - do: land
"""
    )
    with pytest.raises(MissionError) as e:
        load_mission(mission)
    (problem,) = e.value.problems
    assert "low.yaml:15:5:" in problem and "steps[4].extension_mm" in problem
    assert "'extend'" in problem and "at 0.45 m of hub height (drift included)" in problem
    # the same with the tolerance of a tight hold is fine
    mission.write_text(mission.read_text().replace("drift_tolerance_m: 1.0", "drift_tolerance_m: 0.3"))
    load_mission(mission)
