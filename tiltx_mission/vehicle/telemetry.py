"""The vehicle link's telemetry: the streams, their handlers, the state, and our origin.

One asyncio task per MAVSDK stream that emits events (connection, flight mode, armed, in air,
health, status text); the streams that only store values (:data:`_THREAD_STREAMS`) are handled
in MAVSDK's callback thread and wake the loop only for :meth:`~Telemetry.wait_update`. The rates
asked of PX4 (``TELEMETRY_RATES_HZ``, CURRENT_MODE at ``CURRENT_MODE_HZ``), CURRENT_MODE and
COMMAND_ACK through MavlinkDirect (``_subscribe_direct``). :attr:`~Telemetry.state` is the
telemetry now, positions older than ``stale_after_s`` dropped; :meth:`~Telemetry.wait_for` and
:meth:`~Telemetry.wait_ready` wait on it. The origin of our positions is PX4's home latched at
arming (``_latch_home``, from where the vehicle last stood still disarmed); PX4's later moves of
its home are ``home_changed`` events (``_on_home``). The conventions are in
:mod:`tiltx_mission.vehicle.link`'s docstring."""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import time
from collections.abc import AsyncIterator, Callable
from typing import Any, ClassVar

from tiltx_mission.messages import EventLevel, VehicleState
from tiltx_mission.vehicle.commands import MAV_CMD_SET_MESSAGE_INTERVAL, MAVLINK_MSG_ID_CURRENT_MODE, Commands
from tiltx_mission.vehicle.core import log
from tiltx_mission.vehicle.errors import NotReady, VehicleError, VehicleTimeout
from tiltx_mission.vehicle.geo import ned_to_global

_WAKING_STREAMS = frozenset(("position", "position_velocity_ned", "armed", "in_air", "landed_state"))
"""The telemetry streams whose messages wake :meth:`Vehicle.wait_update`."""

_THREAD_STREAMS = frozenset(
    ("position", "position_velocity_ned", "attitude_quaternion", "home", "battery", "gps_info", "landed_state")
)
"""The telemetry streams whose handlers only store values. They run in MAVSDK's callback thread
and do not wake the event loop, unless something waits in :meth:`Vehicle.wait_update` (and the
stream is one that wakes it). These are most of the messages: 25 a second that would otherwise
each wake the loop. :attr:`Vehicle.state` copies the values in one step (``dict(...)``). The
streams that emit events (connection, flight mode, armed, in air, health, status text) are
handled in the event loop."""


GROUND_STILL_M_S = 0.2  # a disarmed vehicle slower than this on each axis stands where it will arm


_STATUS_LEVEL = {
    "DEBUG": EventLevel.debug,
    "INFO": EventLevel.info,
    "NOTICE": EventLevel.info,
    "WARNING": EventLevel.warning,
    "ERROR": EventLevel.error,
    "CRITICAL": EventLevel.critical,
    "ALERT": EventLevel.critical,
    "EMERGENCY": EventLevel.critical,
}


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


class Telemetry(Commands):
    """The link's telemetry and state (see the module docstring)."""

    # ------------------------------------------------------------------ state

    @property
    def state(self) -> VehicleState:
        """The telemetry now. Positions and velocities older than ``stale_after_s`` (wall clock:
        PX4 stopped sending them, e.g. without a position estimate, or the link is down) are
        None, so that nothing mistakes an old position for a hold."""
        s = dict(self._s)
        now = time.monotonic()
        if now - self._pos_wall > self.stale_after_s:
            s.pop("position_ned_m", None)
            s.pop("velocity_ned_m_s", None)
        if now - self._global_wall > self.stale_after_s:
            for k in ("latitude_deg", "longitude_deg", "absolute_altitude_m", "relative_altitude_m"):
                s.pop(k, None)
        hb_age = None if self._last_mode_wall is None else now - self._last_mode_wall
        return VehicleState(t_s=self.clock.now(), heartbeat_age_s=hb_age, home_set=self._home is not None, **s)

    @property
    def home(self) -> tuple[float, float, float] | None:
        """The origin of our positions and goto targets as (latitude_deg, longitude_deg,
        altitude_amsl_m): PX4's home as it was when the vehicle armed (before the first arming,
        PX4's current home), once PX4 has sent one. PX4's later corrections of its home (its
        altitude after takeoff) are ``home_changed`` events and do not move it."""
        return self._home

    @property
    def px4_home(self) -> tuple[float, float, float] | None:
        """PX4's home position as PX4 reports it now (it moves after takeoff)."""
        return self._px4_home

    async def wait_for(
        self, predicate: Callable[[VehicleState], bool], timeout_s: float, what: str, poll_s: float = 0.05
    ) -> VehicleState:
        """Wait until ``predicate(state)`` holds, checked at every state update (at least every
        ``poll_s``); :class:`VehicleTimeout` naming ``what`` if not within ``timeout_s`` (wall clock)."""
        deadline = time.monotonic() + timeout_s
        while True:
            st = self.state
            if predicate(st):
                return st
            if time.monotonic() >= deadline:
                raise VehicleTimeout(
                    f"timed out after {timeout_s:g} s waiting for {what}", command="wait_for", result="TIMEOUT"
                )
            await self.wait_update(min(poll_s, max(0.0, deadline - time.monotonic())))

    async def wait_ready(self, min_battery: float = 0.3, timeout_s: float = 30.0) -> VehicleState:
        """Wait until the vehicle can fly the mission: connected, global and local position,
        home, PX4's pre-arm checks passing (armable), battery at least ``min_battery`` (0..1).
        Raises :class:`NotReady` naming everything missing at the deadline, or at once when the
        battery is known to be below the minimum (it will not charge)."""
        deadline = time.monotonic() + timeout_s
        while True:
            st = self.state
            missing: list[str] = []
            if not st.connected:
                missing.append("link (no heartbeat)")
            if not st.health_global_position_ok:
                missing.append("global position")
            if not st.health_local_position_ok or st.position_ned_m is None:
                missing.append("local position")
            if not st.home_set:
                missing.append("home position")
            if not st.health_armable:
                missing.append("armable (PX4 pre-arm checks)")
            low = st.battery_remaining is not None and st.battery_remaining < min_battery
            if st.battery_remaining is None:
                missing.append("battery reading")
            elif low:
                missing.append(f"battery {st.battery_remaining:.0%} < {min_battery:.0%}")
            if not missing:
                return st
            if (low and st.connected) or time.monotonic() >= deadline:
                raise NotReady(", ".join(missing), missing)
            await asyncio.sleep(0.05)

    # ------------------------------------------------------------------ streams

    TELEMETRY_RATES_HZ: ClassVar[dict[str, float]] = {
        "set_rate_position": 2.0,
        "set_rate_position_velocity_ned": 10.0,
        "set_rate_attitude_quaternion": 10.0,
        "set_rate_attitude_euler": 10.0,
    }
    """What the supervisor needs (hold checks, the log, the dashboard): PX4's onboard link sends
    attitude and position far faster, and every message costs a Python callback (in MAVSDK's
    thread for :data:`_THREAD_STREAMS`, in the event loop for the others).
    The local position and velocity (hold checks, takeoff altitude, the tip in NED) and the
    attitude come at 10 Hz; the global position (``position``: latitude, longitude, altitudes;
    for the log and the dashboard) at 2 Hz.
    (ATTITUDE, MAVSDK's attitude_euler, is not subscribed — the yaw comes from the quaternion —
    but its rate is set too, so PX4 does not send it at the onboard link's full rate.)"""

    CURRENT_MODE_HZ = 5.0

    async def _set_rates(self) -> None:
        """Ask PX4 for the telemetry rates above (SET_MESSAGE_INTERVAL through MAVSDK); best
        effort — a vehicle that refuses keeps its own rates."""
        for name, hz in self.TELEMETRY_RATES_HZ.items():
            try:
                await asyncio.wait_for(getattr(self._telemetry, name)(hz), 2.0)
            except Exception as exc:  # a refusal or a timeout is not a reason to fail the connection
                log.debug("telemetry %s(%s) not accepted: %s", name, hz, exc)
        # CURRENT_MODE (PX4 streams it at 0.5 Hz): the mode and the user's intended mode, to tell
        # PX4's failsafe modes from a pilot's switch soon after the heartbeat shows the change
        with contextlib.suppress(VehicleError, ValueError):
            await self.command_long(
                "set_message_interval",
                MAV_CMD_SET_MESSAGE_INTERVAL,
                (MAVLINK_MSG_ID_CURRENT_MODE, 1e6 / self.CURRENT_MODE_HZ),
                timeout_s=2.0,
            )

    def _start_streams(self) -> None:
        tel = self._telemetry
        streams: list[tuple[str, Callable[[], AsyncIterator[Any]], Callable[[Any], None]]] = [
            ("connection", self._system.is_connected_state, self._on_connected),
            ("flight_mode", tel.subscribe_flight_mode, self._on_flight_mode),
            ("armed", tel.subscribe_armed, self._on_armed),
            ("in_air", tel.subscribe_in_air, self._on_in_air),
            ("landed_state", tel.subscribe_landed_state, self._on_landed_state),
            ("position", tel.subscribe_position, self._on_position),
            ("position_velocity_ned", tel.subscribe_position_velocity_ned, self._on_pos_vel_ned),
            ("attitude_quaternion", tel.subscribe_attitude_quaternion, self._on_quaternion),
            ("home", tel.subscribe_home, self._on_home),
            ("battery", tel.subscribe_battery, self._on_battery),
            ("gps_info", tel.subscribe_gps_info, self._on_gps),
            ("health", tel.subscribe_health, self._on_health),
            ("status_text", tel.subscribe_status_text, self._on_status_text),
        ]
        for name, subscribe, handler in streams:
            if name in _THREAD_STREAMS:
                self._subscribe_in_thread(name, handler)
            else:
                self._tasks.append(
                    asyncio.create_task(self._run_stream(name, subscribe, handler), name=f"vehicle-{name}")
                )

    def _subscribe_in_thread(self, name: str, handler: Callable[[Any], None]) -> None:
        """Subscribe ``handler`` to a stream of :data:`_THREAD_STREAMS` on the synchronous plugin
        under MAVSDK's asyncio wrapper: it runs in MAVSDK's callback thread."""
        assert self._telemetry is not None
        plugin = self._telemetry._plugin  # the wrapper's own plugin: a second one would parse every message twice
        loop = asyncio.get_running_loop()
        update = self._update if name in _WAKING_STREAMS else None

        def callback(item: Any, _user_data: Any) -> None:
            if self._closed:
                return
            try:
                handler(item)
            except Exception:
                log.exception("vehicle: handling %s update failed", name)
            if update is not None and update.sleepers:  # (a sleeper that came just now: the next one)
                with contextlib.suppress(RuntimeError):  # the loop is closing
                    loop.call_soon_threadsafe(update.wake)

        handle = getattr(plugin, f"subscribe_{name}")(callback)
        self._thread_subscriptions.append((getattr(plugin, f"unsubscribe_{name}"), handle))

    async def _run_stream(
        self, name: str, subscribe: Callable[[], AsyncIterator[Any]], handler: Callable[[Any], None]
    ) -> None:
        while not self._closed:
            try:
                wakes = name in _WAKING_STREAMS
                async for item in subscribe():
                    try:
                        handler(item)
                    except Exception:
                        log.exception("vehicle: handling %s update failed", name)
                    if wakes:
                        self._update.wake()
                await asyncio.sleep(0.5)  # the stream ended (it should not): subscribe again
            except asyncio.CancelledError:
                raise
            except Exception:
                log.exception("vehicle: stream %s failed; resubscribing", name)
                await asyncio.sleep(0.5)

    async def wait_update(self, timeout_s: float) -> bool:
        """Wait until the next position, velocity, armed, in-air or landed-state message, or
        ``timeout_s`` wall seconds; True when one came. For code that waits on a condition of the
        vehicle state: it re-checks when the state changed, not on a timer of its own (under
        ``--time-scale`` a wall-clock poll would see the simulated vehicle late)."""
        return await self._update.sleep(timeout_s)

    def _on_connected(self, connected: bool) -> None:
        was = self._s.get("connected", False)
        self._s["connected"] = bool(connected)
        if was and not connected:
            self._emit("link_lost", "no heartbeat from the vehicle (MAVSDK: disconnected)", EventLevel.critical)
        elif connected and not was:
            self._emit("link_restored", "heartbeats from the vehicle again", EventLevel.warning)

    def _subscribe_direct(self) -> None:
        """CURRENT_MODE and COMMAND_ACK through MAVSDK's MavlinkDirect, handled in the loop."""
        loop = asyncio.get_running_loop()

        def on_current_mode(msg: Any, _user_data: Any = None) -> None:  # MAVSDK's thread
            try:
                f = json.loads(msg.fields_json)
                args = (int(f.get("custom_mode", 0)), int(f.get("intended_custom_mode", 0)))
            except (ValueError, TypeError, AttributeError):
                return
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(self._on_current_mode, *args)

        def on_ack(msg: Any, _user_data: Any = None) -> None:  # MAVSDK's thread
            try:
                f = json.loads(msg.fields_json)
                self._judge.on_command_ack(int(f["command"]), int(f["result"]), time.monotonic())
            except (ValueError, TypeError, KeyError, AttributeError):
                return

        for name, cb in (("CURRENT_MODE", on_current_mode), ("COMMAND_ACK", on_ack)):
            try:
                self._direct_subs.append(self._direct.subscribe_message(name, cb))
            except Exception as exc:  # an old MAVSDK without the message: judge by heartbeats only
                log.debug("vehicle: cannot subscribe to %s: %s", name, exc)

    def _on_armed(self, armed: bool) -> None:
        old = self._s.get("armed")
        self._s["armed"] = bool(armed)
        if old is not None and old != armed:
            if armed:
                if not self._latched_this_arming:  # armed by someone else (RC, a ground station)
                    self._latch_home()
            else:
                self._latched_this_arming = False
            self._emit("armed" if armed else "disarmed", "vehicle armed" if armed else "vehicle disarmed")
        self._report_modes(self._judge.on_armed(bool(armed), time.monotonic()))

    def _on_in_air(self, in_air: bool) -> None:
        old = self._s.get("in_air")
        self._s["in_air"] = bool(in_air)
        self._judge.on_in_air(bool(in_air))
        if old is not None and old != in_air:
            self._emit("in_air" if in_air else "landed", "vehicle in the air" if in_air else "vehicle landed")

    def _on_landed_state(self, ls: Any) -> None:
        self._s["landed_state"] = ls.name

    def _on_position(self, p: Any) -> None:
        if math.isfinite(p.latitude_deg) and math.isfinite(p.longitude_deg):
            self._s["latitude_deg"] = p.latitude_deg
            self._s["longitude_deg"] = p.longitude_deg
            self._s["absolute_altitude_m"] = _finite(p.absolute_altitude_m)
            self._s["relative_altitude_m"] = _finite(p.relative_altitude_m)
            self._global_wall = time.monotonic()

    def _on_pos_vel_ned(self, pv: Any) -> None:
        p, v = pv.position, pv.velocity
        if all(math.isfinite(x) for x in (p.north_m, p.east_m, p.down_m)):
            self._raw_local = (p.north_m, p.east_m, p.down_m)
            if (
                not self._s.get("armed")
                and not self._latched_this_arming
                and all(math.isfinite(x) and abs(x) < GROUND_STILL_M_S for x in (v.north_m_s, v.east_m_s, v.down_m_s))
            ):
                self._ground_local = self._raw_local
            h = self._home_local
            self._s["position_ned_m"] = (p.north_m - h[0], p.east_m - h[1], p.down_m - h[2])
            self._s["velocity_ned_m_s"] = (v.north_m_s, v.east_m_s, v.down_m_s)
            self._pos_wall = time.monotonic()

    def _on_quaternion(self, q: Any) -> None:
        w, x, y, z = q.w, q.x, q.y, q.z
        if all(math.isfinite(v) for v in (w, x, y, z)):
            self._s["attitude_q"] = (w, x, y, z)
            # yaw of PX4's ZYX Euler angles (FRD body in NED), from the same message: one stream
            # less to call back into the event loop than subscribing to attitude_euler as well
            self._s["yaw_rad"] = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))

    def _on_home(self, h: Any) -> None:  # MAVSDK's callback thread
        if math.isfinite(h.latitude_deg) and math.isfinite(h.longitude_deg) and math.isfinite(h.absolute_altitude_m):
            home = (h.latitude_deg, h.longitude_deg, h.absolute_altitude_m)
            local = (h.local_north_m, h.local_east_m, h.local_down_m)
            local = local if all(math.isfinite(x) for x in local) else (0.0, 0.0, 0.0)
            old, old_local = self._px4_home, self._px4_home_local
            self._px4_home, self._px4_home_local = home, local
            if not self._home_latched:
                self._home, self._home_local = home, local
            if old is None or (old == home and old_local == local):
                return
            d_alt = home[2] - old[2]
            d_ned = tuple(b - a for a, b in zip(old_local, local, strict=True))
            text = (
                f"PX4 moved its home by {d_ned[0]:+.2f} N {d_ned[1]:+.2f} E {d_ned[2]:+.2f} D m"
                f" (altitude {d_alt:+.2f} m)"
            )
            if self._home_latched:
                text += "; our origin stays where the vehicle armed"
            self._emit_threadsafe(
                "home_changed",
                text,
                d_north_m=d_ned[0],
                d_east_m=d_ned[1],
                d_down_m=d_ned[2],
                d_alt_m=d_alt,
                applied=not self._home_latched,
                px4_home=list(home),
                px4_home_local_ned_m=list(local),
            )

    def _latch_home(self) -> None:
        """At arming: our origin becomes where the vehicle stands (PX4 sets its home there too,
        Commander::arm), until the next arming. Its latitude/longitude/altitude come through
        the last HOME_POSITION (whose global and local coordinates agree in PX4's frame), so a
        HOME_POSITION that arrives after the armed state cannot leave a stale origin."""
        self._home_latched = True
        raw, home = self._ground_local or self._raw_local, self._px4_home
        if raw is not None and home is not None:
            hl = self._px4_home_local
            self._home = ned_to_global(*home, raw[0] - hl[0], raw[1] - hl[1], raw[2] - hl[2])
            self._home_local = raw
        elif home is not None:
            self._home, self._home_local = home, self._px4_home_local

    def _on_battery(self, b: Any) -> None:
        if math.isfinite(b.remaining_percent):
            # MAVSDK 4 reports percent (0..100); older versions 0..1.
            self._s["battery_remaining"] = max(0.0, min(1.0, b.remaining_percent / 100.0))
        if math.isfinite(b.voltage_v):
            self._s["battery_voltage_v"] = b.voltage_v

    def _on_gps(self, g: Any) -> None:
        self._s["gps_fix_type"] = g.fix_type.name
        self._s["gps_satellites"] = int(g.num_satellites)

    def _on_health(self, h: Any) -> None:
        old = self._s.get("health_global_position_ok")
        self._s["health_global_position_ok"] = bool(h.is_global_position_ok)
        self._s["health_local_position_ok"] = bool(h.is_local_position_ok)
        self._s["health_home_position_ok"] = bool(h.is_home_position_ok)
        self._s["health_armable"] = bool(h.is_armable)
        # MAVSDK's first reports can be all False before SYS_STATUS arrived: only a loss after
        # a good position is an event, and only a return after such a loss.
        if old is True and not h.is_global_position_ok:
            self._position_lost = True
            self._emit("position_lost", "PX4 reports no global position (GPS)", EventLevel.critical)
        elif self._position_lost and h.is_global_position_ok:
            self._position_lost = False
            self._emit("position_restored", "PX4 reports a global position again", EventLevel.warning)

    def _on_status_text(self, st: Any) -> None:
        text = st.text
        self._s["last_status_text"] = text
        self._last_status = (time.monotonic(), text)
        self._report_modes(self._judge.on_status_text(text, time.monotonic()))
        self._emit("status_text", text, _STATUS_LEVEL.get(st.type.name, EventLevel.info), severity=st.type.name)
