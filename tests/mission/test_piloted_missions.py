"""Piloted missions (``vehicle.control: pilot``, issue #25) in `validate`: every step that would
command the vehicle is refused, naming the step and where it is; the piloted steps are refused
in an autonomous mission; the arm moves only after a pilot_hold and a confirm; the mission ends
with the pilot's landing. (tests/mission/bad/piloted_*.yaml check the line numbers.)"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tiltx_mission.errors import ConfigError
from tiltx_mission.mission.plan import load_mission
from tiltx_mission.mission.schema import VEHICLE_COMMAND_STEPS

pytestmark = pytest.mark.compute

ROOT = Path(__file__).parents[2]

STEP_YAML = {
    "arm": "  - do: arm\n",
    "takeoff": "  - do: takeoff\n",
    "goto": "  - do: goto\n    north_m: 1\n    east_m: 0\n    down_m: -2\n",
    "approach": "  - do: approach\n    target: conduit\n",
    "hold": "  - do: hold\n",
    "land": "  - do: land\n",
    "return_to_launch": "  - do: return_to_launch\n",
    "throttle": "  - do: throttle\n    throttle: 0.3\n",
}

HEAD = """mission: p
vehicle:
  control: pilot
targets:
  conduit:
    point_ned_m: [4.0, 0.0, -2.0]
    direction_ned: [1, 0, 0]
steps:
  - do: preflight
  - do: await_pilot
"""


def test_every_vehicle_commanding_step_is_listed() -> None:
    assert set(STEP_YAML) == set(VEHICLE_COMMAND_STEPS)


@pytest.mark.parametrize("kind", sorted(STEP_YAML))
def test_piloted_mission_refuses_vehicle_commanding_step(tmp_path: Path, kind: str) -> None:
    f = tmp_path / "m.yaml"
    f.write_text(HEAD + STEP_YAML[kind] + "  - do: await_landing\n")
    with pytest.raises(ConfigError) as ei:
        load_mission(f)
    hit = [p for p in ei.value.problems if f"'{kind}' commands the vehicle, but this mission is piloted" in p]
    assert hit, ei.value.problems
    assert hit[0].startswith(f"{f}:11:"), hit[0]  # the step's line
    assert "steps[2]" in hit[0] or "steps.2" in hit[0] or "step 3" in hit[0], hit[0]


@pytest.mark.parametrize("mission", ["wall_inspection_piloted", "slice_cycle_flight_piloted"])
def test_shipped_piloted_missions_validate(mission: str) -> None:
    plan = load_mission(ROOT / "missions" / f"{mission}.yaml")
    kinds = [s.kind for s in plan.steps]
    assert not set(kinds) & VEHICLE_COMMAND_STEPS
    assert kinds[1] == "await_pilot" and kinds[-1] == "await_landing"
    assert plan.mission.vehicle.control == "pilot"


def test_piloted_hover_point_is_the_approach_hover_point() -> None:
    """The pilot is guided to the hover point the autonomous mission flies to."""
    auto = load_mission(ROOT / "missions" / "wall_inspection.yaml")
    piloted = load_mission(ROOT / "missions" / "wall_inspection_piloted.yaml")
    a = next(s for s in auto.steps if s.kind == "approach")
    p = next(s for s in piloted.steps if s.kind == "pilot_hold")
    assert p.target_ned_m == pytest.approx(a.target_ned_m) and p.yaw_rad == pytest.approx(a.yaw_rad)
    # the insertion is planned alike
    ai = next(s for s in auto.steps if s.kind == "insert")
    pi = next(s for s in piloted.steps if s.kind == "insert")
    assert pi.insert_distance_m == pytest.approx(ai.insert_distance_m)


def test_piloted_mission_must_end_with_the_landing(tmp_path: Path) -> None:
    f = tmp_path / "m.yaml"
    f.write_text(HEAD)
    with pytest.raises(ConfigError) as ei:
        load_mission(f)
    assert any("finish with 'await_landing'" in p for p in ei.value.problems), ei.value.problems


def test_validate_cli_names_the_step_without_a_traceback(tmp_path: Path) -> None:
    f = tmp_path / "m.yaml"
    f.write_text(HEAD + STEP_YAML["takeoff"] + "  - do: await_landing\n")
    r = subprocess.run([sys.executable, "-m", "tiltx_mission", "validate", str(f)], capture_output=True, text=True)
    assert r.returncode != 0
    assert "'takeoff' commands the vehicle" in r.stdout + r.stderr
    assert "Traceback" not in r.stdout + r.stderr
