"""A landing gear too short for the arm straight down (issue #16, "the arm and the ground"): the
stow is chosen to clear the ground (ArmModel.stowed), the emulated arm starts there, and a whole
run — completed, or ended by a failsafe that retracts before the vehicle returns — starts and
ends with the arm at that stow, its tip above the ground (`log audit`'s ground rule, from the
log's gear height, passes: run_mission audits every log)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from supervisor_helpers import SHORT, run_mission

from tiltx_mission.profile import default_profile_path

GEAR_MM = 250.0
STOW_DEG = 62.0  # the smallest whole-degree tilt whose tip clears the ground by 50 mm on 250 mm


def _short_gear_profile(tmp_path: Path) -> Path:
    text = default_profile_path().read_text().replace("  gear_height_mm: 450 ", f"  gear_height_mm: {GEAR_MM:g} ")
    p = tmp_path / "short_gear.yaml"
    p.write_text(text)
    return p


@pytest.mark.slow
@pytest.mark.parametrize(
    ("fault", "code", "action"),
    [(None, 0, None), ("battery:0.2@step=dwell", 4, "return_to_launch")],
    ids=["completes", "battery_failsafe"],
)
def test_a_short_gear_run_starts_and_ends_at_the_ground_stow(
    tmp_path: Path, fault: str | None, code: int, action: str | None
) -> None:
    prof = _short_gear_profile(tmp_path)
    r = run_mission(
        tmp_path, SHORT, "--time-scale", "5", "--profile", str(prof), *(["--fault", fault] if fault else [])
    )
    assert r.code == code, r.stdout + r.stderr
    states = [x.msg for x in r.records("/manipulator/state")]
    vehicle = [x.msg for x in r.records("/vehicle/state")]
    live = [ms for ms in states if all(s.torque_enabled for s in ms.servos)]  # the controller active
    assert len(live) > 10
    for ms in (live[0], live[-1]):
        assert ms.stowed is True
        assert ms.commanded is not None and math.degrees(ms.commanded.tilt_rad) == pytest.approx(STOW_DEG, abs=0.1)
    # in the air the arm left the stow: the mission's tilt 45° (below the stow) and extension 30 mm
    cmds = [ms.commanded for ms in live if ms.commanded is not None]
    assert min(math.degrees(c.tilt_rad) for c in cmds) == pytest.approx(45.0, abs=0.5)
    assert max(c.extension_m for c in cmds) == pytest.approx(0.030, abs=1e-3)
    # the vehicle stood on the gear at both ends (the audit judged the tip there)
    assert not vehicle[0].in_air and not vehicle[-1].in_air
    kinds = r.kinds()
    if action is not None:
        i_done = kinds.index("failsafe_retract_done")
        cmds = [e for e in r.events() if e.kind == "vehicle_command" and e.data.get("failsafe")]
        assert [e.data["command"] for e in cmds] == [action]
        assert r.events().index(cmds[0]) > i_done


def test_the_shipped_profile_stows_straight_down() -> None:
    from tiltx_mission.kinematics import ArmModel
    from tiltx_mission.profile import load_profile

    assert ArmModel(load_profile(None)).stowed.tilt_rad == 0.0
