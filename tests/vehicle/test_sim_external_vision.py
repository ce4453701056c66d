"""The simulated vehicle flies on external vision as PX4's EKF2 does (tiltx_mission.vehicle.sim.positioning):
which MAVLink messages it fuses, EKF2's parameters read over MAVLink (the reboot-only ones after a
reboot), the hold error coming from the EV pose, the global origin a GPS-less PX4 needs, the EV
timeout, dead reckoning and the position-loss failsafe. A raw pymavlink client plays the mocap
feed and the ground station; the last test feeds it through MAVSDK's Mocap plugin (the bridge's sink)."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator

import pytest
from pymavlink.dialects.v20 import common as mav
from test_sim_vehicle_mavlink import Client, sim_with_client
from vehicle_rig import next_system_id

from tiltx_mission.messages import FlightMode
from tiltx_mission.vehicle.sim import SimVehicle

EV_PARAMS = {"EKF2_EV_CTRL": 15, "EKF2_GPS_CTRL": 0, "EKF2_HGT_REF": 3, "COM_DISARM_PRFLT": 60.0}
OFFSET = (0.04, -0.03, 0.02)  # the mocap's error: where the EV pose puts the vehicle minus the truth


class Feed:
    """A motion-capture feed: the sim's truth plus OFFSET as ODOMETRY (LOCAL_FRD, VISION) at 50 Hz."""

    def __init__(self, sim: SimVehicle, c: Client, **odometry: int) -> None:
        self.sim, self.c = sim, c
        self.kw = {"frame_id": mav.MAV_FRAME_LOCAL_FRD, "estimator_type": mav.MAV_ESTIMATOR_TYPE_VISION, **odometry}
        self.on = threading.Event()
        self.on.set()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        nan = math.nan
        cov = [0.0] * 21
        cov[0] = cov[6] = cov[11] = 1e-5
        while not self.stop.wait(0.02):
            if not self.on.is_set() or self.c.peer is None:
                continue
            p = self.sim.position_ned_m
            msg = mav.MAVLink_odometry_message(
                int(time.time() * 1e6), self.kw["frame_id"], mav.MAV_FRAME_BODY_FRD,
                p[0] + OFFSET[0], p[1] + OFFSET[1], p[2] + OFFSET[2], [1.0, 0.0, 0.0, 0.0],
                nan, nan, nan, nan, nan, nan, cov, [nan] + [0.0] * 20, 0, self.kw["estimator_type"], 90,
            )  # fmt: skip
            self.c.write(msg.pack(self.c.mav))

    def __enter__(self) -> Feed:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join(timeout=2)


@pytest.fixture
def ev_pair() -> Iterator[tuple[SimVehicle, Client]]:
    with sim_with_client(4.0, params=EV_PARAMS, gust_accel_m_s2=0.0) as p:
        yield p


def read_param(c: Client, name: str) -> float:
    import struct

    c.mav.send(mav.MAVLink_param_request_read_message(c.target, 1, name.encode(), -1))
    m = c.wait("PARAM_VALUE", 3.0, lambda m: m.param_id == name)
    if m.param_type == mav.MAV_PARAM_TYPE_INT32:  # PX4's bytewise integers
        return float(struct.unpack("<i", struct.pack("<f", m.param_value))[0])
    return float(m.param_value)


def test_ekf2_parameters_are_readable_as_px4s(ev_pair: tuple[SimVehicle, Client]) -> None:
    _sim, c = ev_pair
    assert read_param(c, "EKF2_EV_CTRL") == 15 and read_param(c, "EKF2_GPS_CTRL") == 0
    assert read_param(c, "EKF2_HGT_REF") == 3 and read_param(c, "EKF2_EV_DELAY") == 0.0
    assert read_param(c, "EKF2_NOAID_TOUT") == 5_000_000 and read_param(c, "EKF2_EVP_NOISE") == pytest.approx(0.1)


def test_no_position_without_vision_then_the_ev_pose_is_the_estimate(ev_pair: tuple[SimVehicle, Client]) -> None:
    sim, c = ev_pair
    for m in c.messages(1.0):
        assert m.get_type() not in ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT")  # GPS off, no EV yet
    st = c.wait("ESTIMATOR_STATUS")
    assert not st.flags & mav.ESTIMATOR_POS_HORIZ_REL and st.flags & mav.ESTIMATOR_CONST_POS_MODE
    assert c.command(mav.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7) != mav.MAV_RESULT_ACCEPTED  # not armed, no position
    with Feed(sim, c):
        lp = c.wait("LOCAL_POSITION_NED", 3.0)
        truth = sim.position_ned_m
        assert (lp.x - truth[0], lp.y - truth[1], lp.z - truth[2]) == pytest.approx(OFFSET, abs=0.01)
        st = c.wait("ESTIMATOR_STATUS", 3.0, lambda m: m.flags & mav.ESTIMATOR_POS_HORIZ_REL)
        assert not st.flags & mav.ESTIMATOR_POS_HORIZ_ABS  # no global origin without GPS ...
        for m in c.messages(1.0):
            assert m.get_type() not in ("GLOBAL_POSITION_INT", "HOME_POSITION")
        origin = mav.MAVLink_set_gps_global_origin_message(c.target, 473977420, 85455940, 488000, 0)
        c.write(origin.pack(c.mav))  # ... until it is given one (SET_GPS_GLOBAL_ORIGIN)
        gp = c.wait("GLOBAL_POSITION_INT", 3.0)
        assert gp.lat == pytest.approx(473977420, abs=20)
        # the hold: PX4 holds its estimate, so the truth sits off by minus the EV pose's error
        assert c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
        assert c.command(mav.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7) == mav.MAV_RESULT_ACCEPTED
        c.wait_mode(FlightMode.hold, 20.0)
        for _ in c.messages(3.0):
            pass
        est, truth = sim.estimated_position_ned_m, sim.position_ned_m
        assert est[2] == pytest.approx(-2.5, abs=0.1)
        assert truth[2] == pytest.approx(-2.5 - OFFSET[2], abs=0.1)
        assert (est[0] - truth[0], est[1] - truth[1]) == pytest.approx(OFFSET[:2], abs=0.005)


def test_losing_vision_dead_reckons_then_the_position_is_invalid_and_px4_descends(
    ev_pair: tuple[SimVehicle, Client],
) -> None:
    sim, c = ev_pair
    sim.set_param("EKF2_NOAID_TOUT", 2_000_000)  # 2 s of dead reckoning (sim time)
    with Feed(sim, c) as feed:
        c.wait("LOCAL_POSITION_NED", 3.0)
        assert c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
        assert c.command(mav.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7) == mav.MAV_RESULT_ACCEPTED
        c.wait_mode(FlightMode.hold, 20.0)
        feed.on.clear()  # the mocap is gone
        t0 = sim.sim_time_s
        c.wait("STATUSTEXT", 10.0, lambda m: "Local position estimate invalid" in m.text)
        lost_after = sim.sim_time_s - t0
        assert 2.0 <= lost_after <= 2.0 + 0.4 * 4 + 0.5  # EV timeout (0.4 wall s) + NOAID_TOUT
        assert not sim.position_valid
        c.wait_mode(FlightMode.land, 10.0)  # PX4's Descend (reported as LAND)
        for m in c.messages(0.5):
            assert m.get_type() != "LOCAL_POSITION_NED"
        feed.on.set()  # the mocap is back: a position again
        c.wait("LOCAL_POSITION_NED", 3.0)


@pytest.mark.parametrize(
    ("odometry", "reason"),
    [
        ({"estimator_type": mav.MAV_ESTIMATOR_TYPE_MOCAP}, "estimator_mocap"),  # vehicle_mocap_odometry
        ({"frame_id": 14}, "frame_14"),  # MAV_FRAME_MOCAP_NED: PX4 leaves the position NaN
    ],
)
def test_what_ekf2_does_not_fuse_gives_no_position(
    ev_pair: tuple[SimVehicle, Client], odometry: dict[str, int], reason: str
) -> None:
    sim, c = ev_pair
    with Feed(sim, c, **odometry):
        for m in c.messages(1.5):
            assert m.get_type() != "LOCAL_POSITION_NED"
    assert sim.positioning.ignored[reason] > 10 and sim.positioning.ev_fused == 0


def test_ev_is_ignored_while_ekf2_ev_ctrl_is_off() -> None:
    client = Client()
    sim = SimVehicle([f"udpout://127.0.0.1:{client.port}"], system_id=next_system_id(), time_scale=4.0)
    client.target = sim.system_id
    with sim:
        client.wait("HEARTBEAT")
        with Feed(sim, client):
            lp = client.wait("LOCAL_POSITION_NED", 3.0)
            for _ in client.messages(1.0):
                pass
        assert (lp.x, lp.y) == pytest.approx(sim.position_ned_m[:2], abs=0.01)  # GPS: no offset
        assert sim.positioning.ignored["ev_ctrl_off"] > 10
    client.close()


def test_reboot_applies_the_reboot_only_parameters_and_is_refused_armed(ev_pair: tuple[SimVehicle, Client]) -> None:
    sim, c = ev_pair
    c.mav.send(mav.MAVLink_param_set_message(c.target, 1, b"EKF2_HGT_REF", 0.0, mav.MAV_PARAM_TYPE_INT32))
    c.wait("PARAM_VALUE", 3.0, lambda m: m.param_id == "EKF2_HGT_REF")
    assert sim.positioning.param("EKF2_HGT_REF") == 3  # still the boot value
    assert c.command(mav.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1) == mav.MAV_RESULT_ACCEPTED
    for _ in c.messages(0.2):  # what was on its way before the reboot
        pass
    for m in c.messages(0.6):
        raise AssertionError(f"a rebooting PX4 says nothing, got {m.get_type()}")
    c.wait("HEARTBEAT", 5.0)
    assert sim.reboots == 1 and sim.positioning.param("EKF2_HGT_REF") == 0
    with Feed(sim, c):
        c.wait("LOCAL_POSITION_NED", 3.0)
        assert c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
        assert c.command(mav.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1) == mav.MAV_RESULT_DENIED
    assert sim.reboots == 1


def test_ground_truth_is_streamed_on_request(ev_pair: tuple[SimVehicle, Client]) -> None:
    sim, c = ev_pair
    for m in c.messages(0.5):
        assert m.get_type() != "HIL_STATE_QUATERNION"  # off by default, as on PX4's main links
    assert c.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, 20_000) == 0
    h = c.wait("HIL_STATE_QUATERNION", 3.0)
    lat, lon, alt = sim.home
    assert (h.lat * 1e-7, h.lon * 1e-7, h.alt * 1e-3) == pytest.approx((lat, lon, alt), abs=1e-6)
    assert list(h.attitude_quaternion) == pytest.approx([1.0, 0.0, 0.0, 0.0], abs=1e-6)


async def test_the_bridge_sink_feeds_it_through_mavsdk() -> None:
    from tiltx_mission.mocap.bridge import MavsdkVisionSink, VisionEstimate
    from tiltx_mission.vehicle import Vehicle

    port = __import__("vehicle_rig").free_port()
    sim = SimVehicle([f"udpout://127.0.0.1:{port}"], system_id=next_system_id(), params=EV_PARAMS, heartbeat_hz=5)
    with sim:
        v = await Vehicle.connect(f"udpin://127.0.0.1:{port}", system_id=sim.system_id)
        try:
            sink = MavsdkVisionSink(v.connection.system)
            for _ in range(25):
                p = sim.position_ned_m
                sink.send(
                    VisionEstimate(int(time.time() * 1e6), (p[0] + 0.1, p[1], p[2]), (1.0, 0.0, 0.0, 0.0),
                                   (1e-5,) * 3, (1e-4,) * 3, 95, 0, 1)
                )  # fmt: skip
                time.sleep(0.02)  # wall clock on purpose: the estimates' pace (50 Hz)
            assert sim.positioning.ev_fused > 10 and sim.position_valid
            assert sim.estimated_position_ned_m[0] - sim.position_ned_m[0] == pytest.approx(0.1, abs=0.01)
        finally:
            await v.close()
