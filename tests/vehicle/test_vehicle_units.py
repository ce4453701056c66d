"""Pure parts of the vehicle package: PX4 projection, PX4 custom modes, fault specs, URLs."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from tiltx_mission.errors import UserError
from tiltx_mission.messages import FlightMode
from tiltx_mission.vehicle import check_url
from tiltx_mission.vehicle.geo import EARTH_RADIUS_M, global_to_ned, ned_to_global
from tiltx_mission.vehicle.px4_modes import MODE_TO_PX4, decode_custom_mode, decode_set_mode, encode_custom_mode
from tiltx_mission.vehicle.sim import FAULT_KINDS, VehicleFault, fault_help
from tiltx_mission.vehicle.sim.links import parse_link_url

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute

HOME = (47.397742, 8.545594, 488.0)


def test_ned_to_global_known_offsets() -> None:
    lat, lon, alt = ned_to_global(*HOME, 0.0, 0.0, -10.0)
    assert (lat, lon, alt) == (HOME[0], HOME[1], 498.0)
    lat, _, _ = ned_to_global(*HOME, 100.0, 0.0, 0.0)
    assert lat - HOME[0] == pytest.approx(math.degrees(100.0 / EARTH_RADIUS_M), rel=1e-6)
    _, lon, _ = ned_to_global(*HOME, 0.0, 100.0, 0.0)
    assert lon - HOME[1] == pytest.approx(
        math.degrees(100.0 / EARTH_RADIUS_M) / math.cos(math.radians(HOME[0])), rel=1e-4
    )


@given(st.floats(-500, 500), st.floats(-500, 500), st.floats(-100, 0), st.floats(-80, 80), st.floats(-179, 179))
def test_projection_round_trip(n: float, e: float, d: float, lat0: float, lon0: float) -> None:
    lat, lon, alt = ned_to_global(lat0, lon0, 100.0, n, e, d)
    n2, e2, d2 = global_to_ned(lat0, lon0, 100.0, lat, lon, alt)
    assert n2 == pytest.approx(n, abs=1e-6) and e2 == pytest.approx(e, abs=1e-6) and d2 == pytest.approx(d, abs=1e-9)


def test_px4_custom_modes() -> None:
    assert encode_custom_mode(FlightMode.hold) == (4 << 16) | (3 << 24)
    assert encode_custom_mode(FlightMode.posctl) == 3 << 16
    assert encode_custom_mode(FlightMode.offboard) == 6 << 16
    for mode in MODE_TO_PX4:
        assert decode_custom_mode(encode_custom_mode(mode)) == mode
        assert decode_set_mode(*MODE_TO_PX4[mode]) == mode
    assert decode_custom_mode(99 << 16) == FlightMode.unknown
    assert decode_set_mode(3, 7) == FlightMode.posctl  # sub mode ignored outside AUTO


@pytest.mark.parametrize(
    ("spec", "kind", "value", "at"),
    [
        ("deny-arm", "deny-arm", None, None),
        ("gps-loss:5@30", "gps-loss", 5.0, 30.0),
        ("gps-loss", "gps-loss", None, None),
        ("battery:0.1@60", "battery", 0.1, 60.0),
        ("link-drop:4", "link-drop", 4.0, None),
        ("pilot-mode:posctl@40", "pilot-mode", "POSCTL", 40.0),
        ("pilot-mode:RTL", "pilot-mode", "RETURN_TO_LAUNCH", None),
        ("no-acks", "no-acks", None, None),
        ("no-acks:ARM", "no-acks", 400, None),
        ("no-acks:176", "no-acks", 176, None),
        ("force:1,-2.5,0", "force", (1.0, -2.5, 0.0), None),
        ("slow-acks:0.5", "slow-acks", 0.5, None),
    ],
)
def test_fault_specs(spec: str, kind: str, value: object, at: float | None) -> None:
    f = VehicleFault.parse(spec)
    assert (f.kind, f.value, f.at_s) == (kind, value, at)
    assert VehicleFault.parse(str(f)) == f


@pytest.mark.parametrize(
    ("spec", "problem"),
    [
        ("bogus", "unknown fault"),
        ("battery", "needs a value"),
        ("battery:1.5", "outside"),
        ("battery:x", "expected a number"),
        ("deny-arm:3", "takes no value"),
        ("gps-loss:5@-1", "negative"),
        ("gps-loss:5@soon", "seconds"),
        ("force:1,2", "three numbers"),
        ("pilot-mode:ACROBATIC", "unknown mode"),
        ("no-acks:FLY", "unknown command"),
    ],
)
def test_bad_fault_specs_name_the_problem(spec: str, problem: str) -> None:
    with pytest.raises(UserError) as ei:
        VehicleFault.parse(spec)
    assert problem in str(ei.value) and repr(spec) in str(ei.value) and "\n" not in str(ei.value)


def test_fault_help_lists_every_kind() -> None:
    text = fault_help()
    for kind in FAULT_KINDS:
        assert kind in text


@pytest.mark.parametrize(
    ("url", "kind", "host", "port"),
    [("udpout://127.0.0.1:14540", "udpout", "127.0.0.1", 14540), ("udpin:0.0.0.0:14580", "udpin", "0.0.0.0", 14580)],
)
def test_sim_link_urls(url: str, kind: str, host: str, port: int) -> None:
    u = parse_link_url(url)
    assert (u.kind, u.host, u.port) == (kind, host, port)


@pytest.mark.parametrize("url", ["udp://:14540", "udpout://127.0.0.1", "udpout://:x", "udpout://h:0", "tcp://h:1"])
def test_bad_sim_link_urls(url: str) -> None:
    with pytest.raises(UserError):
        parse_link_url(url)


def test_vehicle_urls() -> None:
    assert check_url(" udpin://0.0.0.0:14540 ") == "udpin://0.0.0.0:14540"
    assert check_url("serial:///dev/ttyAMA0:921600").startswith("serial://")
    assert check_url("tcpout://10.0.0.2:5760")


@pytest.mark.parametrize("order", ["landed_state_first", "in_air_first"])
def test_the_in_air_flag_follows_the_landed_state_whichever_stream_comes_first(order: str) -> None:
    """MAVSDK gives the landed state and the in-air flag (both from EXTENDED_SYS_STATE) on two
    streams; after a link loss they come back in any order. The state never has them disagree
    (a log once showed in_air True beside landed_state ON_GROUND, and `log audit` read the disarm
    after the landing as one in the air)."""
    import asyncio
    from types import SimpleNamespace

    from tiltx_mission.clock import FakeClock
    from tiltx_mission.vehicle.connection import VehicleEvents
    from tiltx_mission.vehicle.telemetry import Telemetry

    clock = FakeClock()
    t = Telemetry(clock, VehicleEvents(clock, 100, asyncio.new_event_loop()))
    t.on_armed(True)
    t.on_in_air(True)  # no landed state yet (a vehicle without EXTENDED_SYS_STATE): taken
    assert t.state.in_air is True
    t.on_landed_state(SimpleNamespace(name="IN_AIR"))
    assert t.state.in_air is True
    if order == "landed_state_first":
        t.on_landed_state(SimpleNamespace(name="ON_GROUND"))
        assert t.state.in_air is False and t.state.landed_state == "ON_GROUND"
        t.on_armed(False)
        t.on_in_air(False)
    else:
        t.on_in_air(False)
        t.on_armed(False)
        t.on_landed_state(SimpleNamespace(name="ON_GROUND"))
    s = t.state
    assert (s.armed, s.in_air, s.landed_state) == (False, False, "ON_GROUND")
    t.on_in_air(True)  # the other stream's older value, late: it does not flip the flag back
    assert t.state.in_air is False
    t.on_landed_state(SimpleNamespace(name="TAKING_OFF"))
    assert t.state.in_air is True
    t.on_landed_state(SimpleNamespace(name="UNKNOWN"))  # says nothing of the air
    assert t.state.in_air is True
