"""The supervisor's piloted part on its own (``PilotedFlight``, supervisor/piloted.py): the
vehicle-ready judgement and the guidance's phases, pure (time passed in)."""

from __future__ import annotations

import pytest
from supervisor_helpers import ROOT

from tiltx_mission.messages import FlightMode, GuidanceCue, SafetyAction, SafetyDecision, VehicleState
from tiltx_mission.mission.plan import load_mission
from tiltx_mission.supervisor.piloted import PilotedFlight

pytestmark = pytest.mark.compute


def flying(t: float = 1.0, **kw: object) -> VehicleState:
    base: dict[str, object] = {"t_s": t, "connected": True, "armed": True, "in_air": True,
                               "flight_mode": FlightMode.posctl, "position_ned_m": (0.0, 0.0, -2.0), "yaw_rad": 0.0}  # fmt: skip
    base.update(kw)
    return VehicleState(**base)  # type: ignore[arg-type]


@pytest.fixture
def pilot() -> PilotedFlight:
    return PilotedFlight(load_mission(ROOT / "missions" / "wall_inspection_piloted.yaml").mission)


@pytest.mark.parametrize(
    ("kw", "why"),
    [
        ({"connected": False}, "no link"),
        ({"armed": False}, "not armed"),
        ({"in_air": False}, "not in the air"),
        ({"flight_mode": FlightMode.altctl}, "flight mode ALTCTL, the mission allows POSCTL"),
        ({"position_ned_m": None}, "no position estimate"),
        ({"position_ned_m": (0.0, 0.0, -0.5)}, "below vehicle.min_altitude_m"),
        ({}, None),
    ],
)
def test_vehicle_ready(pilot: PilotedFlight, kw: dict[str, object], why: str | None) -> None:
    got = pilot.ready_problem(flying(**kw))
    assert (got is None) if why is None else (got is not None and why in got), got


def test_guidance_phases_and_the_failsafe(pilot: PilotedFlight) -> None:
    vs = flying()
    assert pilot.guidance(0.0, vs, None, 0.15, 0.0, 3.0) is None  # nothing before await_pilot
    pilot.waiting()
    g = pilot.guidance(0.0, flying(position_ned_m=(0.0, 0.0, -0.5)), None, 0.15, 0.0, 3.0)
    assert g is not None and g.cue == GuidanceCue.take_off and g.down_m == pytest.approx(-1.5)
    assert "TAKE OFF IN POSCTL, HOVER AT 2.0 m" in g.text
    assert pilot.allowed_modes_now() is None
    pilot.ready(1.0)
    assert pilot.allowed_modes_now() == frozenset({FlightMode.posctl})
    pilot.guide_to("conduit", (3.59, 0.0, -2.04), 0.0)
    g = pilot.guidance(2.0, vs, (3.59, 0.0, -2.04), 0.15, 0.0, 3.0)
    assert g is not None and g.cue == GuidanceCue.fly_to and g.forward_m == pytest.approx(3.59)
    d = SafetyDecision(t_s=3.0, rule="drift", reason="far", actions=[SafetyAction.retract_arm])
    loud = pilot.failsafe(d, arm_stowed=False)
    assert "HOLD, the arm retracts" in loud
    g = pilot.guidance(3.1, vs, (3.59, 0.0, -2.04), 0.15, 0.0, 3.0)
    assert g is not None and g.cue == GuidanceCue.hold and g.text == "HOLD: ARM RETRACTING" and g.message == loud
    assert pilot.note("failsafe_retract_started") is None
    land = pilot.note("failsafe_retract_done")
    assert land is not None and "LAND NOW" in land
    g = pilot.guidance(5.0, vs, (3.59, 0.0, -2.04), 0.15, 0.0, 3.0)
    assert g is not None and g.cue == GuidanceCue.land and g.text == "LAND"


def test_a_failsafe_with_the_arm_stowed_lands_at_once(pilot: PilotedFlight) -> None:
    """Nothing to retract (the retract does nothing and ends no retract): LAND now, not a hold
    that would wait for a retract that never comes."""
    pilot.waiting()
    pilot.ready(1.0)
    d = SafetyDecision(t_s=3.0, rule="step_failed", reason="timed out", actions=[SafetyAction.retract_arm])
    assert "LAND NOW" in pilot.failsafe(d, arm_stowed=True)
    g = pilot.guidance(3.1, flying(), None, 0.15, 0.0, 3.0)
    assert g is not None and g.cue == GuidanceCue.land


def test_a_retract_that_failed_still_lands(pilot: PilotedFlight) -> None:
    pilot.waiting()
    pilot.failsafe(SafetyDecision(t_s=3.0, rule="servo_fault", reason="x", actions=[SafetyAction.retract_arm]), False)
    msg = pilot.note("failsafe_retract_failed")
    assert msg is not None and "LAND WITH CARE" in msg
