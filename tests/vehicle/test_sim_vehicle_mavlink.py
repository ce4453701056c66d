"""The simulated vehicle on the wire, seen by a raw pymavlink client (what MAVSDK relies on)."""

from __future__ import annotations

import contextlib
import math
import socket
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mav
from vehicle_rig import free_port, next_system_id

from tiltx_mission.messages import FlightMode
from tiltx_mission.vehicle.px4_modes import MODE_TO_PX4, decode_custom_mode
from tiltx_mission.vehicle.sim import SimVehicle
from tiltx_mission.vehicle.sim.mavlink_extra import register as register_px4_messages

register_px4_messages()  # CURRENT_MODE


class Client:
    """A ground station on a UDP port the vehicle sends to (what QGC does): it heartbeats as a
    GCS (once a second while it listens or commands), without which PX4 sends it no STATUSTEXT."""

    def __init__(self, port: int | None = None, sysid: int = 245, mav_type: int | None = mav.MAV_TYPE_GCS) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port or 0))
        self.port = self.sock.getsockname()[1]
        self.peer: tuple[str, int] | None = None
        self.mav = mav.MAVLink(self, srcSystem=sysid, srcComponent=190)
        self.mav.robust_parsing = True
        self.target = 1
        self._last_beat = -math.inf
        self.mav_type = mav_type  # the heartbeat's MAV_TYPE (None: no heartbeats)
        self.history: list[Any] = []  # every message read, in order

    def beat(self, now: bool = False) -> None:
        """A heartbeat (a GCS's by default), at most one a second unless ``now`` (PX4 counts a
        GCS for 2.5 s after one)."""
        due = now or time.monotonic() - self._last_beat >= 1.0
        if self.mav_type is not None and self.peer is not None and due:
            self._last_beat = time.monotonic()
            self.mav.send(mav.MAVLink_heartbeat_message(self.mav_type, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))

    def write(self, buf: bytes) -> None:
        assert self.peer is not None, "nothing heard from the vehicle yet"
        self.sock.sendto(buf, self.peer)

    def messages(self, timeout_s: float) -> Iterator[Any]:
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            self.sock.settimeout(left)
            try:
                data, addr = self.sock.recvfrom(65536)
            except TimeoutError:
                return
            self.peer = addr
            self.beat()
            for m in self.mav.parse_buffer(data) or []:
                self.history.append(m)
                yield m

    def wait(self, kind: str, timeout_s: float = 5.0, where: Callable[[Any], bool] = lambda m: True) -> Any:
        for m in self.messages(timeout_s):
            if m.get_type() == kind and where(m):
                return m
        raise AssertionError(f"no {kind} within {timeout_s} s")

    def seen_or_wait(
        self, kind: str, timeout_s: float = 5.0, where: Callable[[Any], bool] = lambda m: True, since: int = 0
    ) -> Any:
        """Like :meth:`wait`, but a message read earlier (while waiting for another; from
        ``history[since]`` on) counts: PX4 sends a STATUSTEXT or CURRENT_MODE when it comes, the
        mode's HEARTBEAT later."""
        for m in self.history[since:]:
            if m.get_type() == kind and where(m):
                return m
        return self.wait(kind, timeout_s, where)

    def command(self, cmd: int, *params: float, timeout_s: float = 3.0) -> int:
        p = [*params, *([0.0] * (7 - len(params)))]
        self.beat()
        self.mav.send(mav.MAVLink_command_long_message(self.target, 1, cmd, 0, *p))
        return int(self.wait("COMMAND_ACK", timeout_s, lambda m: m.command == cmd).result)

    def command_acks(
        self,
        cmd: int,
        *params: float,
        n: int = 2,
        timeout_s: float = 2.0,
        is_int: bool = False,
        frame: int = mav.MAV_FRAME_GLOBAL_INT,
    ) -> list[int]:
        """Send a command and collect up to ``n`` COMMAND_ACKs for it within ``timeout_s``."""
        p = [*params, *([0.0] * (7 - len(params)))]
        self.beat()
        if is_int:
            self.mav.send(
                mav.MAVLink_command_int_message(self.target, 1, frame, cmd, 0, 0, *p[:4], int(p[4]), int(p[5]), p[6])
            )
        else:
            self.mav.send(mav.MAVLink_command_long_message(self.target, 1, cmd, 0, *p))
        acks = []
        self.texts: list[str] = []  # STATUSTEXTs seen meanwhile
        for m in self.messages(timeout_s):
            if m.get_type() == "STATUSTEXT":
                self.texts.append(m.text)
            if m.get_type() == "COMMAND_ACK" and m.command == cmd:
                acks.append(int(m.result))
                if len(acks) >= n:
                    break
        return acks

    def mode(self, timeout_s: float = 5.0) -> FlightMode:
        return decode_custom_mode(self.wait("HEARTBEAT", timeout_s).custom_mode)

    def wait_mode(self, mode: FlightMode, timeout_s: float = 10.0) -> None:
        self.wait("HEARTBEAT", timeout_s, lambda m: decode_custom_mode(m.custom_mode) == mode)

    def close(self) -> None:
        self.sock.close()


@contextlib.contextmanager
def sim_with_client(time_scale: float = 8.0, **sim_kw: Any) -> Iterator[tuple[SimVehicle, Client]]:
    """A started simulated vehicle sending to a raw MAVLink client (the client's first heartbeat
    seen), stopped and closed after. ``sim_kw`` goes to :class:`SimVehicle` (params, ...)."""
    client = Client()
    sim = SimVehicle([f"udpout://127.0.0.1:{client.port}"], system_id=next_system_id(), time_scale=time_scale, **sim_kw)
    client.target = sim.system_id
    sim.start()
    try:
        client.wait("HEARTBEAT")
        yield sim, client
    finally:
        sim.stop()
        client.close()


@pytest.fixture
def pair() -> Iterator[tuple[SimVehicle, Client]]:
    with sim_with_client(params={"COM_DISARM_PRFLT": 60.0}) as p:
        yield p


def set_mode(c: Client, mode: FlightMode) -> int:
    """DO_SET_MODE; PX4 main acks it twice (mavlink_receiver ACCEPTED, then commander): the
    commander's answer."""
    main, sub = MODE_TO_PX4[mode]
    acks = c.command_acks(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)
    assert len(acks) == 2 and acks[0] == mav.MAV_RESULT_ACCEPTED, acks
    return acks[1]


def test_heartbeat_is_px4_like(pair: tuple[SimVehicle, Client]) -> None:
    sim, c = pair
    hb = c.wait("HEARTBEAT")
    assert hb.get_srcSystem() == sim.system_id and hb.get_srcComponent() == 1
    assert hb.autopilot == mav.MAV_AUTOPILOT_PX4 and hb.type == mav.MAV_TYPE_QUADROTOR
    assert hb.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert decode_custom_mode(hb.custom_mode) == FlightMode.hold
    seen = {m.get_type() for m in c.messages(1.5)}
    for kind in (
        "SYS_STATUS",
        "GLOBAL_POSITION_INT",
        "LOCAL_POSITION_NED",
        "ATTITUDE",
        "ATTITUDE_QUATERNION",
        "EXTENDED_SYS_STATE",
        "BATTERY_STATUS",
        "GPS_RAW_INT",
    ):
        assert kind in seen, seen
    st = c.wait("SYS_STATUS")
    assert st.onboard_control_sensors_health & mav.MAV_SYS_STATUS_SENSOR_GPS
    assert st.onboard_control_sensors_health & mav.MAV_SYS_STATUS_PREARM_CHECK


def test_acks_are_idempotent_and_unknown_commands_unsupported(pair: tuple[SimVehicle, Client]) -> None:
    sim, c = pair
    assert c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    assert c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED  # a retry
    assert sim.armed
    c.wait("HEARTBEAT", where=lambda m: m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
    assert c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mav.MAV_RESULT_ACCEPTED
    assert c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mav.MAV_RESULT_ACCEPTED
    assert not sim.armed
    assert c.command(mav.MAV_CMD_DO_SET_CAM_TRIGG_DIST, 1) == mav.MAV_RESULT_UNSUPPORTED


def test_params_are_echoed_and_readable(pair: tuple[SimVehicle, Client]) -> None:
    sim, c = pair
    c.mav.send(mav.MAVLink_param_set_message(sim.system_id, 1, b"MIS_TAKEOFF_ALT", 4.5, mav.MAV_PARAM_TYPE_REAL32))
    pv = c.wait("PARAM_VALUE", where=lambda m: m.param_id == "MIS_TAKEOFF_ALT")
    assert pv.param_value == pytest.approx(4.5) and sim.param("MIS_TAKEOFF_ALT") == pytest.approx(4.5)
    c.mav.send(mav.MAVLink_param_request_read_message(sim.system_id, 1, b"RTL_RETURN_ALT", -1))
    pv = c.wait("PARAM_VALUE", where=lambda m: m.param_id == "RTL_RETURN_ALT")
    assert pv.param_value == pytest.approx(30.0) and pv.param_count == len(sim.params)


def test_requested_messages_and_message_intervals(pair: tuple[SimVehicle, Client]) -> None:
    sim, c = pair
    assert c.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == mav.MAV_RESULT_ACCEPTED
    av = c.wait("AUTOPILOT_VERSION")
    assert (
        av.capabilities & mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        and av.capabilities & mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    )
    assert c.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HOME_POSITION) == mav.MAV_RESULT_ACCEPTED
    home = c.wait("HOME_POSITION")
    assert home.latitude == round(sim.home[0] * 1e7) and home.altitude == round(sim.home[2] * 1000)
    # Switch GLOBAL_POSITION_INT off: none within a second after the ack.
    assert (
        c.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, -1)
        == mav.MAV_RESULT_ACCEPTED
    )
    kinds = [m.get_type() for m in c.messages(1.0)]
    assert "GLOBAL_POSITION_INT" not in kinds and "LOCAL_POSITION_NED" in kinds
    # And fast again: 50 ms.
    assert (
        c.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 50_000)
        == mav.MAV_RESULT_ACCEPTED
    )
    kinds = [m.get_type() for m in c.messages(1.0)]
    assert kinds.count("GLOBAL_POSITION_INT") >= 10
    assert c.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000) == mav.MAV_RESULT_UNSUPPORTED


def _take_off(sim: SimVehicle, c: Client, alt_m: float = 2.5) -> None:
    assert c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    nan = math.nan
    assert c.command(mav.MAV_CMD_NAV_TAKEOFF, nan, nan, nan, nan, nan, nan, nan) == mav.MAV_RESULT_ACCEPTED
    c.wait_mode(FlightMode.hold)
    assert sim.in_air and abs(sim.position_ned_m[2] + alt_m) < 0.3


def test_offboard_needs_setpoints_and_falls_back_to_hold(pair: tuple[SimVehicle, Client]) -> None:
    sim, c = pair
    _take_off(sim, c)
    assert set_mode(c, FlightMode.offboard) == mav.MAV_RESULT_TEMPORARILY_REJECTED  # no setpoint yet
    mask = 0b0000_1001_1111_1000  # position + yaw (velocity, acceleration, yaw rate ignored)

    def setpoint() -> None:
        c.mav.send(
            mav.MAVLink_set_position_target_local_ned_message(
                0, sim.system_id, 1, mav.MAV_FRAME_LOCAL_NED, mask, 2.0, 1.0, -3.0, 0, 0, 0, 0, 0, 0, 0.5, 0
            )
        )

    setpoint()
    assert set_mode(c, FlightMode.offboard) == mav.MAV_RESULT_ACCEPTED
    deadline = time.monotonic() + 10.0
    while math.dist(sim.position_ned_m, (2.0, 1.0, -3.0)) > 0.2:  # stream setpoints at ~20 Hz
        assert time.monotonic() < deadline, sim.position_ned_m
        setpoint()
        for _ in c.messages(0.05):
            pass
    assert sim.mode == FlightMode.offboard
    n = len(c.history)
    # The setpoints stop: PX4's failsafe holds after COM_OF_LOSS_T, the user's intention stays Offboard.
    c.wait_mode(FlightMode.hold, timeout_s=5.0)
    assert c.seen_or_wait("STATUSTEXT", where=lambda m: "failsafe activated" in m.text.lower(), since=n)
    cm = c.seen_or_wait("CURRENT_MODE", where=lambda m: decode_custom_mode(m.custom_mode) == FlightMode.hold, since=n)
    assert decode_custom_mode(cm.intended_custom_mode) == FlightMode.offboard


def test_disarm_refused_in_the_air_and_land_auto_disarms(pair: tuple[SimVehicle, Client]) -> None:
    sim, c = pair
    _take_off(sim, c)
    assert c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mav.MAV_RESULT_DENIED
    assert sim.armed
    assert c.command(mav.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan) == mav.MAV_RESULT_ACCEPTED
    c.wait_mode(FlightMode.land)
    c.wait("HEARTBEAT", 20.0, lambda m: not m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
    assert not sim.in_air and sim.position_ned_m[2] == 0.0


def test_armed_without_takeoff_auto_disarms() -> None:
    client = Client()
    sim = SimVehicle(
        [f"udpout://127.0.0.1:{client.port}"],
        system_id=next_system_id(),
        time_scale=8.0,
        params={"COM_DISARM_PRFLT": 4.0},
    )
    client.target = sim.system_id
    with sim:
        client.wait("HEARTBEAT")
        assert client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
        n = len(client.history)
        client.wait("HEARTBEAT", 10.0, lambda m: not m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
        assert client.seen_or_wait("STATUSTEXT", where=lambda m: "no takeoff" in m.text.lower(), since=n)
    client.close()


def test_udpin_link_and_two_outputs() -> None:
    """A vehicle listening (udpin, like PX4's GCS port) and sending to a second GCS at once."""
    listen_port = free_port()
    gcs2 = Client()
    sim = SimVehicle(
        [f"udpin://127.0.0.1:{listen_port}", f"udpout://127.0.0.1:{gcs2.port}"],
        system_id=next_system_id(),
        time_scale=8.0,
    )
    with sim:
        gcs2.wait("HEARTBEAT")
        gcs1 = Client()
        gcs1.peer = ("127.0.0.1", listen_port)
        gcs1.target = sim.system_id
        gcs1.mav.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
        assert gcs1.wait("HEARTBEAT").get_srcSystem() == sim.system_id  # answers whoever spoke
        assert gcs1.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
        # Both ground stations see it armed.
        gcs2.wait("HEARTBEAT", where=lambda m: m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
        gcs1.close()
    gcs2.close()


def test_scheduled_faults_and_motor_test(pair: tuple[SimVehicle, Client]) -> None:
    sim, c = pair
    sim.inject(f"battery:0.5@{sim.sim_time_s + 2.0}")
    c.wait("BATTERY_STATUS", 5.0, lambda m: m.battery_remaining == 50)
    # PX4 removed MAV_CMD_DO_MOTOR_TEST (2022): UNSUPPORTED, nothing spins.
    assert c.command(mav.MAV_CMD_DO_MOTOR_TEST, 1, mav.MOTOR_TEST_THROTTLE_PERCENT, 30, 5) == mav.MAV_RESULT_UNSUPPORTED
    assert sim.motor_test_throttle == {}
    # MAV_CMD_ACTUATOR_TEST (310): param1 value, param2 timeout s, param5 output function (1 = motor 1).
    assert c.command(310, 0.3, 5.0, 0, 0, 1) == mav.MAV_RESULT_ACCEPTED
    assert sim.motor_test_throttle == {1: pytest.approx(0.3)}
    t_start = sim.sim_time_s
    while sim.motor_test_throttle:  # PX4 caps the timeout at 3 s (Commander::handleCommandActuatorTest)
        for _ in c.messages(0.05):
            pass
    assert 2.9 <= sim.sim_time_s - t_start <= 3.3
    assert c.command(310, 0.3, 1.0, 0, 0, 2) == mav.MAV_RESULT_ACCEPTED
    assert c.command(310, 0.0, 0.0, 0, 0, 2) == mav.MAV_RESULT_ACCEPTED  # timeout 0: end the test
    assert sim.motor_test_throttle == {}
    assert c.command(310, 0.3, 1.0, 0, 0, 99) == mav.MAV_RESULT_UNSUPPORTED  # no such output function
    assert c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    assert c.command(310, 0.3, 1.0, 0, 0, 1) == mav.MAV_RESULT_DENIED  # armed


def test_rtl_from_afar_climbs_to_the_return_altitude() -> None:
    client = Client()
    sim = SimVehicle(
        [f"udpout://127.0.0.1:{client.port}"],
        system_id=next_system_id(),
        time_scale=20.0,
        params={"COM_DISARM_PRFLT": 60.0},
        home_alt_corrections=(),  # relative_alt is above PX4's current home: keep it still here
    )
    client.target = sim.system_id
    with sim:
        client.wait("HEARTBEAT")
        _take_off(sim, client)
        # DO_REPOSITION (COMMAND_INT, global frame) 15 m north at 5 m above home, as MAVSDK sends it.
        lat, lon = sim.home[0] + math.degrees(15.0 / 6_371_000.0), sim.home[1]
        client.mav.send(
            mav.MAVLink_command_int_message(
                sim.system_id,
                1,
                mav.MAV_FRAME_GLOBAL_INT,
                mav.MAV_CMD_DO_REPOSITION,
                0,
                0,
                math.nan,
                1,
                math.nan,
                0.0,
                round(lat * 1e7),
                round(lon * 1e7),
                sim.home[2] + 5.0,
            )
        )
        assert (
            client.wait("COMMAND_ACK", where=lambda m: m.command == mav.MAV_CMD_DO_REPOSITION).result
            == mav.MAV_RESULT_ACCEPTED
        )
        client.wait("LOCAL_POSITION_NED", 10.0, lambda m: abs(m.x - 15.0) < 0.3 and abs(m.z + 5.0) < 0.3)
        assert set_mode(client, FlightMode.return_to_launch) == mav.MAV_RESULT_ACCEPTED
        top = 0.0
        for m in client.messages(30.0):
            if m.get_type() == "GLOBAL_POSITION_INT":
                top = max(top, m.relative_alt / 1000.0)
            if m.get_type() == "HEARTBEAT" and not m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED:
                break
        else:
            raise AssertionError("not landed and disarmed after RTL")
        assert top == pytest.approx(sim.param("RTL_RETURN_ALT"), abs=0.5)  # beyond RTL_MIN_DIST: climbs first
        assert math.hypot(*sim.position_ned_m[:2]) < 0.5 and sim.position_ned_m[2] == 0.0
    client.close()
