from __future__ import annotations

import math
from pathlib import Path

import pytest

from tiltx_mission.errors import ConfigError
from tiltx_mission.profile import SERVO_ROLES, default_profile_path, load_profile

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute


def test_default_profile_loads_with_paper_values() -> None:
    p = load_profile()
    assert p.geometry.s_m == pytest.approx(0.131)
    assert p.geometry.extension_range_m == pytest.approx((0.0, 0.075))
    assert p.geometry.tilt_range_rad == pytest.approx((0.0, math.pi / 2))
    assert p.drives.worm_ratio == 35
    assert p.geometry.cable_angles_deg == (0, 120, 240)
    assert p.servos.ids == (1, 2, 3, 4, 5)
    assert [p.servos.axis(r).id for r in SERVO_ROLES] == [1, 2, 3, 4, 5]
    assert p.airframe.propeller_tip_radius_m == pytest.approx(0.377)


def test_placeholders_are_marked_in_the_shipped_file() -> None:
    text = default_profile_path().read_text()
    for key in (
        "section_length_mm",
        "cable_offset_mm",
        "leadscrew_pitch_mm",
        "spur_ratio",
        "spool_radius_mm",
    ):
        line = next(ln for ln in text.splitlines() if ln.strip().startswith(key))
        assert "PLACEHOLDER" in line, key


def _write_variant(tmp_path: Path, old: str, new: str) -> Path:
    text = default_profile_path().read_text()
    assert old in text
    f = tmp_path / "p.yaml"
    f.write_text(text.replace(old, new, 1))
    return f


@pytest.mark.parametrize(
    ("old", "new", "expect"),
    [
        (
            "telescope_fixed_length_mm: 131",
            "telescope_fixed_length_mm: -131",
            "geometry.telescope_fixed_length_mm",
        ),
        (
            "extension_min_mm: 0 ",
            "extension_min_mm: 80 ",
            "extension_min_mm (80.0) is above extension_max_mm",
        ),
        ("tilt_min_deg: 0 ", "tilt_min_deg: 95 ", "tilt_min_deg (95.0) is above tilt_max_deg"),
        ("worm_ratio: 35", "worm_ratioo: 35", "drives.worm_ratioo: unknown key"),
        ("spool_radius_mm: [6, 6, 6]", "spool_radius_mm: [6, -6, 6]", "spool_radius_mm[1] must be positive"),
        ("tendon3:   {id: 3,", "tendon3:   {id: 2,", "servo ids must be distinct"),
    ],
)
def test_bad_profiles_name_the_key_and_line(tmp_path: Path, old: str, new: str, expect: str) -> None:
    f = _write_variant(tmp_path, old, new)
    with pytest.raises(ConfigError) as ei:
        load_profile(f)
    msg = str(ei.value)
    assert expect in msg
    assert msg.startswith(f"{f}:")  # file:line:col first
    line = int(msg.split(":")[1])
    assert line > 1


def test_yaml_syntax_error_has_position(tmp_path: Path) -> None:
    f = tmp_path / "bad.yaml"
    f.write_text("name: x\ngeometry: [1, 2\n")
    with pytest.raises(ConfigError, match=r"bad.yaml:\d+:\d+: YAML syntax error"):
        load_profile(f)


def test_missing_file() -> None:
    with pytest.raises(ConfigError, match="no such file"):
        load_profile("/nonexistent/profile.yaml")
