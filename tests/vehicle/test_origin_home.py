"""The origin of our positions against PX4's HOME_POSITION as PX4 SITL on external vision sent it.

PX4 (commander ``HomePosition``) may set its home's global position before its local one: the
first HOME_POSITION then has the vehicle's latitude/longitude and x, y, z = 0. On PX4 SITL on
mocap the vehicle stood 0.13 m north of the EKF origin; taking that home's local coordinates as
0 put our origin 0.13 m north of PX4's, and every goto 0.13 m off (the shipped missions' hold
figures p50 0.14 m). Pure: :class:`~tiltx_mission.vehicle.telemetry.Origin` is fed by hand.
"""

from __future__ import annotations

import math

import pytest

from tiltx_mission.vehicle.geo import global_to_ned, ned_to_global
from tiltx_mission.vehicle.telemetry import Origin

EKF_ORIGIN = (47.397742, 8.545594, 488.0)
STANDS = (2.0, -1.5, 0.0)
"""Where the vehicle stands in PX4's local frame (indoors: metres from the arena's origin)."""
STILL = (0.0, 0.0, 0.0)


def _px4_local(origin: Origin, lat: float, lon: float, alt: float) -> tuple[float, float, float]:
    """Where PX4 puts a goto target (its own projection about its EKF origin), relative to ours."""
    n, e, d = global_to_ned(*EKF_ORIGIN, lat, lon, alt)
    raw = origin.on_local((n, e, d), STILL, armed=True)
    return raw


def _vehicle_global() -> tuple[float, float, float]:
    return ned_to_global(*EKF_ORIGIN, *STANDS)


@pytest.mark.parametrize("order", ["local_first", "home_first"])
def test_a_home_with_zero_local_coordinates_is_where_the_vehicle_stands(order: str) -> None:
    o = Origin()
    if order == "local_first":
        o.on_local(STANDS, STILL, armed=False)
        o.on_home(_vehicle_global(), (0.0, 0.0, 0.0))
    else:  # the home came before any local position; the position, then our arming
        o.on_home(_vehicle_global(), (0.0, 0.0, 0.0))
        o.on_local(STANDS, STILL, armed=False)
    o.on_our_arming()
    assert o.home is not None
    # our origin is where the vehicle stands ...
    assert all(math.isclose(a, b, abs_tol=1e-9) for a, b in zip(o.home, _vehicle_global(), strict=True))
    assert o.on_local(STANDS, STILL, armed=True) == (0.0, 0.0, 0.0)
    # ... and a goto 3.6 m north of it is 3.6 m north in PX4's frame (it was 2 m, -1.5 m off)
    target = o.ned_to_global(3.6, 0.0, -2.0)
    got = _px4_local(o, *target)
    assert got == pytest.approx((3.6, 0.0, -2.0), abs=1e-6)


def test_the_later_consistent_home_moves_nothing() -> None:
    o = Origin()
    o.on_local(STANDS, STILL, armed=False)
    o.on_home(_vehicle_global(), (0.0, 0.0, 0.0))
    move = o.on_home(_vehicle_global(), STANDS)  # PX4 filled its local home as well
    assert move is None  # the same home: no home_changed


def test_after_the_latch_zero_local_coordinates_are_taken_as_they_come() -> None:
    """A valid home at PX4's local origin (a GPS vehicle armed where its EKF origin was set)."""
    o = Origin()
    home = EKF_ORIGIN
    o.on_local((0.0, 0.0, 0.0), STILL, armed=False)
    o.on_home(home, (0.0, 0.0, 0.0))
    o.on_our_arming()
    o.on_armed_changed(True)
    o.on_local((1.0, 0.5, 0.0), STILL, armed=True)  # flown, landed 1 m away, disarmed
    o.on_armed_changed(False)
    o.on_local((1.0, 0.5, 0.0), STILL, armed=False)
    move = o.on_home(home, (0.0, 0.0, 0.0))  # PX4 repeats its home: not moved
    assert move is None
    o.on_our_arming()  # the next arming latches where the vehicle stands now
    assert o.home is not None
    assert global_to_ned(*EKF_ORIGIN, *o.home) == pytest.approx((1.0, 0.5, 0.0), abs=1e-6)
