"""The guidance offsets in the vehicle's own frame (issue #25): body FRD rotated by the yaw only,
checked against geometry worked out by hand at several yaws, and the HOLD HERE decision."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tiltx_mission.messages import GuidanceCue
from tiltx_mission.mission.guidance import body_offset, guide, offset_text, wrap_pi

pytestmark = pytest.mark.compute

HOVER = (3.0, 1.0, -2.0)  # N, E, D


# vehicle at the origin, 2 m up, the hover point 3 m north, 1 m east, at the same height:
# (yaw deg, forward, right) as a pilot facing that way sees it
CASES = [
    (0.0, 3.0, 1.0),  # facing north: ahead 3, right 1
    (90.0, 1.0, -3.0),  # facing east: ahead 1 (east), the north point is to the left
    (180.0, -3.0, -1.0),  # facing south: behind 3, left 1
    (-90.0, -1.0, 3.0),  # facing west: behind 1, right 3 (north is to the right)
    (270.0, -1.0, 3.0),  # the same heading, another number
]


@pytest.mark.parametrize(("yaw_deg", "fwd", "right"), CASES, ids=[f"yaw{c[0]:g}" for c in CASES])
def test_offset_in_the_vehicle_frame_at_several_yaws(yaw_deg: float, fwd: float, right: float) -> None:
    f, r, d = body_offset((0.0, 0.0, -2.0), math.radians(yaw_deg), HOVER)
    assert f == pytest.approx(fwd, abs=1e-12)
    assert r == pytest.approx(right, abs=1e-12)
    assert d == pytest.approx(0.0, abs=1e-12)


def test_offset_at_45_degrees_and_down() -> None:
    # facing north-east, a point 1 m north-east and 0.5 m below: straight ahead, descend
    f, r, d = body_offset(
        (10.0, -5.0, -3.0), math.radians(45.0), (10.0 + 1 / math.sqrt(2), -5.0 + 1 / math.sqrt(2), -2.5)
    )
    assert (f, r, d) == pytest.approx((1.0, 0.0, 0.5), abs=1e-12)


@settings(max_examples=200, deadline=None)
@given(
    st.tuples(*[st.floats(-50, 50)] * 3),
    st.tuples(*[st.floats(-50, 50)] * 3),
    st.floats(-10.0, 10.0),
)
def test_offset_is_the_yaw_rotation_of_the_ned_offset(p: tuple[float, ...], t: tuple[float, ...], yaw: float) -> None:
    """The body offset rotated back by the yaw (NED = Rz(yaw) · FRD) is the NED offset, and its
    length is the distance."""
    f, r, d = body_offset(p, yaw, t)
    c, s = math.cos(yaw), math.sin(yaw)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    ned = rz @ np.array([f, r, d])
    np.testing.assert_allclose(ned, np.subtract(t, p), atol=1e-9)


def test_yaw_error_sign_and_wrap() -> None:
    # target yaw 10 deg, vehicle at 350 deg: turn right by 20 deg, not left by 340
    g = guide(0.0, (0.0, 0.0, -2.0), math.radians(350), HOVER, math.radians(10), tolerance_m=0.1,
              yaw_tolerance_rad=math.radians(5))  # fmt: skip
    assert g.yaw_error_rad == pytest.approx(math.radians(20))
    assert wrap_pi(math.radians(-190)) == pytest.approx(math.radians(170))
    assert "YAW RIGHT 20 deg" in g.text


def test_hold_here_within_tolerance_only_with_the_yaw() -> None:
    near = (HOVER[0] - 0.05, HOVER[1] + 0.03, HOVER[2] + 0.02)
    kw = {"tolerance_m": 0.15, "yaw_tolerance_rad": math.radians(10)}
    g = guide(1.0, near, math.radians(3), HOVER, 0.0, **kw)
    assert g.cue == GuidanceCue.hold_here and g.within_tolerance and g.text == "HOLD HERE"
    assert g.distance_m == pytest.approx(math.sqrt(0.05**2 + 0.03**2 + 0.02**2))
    turned = guide(1.0, near, math.radians(15), HOVER, 0.0, **kw)
    assert turned.cue == GuidanceCue.fly_to and not turned.within_tolerance and "YAW LEFT 15 deg" in turned.text
    far = guide(1.0, (HOVER[0] - 0.2, HOVER[1], HOVER[2]), 0.0, HOVER, 0.0, **kw)
    assert far.cue == GuidanceCue.fly_to and far.text.startswith("FORWARD 0.20 m")
    unknown = guide(1.0, None, None, HOVER, 0.0, **kw)
    assert unknown.forward_m is None and not unknown.within_tolerance and "NO POSITION" in unknown.text


def test_offset_text_largest_first() -> None:
    assert offset_text(-0.1, 0.42, -0.05, None) == "RIGHT 0.42 m  BACK 0.10 m  UP 0.05 m"
