"""External vision: the vehicle part that feeds PX4 the vehicle's motion-capture pose.

:class:`ExternalVision` holds only what it needs — the :class:`~tiltx_mission.vehicle.connection.Connection`'s
MAVSDK Mocap plugin (and its MavlinkDirect plugin for EKF2's global origin), the NatNet source it
listens to (a :class:`~tiltx_mission.mocap.natnet_client.NatNetClient` started and stopped by its
owner, which may share it with the flight log's pose recorder) and the events — and owns the
:class:`~tiltx_mission.mocap.bridge.VisionBridge` (gate, frames, covariance, stamps, rate and
latency). Nothing else sees the bridge: the supervisor reads :meth:`status` through
:meth:`Vehicle.vision_status <tiltx_mission.vehicle.link.Vehicle.vision_status>`.

Frames are gated, converted and sent on the NatNet client's thread (a stalled event loop does
not stall PX4's position source); the tracking changes become vehicle events in the loop:
``vision_tracking`` (info: the bridge sends PX4 the vehicle's pose), ``vision_tracking_lost``
(critical: it sends nothing, PX4's EV fusion times out) and ``vision_tracking_restored``
(warning).
"""

from __future__ import annotations

import json
import logging

from tiltx_mission.messages import EventLevel, VisionStatus
from tiltx_mission.mocap.bridge import BridgeStatus, MavsdkVisionSink, TrackingState, VisionBridge
from tiltx_mission.mocap.config import MocapConfig
from tiltx_mission.mocap.natnet_client import NatNetClient
from tiltx_mission.vehicle.connection import Connection, VehicleEvents

log = logging.getLogger(__name__)


class ExternalVision:
    """The vision bridge as a part of the vehicle (see the module docstring)."""

    def __init__(
        self, connection: Connection, source: NatNetClient, config: MocapConfig, events: VehicleEvents
    ) -> None:
        self._direct = connection.direct
        self._target_system = connection.system_id
        self._events = events
        self._config = config
        sink = MavsdkVisionSink(connection.mocap, config.vision.message)
        self._bridge = VisionBridge(config, sink, on_state=self._on_state)
        self._bridge.attach(source)
        self._was_tracking = False

    @property
    def body(self) -> str:
        """The vehicle's rigid body, as the mocap config names it."""
        b = self._bridge.body
        return b.name if b.name is not None else f"id {b.id}"

    def status(self) -> BridgeStatus:
        """The bridge now: tracking state and reason, rate, latency, what it refused (a copy)."""
        return self._bridge.status()

    def tracking_lost(self) -> tuple[bool, str]:
        """(lost, reason): the bridge tracked the vehicle and lost it (it sends PX4 nothing)."""
        st = self._bridge.status()
        return st.state == TrackingState.lost, st.reason

    def send_global_origin(self, origin: tuple[float, float, float]) -> None:
        """SET_GPS_GLOBAL_ORIGIN: EKF2's global origin (latitude_deg, longitude_deg, altitude_m
        AMSL), which a GPS-less PX4 needs for a global position, home and repositions
        (``mavlink_receiver`` → VEHICLE_CMD_SET_GPS_GLOBAL_ORIGIN → ``setEkfGlobalOrigin``)."""
        from mavsdk.plugins.mavlink_direct import MavlinkMessage

        lat, lon, alt = origin
        fields = {
            "target_system": int(self._target_system),
            "latitude": round(lat * 1e7),
            "longitude": round(lon * 1e7),
            "altitude": round(alt * 1000),
            "time_usec": 0,
        }
        msg = MavlinkMessage("SET_GPS_GLOBAL_ORIGIN", 0, 0, int(self._target_system), 0, json.dumps(fields))
        self._direct.send_message(msg)

    def stop(self) -> None:
        """Send PX4 nothing more (the NatNet source is its owner's to stop)."""
        self._bridge.close()

    def _on_state(self, state: str, reason: str) -> None:  # the NatNet client's thread
        body = self.body
        if state == TrackingState.tracking:
            kind = "vision_tracking_restored" if self._was_tracking else "vision_tracking"
            self._was_tracking = True
            level = EventLevel.warning if kind == "vision_tracking_restored" else EventLevel.info
            self._events.emit_threadsafe(
                kind, f"motion capture tracks rigid body {body}: its pose goes to PX4 as external vision", level,
                body=body,
            )  # fmt: skip
        elif state == TrackingState.lost:
            self._events.emit_threadsafe(
                "vision_tracking_lost",
                f"motion capture lost rigid body {body} ({reason}): PX4 is sent no pose",
                EventLevel.critical,
                body=body,
                reason=reason,
            )


def describe(status: BridgeStatus | None) -> VisionStatus | None:
    """The bridge's figures for a state record and the dashboard (None without a bridge)."""
    if status is None:
        return None
    return VisionStatus(
        state=status.state,
        reason=status.reason,
        rate_hz=status.rate_hz,
        latency_ms_p50=status.latency_ms_p50,
        latency_ms_max=status.latency_ms_max,
        sent=status.sent,
        refused=sum(status.refused.values()),
    )


__all__ = ["ExternalVision", "describe"]
