"""The vehicle tests' fault injector (``tests/vehicle/conftest.py: FaultInjector``) for PX4 SITL.

What each fault does on PX4:

* ``drop_link`` — cuts the UDP relay between PX4's API link and our MAVSDK;
* ``drop_acks`` / ``ack_delay`` — the relay removes / holds COMMAND_ACK frames to our MAVSDK;
* ``pilot_mode`` — DO_SET_MODE from a second MAVLink client on PX4's ground-station port, with
  centred joystick input (MANUAL_CONTROL) for the manual modes, as QGC with a joystick would;
* ``gps_loss`` / ``gps_restore`` — SIH's simulated GPS (``sensor_gps_sim``) has no failure
  injection (MAV_CMD_INJECT_FAILURE for the GPS is not handled there); its ``SIM_GPS_USED``
  parameter is the number of satellites it reports, and below 4 it sends no fix
  (SensorGpsSim.cpp): 0 for the loss, 10 (the default) to restore;
* ``set_battery`` — PX4's battery simulator (BatterySimulator.cpp) refills to 100 % whenever the
  vehicle is disarmed and drains only when armed, down to ``SIM_BAT_MIN_PCT``: armed, the floor
  goes to the level with a fast drain (``SIM_BAT_DRAIN``), so the reading falls to it within
  seconds; disarmed, the only low battery PX4 can simulate is an empty one (MAV_CMD_INJECT_FAILURE
  battery OFF, ``SYS_FAILURE_EN`` = 1, set by PX4's SITL startup), so the level is 0 % there.
  ``set_battery`` returns the level the vehicle will report;
* ``deny_arm`` — PX4 has no switch for it: the test is skipped on SITL, saying so.
"""

from __future__ import annotations

import threading
import time
from typing import TYPE_CHECKING

import pytest
from mavgcs import MavlinkGcs
from pymavlink.dialects.v20 import common as mav
from udp_relay import COMMAND_ACK, UdpRelay

from tiltx_mission.messages import FlightMode

if TYPE_CHECKING:
    from px4sitl import Px4Sitl

MANUAL_MODES = {FlightMode.posctl, FlightMode.altctl, FlightMode.manual, FlightMode.stabilized, FlightMode.acro}


def allow_mavlink_sticks(gcs: MavlinkGcs) -> None:
    """Make PX4 accept joystick input over MAVLink (what POSCTL needs without an RC): sets
    ``COM_RC_IN_MODE`` = 3 (RC or MAVLink, keep the first) if it is 0 (RC only) or 4 (none)."""
    if gcs.param_value("COM_RC_IN_MODE") in (0, 4):
        assert gcs.param_set("COM_RC_IN_MODE", 3) == 3


def pilot_switch(gcs: MavlinkGcs, mode: FlightMode, timeout_s: float = 5.0) -> int:
    """Switch PX4 to ``mode`` from ``gcs`` as the pilot would; returns the last MAV_RESULT.
    Manual modes get centred stick input first; PX4 denies them until it has seen some, so a
    denial is retried until ``timeout_s``."""
    if mode in MANUAL_MODES:
        gcs.sticks()  # centred sticks, mid throttle: the vehicle holds where it is
    deadline = time.monotonic() + timeout_s
    while True:
        t = time.monotonic()
        result = gcs.set_mode(mode, timeout_s=max(1.0, deadline - time.monotonic()))
        if result == mav.MAV_RESULT_ACCEPTED:
            # PX4 main's first ack of DO_SET_MODE is mavlink_receiver's ACCEPTED whatever
            # commander decides: the switch happened only when the heartbeat shows it
            end = min(deadline, time.monotonic() + 2.0)
            while time.monotonic() < end and mode not in gcs.modes_since(t):
                threading.Event().wait(0.05)
            if mode in gcs.modes_since(t):
                return result
            result = mav.MAV_RESULT_TEMPORARILY_REJECTED
        if time.monotonic() >= deadline:
            return result
        threading.Event().wait(0.2)


class Px4Faults:
    def __init__(self, px4: Px4Sitl, relay: UdpRelay) -> None:
        self.px4 = px4
        self.relay = relay
        self._gcs: MavlinkGcs | None = None
        self._lock = threading.Lock()

    @property
    def gcs(self) -> MavlinkGcs:
        """The second MAVLink client on PX4's ground-station port (started on first use; one
        for the rig's life: PX4's UDP link sends only to the first client it hears from)."""
        with self._lock:
            if self._gcs is None:
                host, port = self.px4.gcs_address
                self._gcs = MavlinkGcs(f"udpout:{host}:{port}", self.px4.ports.system_id).start()
                self._gcs.wait_heartbeat(20.0)
            return self._gcs

    def close(self) -> None:
        with self._lock:
            g, self._gcs = self._gcs, None
        if g is not None:
            g.close()

    # ------------------------------------------------------------------ FaultInjector

    def deny_arm(self, deny: bool = True) -> None:
        pytest.skip("PX4 SITL has no switch that makes it deny arming on request (sim-only fault)")

    def gps_loss(self, for_s: float | None = None) -> None:
        self.gcs.param_set("SIM_GPS_USED", 0)  # SIH's GPS: no fix below 4 satellites
        if for_s is not None:
            t = threading.Timer(for_s / self.px4.speed, self.gps_restore)
            t.daemon = True
            t.start()

    def gps_restore(self) -> None:
        self.gcs.param_set("SIM_GPS_USED", 10)

    def set_battery(self, remaining: float) -> float:
        if self.gcs.armed:
            self.gcs.param_set("SIM_BAT_MIN_PCT", round(remaining * 100.0))
            self.gcs.param_set("SIM_BAT_DRAIN", 10.0)
            return round(remaining * 100.0) / 100.0
        self.gcs.param_set("SYS_FAILURE_EN", 1)
        result = self.gcs.inject_failure(mav.FAILURE_UNIT_SYSTEM_BATTERY, mav.FAILURE_TYPE_OFF)
        assert result == mav.MAV_RESULT_ACCEPTED, f"PX4 refused the empty-battery injection: MAV_RESULT {result}"
        return 0.0

    def drop_link(self, wall_s: float) -> None:
        self.relay.cut_for(wall_s)

    def set_param(self, name: str, value: float) -> None:
        self.gcs.param_set(name, value)

    def pilot_mode(self, mode: FlightMode) -> None:
        if mode in MANUAL_MODES and self.px4.has_px4_params:
            allow_mavlink_sticks(self.gcs)
        result = pilot_switch(self.gcs, mode)
        assert result == mav.MAV_RESULT_ACCEPTED, f"PX4 refused the pilot's switch to {mode}: MAV_RESULT {result}"

    def ack_delay(self, wall_s: float) -> None:
        self.relay.delay_to_client(COMMAND_ACK, wall_s if wall_s > 0 else None)

    def drop_acks(self) -> None:
        self.relay.drop_to_client({COMMAND_ACK})

    def restore_acks(self) -> None:
        self.relay.drop_to_client(())
        self.relay.delay_to_client(COMMAND_ACK, None)
