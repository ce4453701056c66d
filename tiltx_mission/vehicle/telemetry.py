"""The vehicle link's telemetry: the state store, the origin of our positions, and freshness.

:class:`Telemetry` owns what PX4 last reported (the store behind :attr:`Telemetry.state`), when
the positions and the flight mode last came (freshness: positions older than ``stale_after_s``
read as None; ``heartbeat_age_s``), PX4's last STATUSTEXT, whether the global position is lost,
and the wake-up of code waiting for the next message (:attr:`Telemetry.updates`,
:meth:`Telemetry.wait_update`). It does no I/O: its ``on_*`` handlers take MAVSDK's telemetry
items (the link subscribes them: the stream table in :mod:`tiltx_mission.vehicle.link`), update
the store and emit the telemetry events (``link_lost``, ``armed``, ``in_air``, ``home_changed``,
``position_lost``, ``status_text`` ...) through the
:class:`~tiltx_mission.vehicle.connection.VehicleEvents` it is given. The handlers of
:data:`THREAD_STREAMS` run in MAVSDK's callback thread and only store values; the others run in
the event loop.

:class:`Origin` (owned by the telemetry, :attr:`Telemetry.origin`) is the origin of our
positions and goto targets: PX4's home latched at arming, from where the vehicle last stood
still disarmed (:meth:`Origin.latch`; by our ``arm`` when PX4 accepts it, else when PX4's armed
state comes); PX4's later moves of its home are ``home_changed`` events, not applied. The
conventions are in :mod:`tiltx_mission.vehicle.link`'s docstring.

A new telemetry value: a field of :class:`~tiltx_mission.messages.VehicleState`, a handler here
that stores it, and its stream in the link's table (with its rate in :data:`TELEMETRY_RATES_HZ`
if PX4 should send it at another rate)."""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from tiltx_mission.clock import Clock, Wakeup
from tiltx_mission.messages import EventLevel, FlightMode, VehicleState
from tiltx_mission.vehicle.connection import VehicleEvents
from tiltx_mission.vehicle.errors import NotReady, VehicleTimeout
from tiltx_mission.vehicle.geo import ned_to_global

Vec3 = tuple[float, float, float]

FLIGHT_STREAMS = frozenset(("armed", "in_air", "landed_state"))
"""The streams whose changes wake :meth:`Telemetry.wait_flight_update` (and
:meth:`Telemetry.wait_update`): the vehicle's armed and in-air state."""

WAKING_STREAMS = frozenset(("position_velocity_ned", *FLIGHT_STREAMS))
"""The streams whose messages wake :meth:`Telemetry.wait_update`: the local position and
velocity (each message) and the flight state (its changes)."""

LOOP_STREAMS = frozenset(("connection", "status_text"))
"""The streams handled in the event loop (an asyncio task each): the link state (it comes only
when it changes) and PX4's STATUSTEXT (each text is an event)."""

THREAD_STREAMS = frozenset(
    (
        "position",
        "position_velocity_ned",
        "attitude_quaternion",
        "home",
        "battery",
        "gps_info",
        "landed_state",
        "flight_mode",
        "armed",
        "in_air",
        "health",
    )
)
"""The streams handled in MAVSDK's callback thread: every one but :data:`LOOP_STREAMS`. Their
handlers there store values; a message that says something new for the loop (a change of the
flight mode, the armed or in-air state, the landed state or PX4's health) is handed to the
loop, where its events are emitted and the mode judge hears it (:mod:`tiltx_mission.vehicle.link`'s
stream table); the others do not wake the loop, unless something waits in
:meth:`Telemetry.wait_update` for the local position. That is every message but a few a minute:
about 35 a second that would otherwise each wake the loop. :attr:`Telemetry.state` copies the
values in one step (``dict(...)``)."""

TELEMETRY_RATES_HZ: dict[str, float] = {
    "set_rate_position": 2.0,
    "set_rate_position_velocity_ned": 10.0,
    "set_rate_attitude_quaternion": 10.0,
    "set_rate_attitude_euler": 10.0,
}
"""What the supervisor needs (hold checks, the log, the dashboard): PX4's onboard link sends
attitude and position far faster, and every message costs a Python callback (in MAVSDK's
thread for :data:`THREAD_STREAMS`, in the event loop for the others).
The local position and velocity (hold checks, takeoff altitude, the tip in NED) and the
attitude come at 10 Hz; the global position (``position``: latitude, longitude, altitudes;
for the log and the dashboard) at 2 Hz.
(ATTITUDE, MAVSDK's attitude_euler, is not subscribed — the yaw comes from the quaternion —
but its rate is set too, so PX4 does not send it at the onboard link's full rate.)"""

CURRENT_MODE_HZ = 5.0
"""PX4's CURRENT_MODE (streamed at 0.5 Hz): asked for at this rate, to tell PX4's failsafe modes
from a pilot's switch soon after the heartbeat shows the change."""

LANDED_KNOWN = frozenset(("ON_GROUND", "IN_AIR", "TAKING_OFF", "LANDING"))
"""MAVSDK's landed states that say whether the vehicle is in the air (all but ON_GROUND are, as
MAVSDK derives its in-air flag); UNKNOWN says nothing."""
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


def flight_mode_of(mode: Any) -> FlightMode:
    """MAVSDK's flight mode as ours (``unknown`` for one we do not name)."""
    try:
        return FlightMode(mode.name)
    except ValueError:
        return FlightMode.unknown


def changes(key: Callable[[Any], Any]) -> Callable[[Any], bool]:
    """A stream handler for MAVSDK's thread: True for an item whose ``key`` differs from the
    item's before (the first included) — an item the loop must hear — else False."""
    last: list[Any] = [object()]

    def changed(item: Any) -> bool:
        k = key(item)
        if k == last[0]:
            return False
        last[0] = k
        return True

    return changed


def health_key(h: Any) -> tuple[bool, bool, bool, bool]:
    """What :meth:`Telemetry.on_health` reads of MAVSDK's health (a repeat of it changes nothing)."""
    return (
        bool(h.is_global_position_ok),
        bool(h.is_local_position_ok),
        bool(h.is_home_position_ok),
        bool(h.is_armable),
    )


@dataclass(frozen=True)
class HomeMove:
    """PX4 moved its home: by ``d_ned_m`` (its local frame) and ``d_alt_m`` (AMSL); ``applied``
    when our origin moved with it (not yet latched)."""

    d_ned_m: Vec3
    d_alt_m: float
    applied: bool
    px4_home: Vec3
    px4_home_local_ned_m: Vec3


class Origin:
    """The origin of our positions (see the module docstring). Fed PX4's home and local
    position by the telemetry, the armed state's changes by the telemetry, and our own arming
    by the commands."""

    def __init__(self) -> None:
        self._home: Vec3 | None = None  # origin: lat, lon, alt AMSL
        self._home_local: Vec3 = (0.0, 0.0, 0.0)  # origin in PX4's local frame
        self._px4_home: Vec3 | None = None
        self._px4_home_local: Vec3 = (0.0, 0.0, 0.0)
        self._latched = False
        self._raw_local: Vec3 | None = None  # PX4's local position, last
        # PX4's local position, last seen with the vehicle disarmed and standing still: where the
        # next arming latches our origin. (PX4's armed state comes with its heartbeat, up to a
        # second late: by then our takeoff may have lifted the vehicle.)
        self._ground_local: Vec3 | None = None
        self._latched_this_arming = False  # by arm()'s ack, before the armed state came
        self._armed = False
        self._px4_home_local_unset = False  # the last HOME_POSITION's x, y, z were 0 (see on_home)

    @property
    def home(self) -> Vec3 | None:
        """The origin as (latitude_deg, longitude_deg, altitude_amsl_m), once PX4 sent a home."""
        return self._home

    @property
    def px4_home(self) -> Vec3 | None:
        """PX4's home position as PX4 reports it now."""
        return self._px4_home

    def ned_to_global(self, north_m: float, east_m: float, down_m: float) -> Vec3:
        """Local NED relative to the origin → (latitude_deg, longitude_deg, altitude_amsl_m)."""
        if self._home is None:
            raise NotReady("home position not known yet", ["home position"])
        return ned_to_global(*self._home, north_m, east_m, down_m)

    def on_local(self, raw: Vec3, velocity: Vec3, armed: bool) -> Vec3:
        """PX4's local position (its EKF frame) and velocity: the position relative to the origin."""
        self._raw_local = raw
        self._armed = armed
        if (
            not armed
            and not self._latched_this_arming
            and all(math.isfinite(x) and abs(x) < GROUND_STILL_M_S for x in velocity)
        ):
            self._ground_local = raw
        h = self._home_local
        return (raw[0] - h[0], raw[1] - h[1], raw[2] - h[2])

    def on_home(self, home: Vec3, local: Vec3) -> HomeMove | None:
        """PX4's HOME_POSITION (global, and in its local frame); the move if it moved.

        PX4 may set its home's global position before its local one (commander
        ``HomePosition``: ``valid_lpos`` false while its local position is not yet valid); the
        message then carries x, y, z = 0 beside the vehicle's latitude/longitude. On the ground
        that home is where the vehicle stands, so until our origin is first latched its local
        coordinates are the vehicle's (seen on PX4 SITL on external vision, the vehicle 0.13 m
        from the EKF origin: taken as 0, every goto landed 0.13 m off; indoors the vehicle may
        stand metres from the arena's origin). Once latched, PX4's home has had a valid local
        position, and x, y, z = 0 are taken as they come."""
        self._px4_home_local_unset = local == (0.0, 0.0, 0.0) and not self._latched
        if self._px4_home_local_unset and not self._armed and self._ground_local is not None:
            local, self._px4_home_local_unset = self._ground_local, False
        old, old_local = self._px4_home, self._px4_home_local
        self._px4_home, self._px4_home_local = home, local
        if not self._latched:
            self._home, self._home_local = home, local
        if old is None or (old == home and old_local == local):
            return None
        d_ned = (local[0] - old_local[0], local[1] - old_local[1], local[2] - old_local[2])
        return HomeMove(d_ned, home[2] - old[2], not self._latched, home, local)

    def on_armed_changed(self, armed: bool) -> None:
        """PX4's armed state changed: an arming we did not latch for (RC, a ground station)
        latches now; a disarm ends this arming."""
        if armed:
            if not self._latched_this_arming:
                self.latch()
        else:
            self._latched_this_arming = False

    def on_our_arming(self) -> None:
        """PX4 accepted our arm command: latch now, before its armed state comes."""
        if not self._latched_this_arming:
            self.latch()
            self._latched_this_arming = True

    def latch(self) -> None:
        """At arming: our origin becomes where the vehicle stands (PX4 sets its home there too,
        Commander::arm), until the next arming. Its latitude/longitude/altitude come through
        the last HOME_POSITION (whose global and local coordinates agree in PX4's frame), so a
        HOME_POSITION that arrives after the armed state cannot leave a stale origin."""
        self._latched = True
        raw, home = self._ground_local or self._raw_local, self._px4_home
        if raw is not None and home is not None:
            hl = raw if self._px4_home_local_unset else self._px4_home_local
            self._home = ned_to_global(*home, raw[0] - hl[0], raw[1] - hl[1], raw[2] - hl[2])
            self._home_local = raw
        elif home is not None:
            self._home, self._home_local = home, self._px4_home_local


class Telemetry:
    """The link's telemetry and state (see the module docstring)."""

    def __init__(self, clock: Clock, events: VehicleEvents, *, stale_after_s: float = 1.5) -> None:
        self.clock = clock
        self.stale_after_s = stale_after_s
        """Positions and velocities older than this (wall seconds) read as None."""
        self.origin = Origin()
        self.updates = Wakeup()
        """Woken by the link after each local position message and each change of
        :data:`FLIGHT_STREAMS` (:data:`WAKING_STREAMS`; see :meth:`wait_update`)."""
        self.flight_updates = Wakeup()
        """Woken by the link after each change of :data:`FLIGHT_STREAMS` (see :meth:`wait_flight_update`)."""
        self._events = events
        self._s: dict[str, Any] = {}
        self._pos_wall = -math.inf  # when the last local / global position arrived
        self._global_wall = -math.inf
        self._last_mode_wall: float | None = None
        self._last_status: tuple[float, str] | None = None
        self._position_lost = False
        self._in_air_said: bool | None = None  # the in-air state as last reported (loop only)
        self._landed_name: str | None = None  # the last landed state (MAVSDK's thread only)

    # ------------------------------------------------------------------ queries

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
        return VehicleState(t_s=self.clock.now(), heartbeat_age_s=hb_age, home_set=self.origin.home is not None, **s)

    @property
    def armed(self) -> bool | None:
        """PX4's armed state as last reported (None before the first report)."""
        armed: bool | None = self._s.get("armed")
        return armed

    @property
    def flight_mode(self) -> FlightMode | None:
        mode: FlightMode | None = self._s.get("flight_mode")
        return mode

    @property
    def yaw_rad(self) -> float | None:
        yaw: float | None = self._s.get("yaw_rad")
        return yaw

    async def status_text_since(self, t: float, wait_s: float) -> str | None:
        """PX4's last STATUSTEXT if it came at or after ``t`` (``time.monotonic()``), waiting up
        to ``wait_s`` for one; else None."""
        deadline = time.monotonic() + wait_s
        while True:
            last = self._last_status
            if last is not None and last[0] >= t:
                return last[1]
            if time.monotonic() >= deadline:
                return None
            await asyncio.sleep(0.02)

    async def wait_update(self, timeout_s: float) -> bool:
        """Wait until the next local position and velocity message or change of the armed,
        in-air or landed state, or ``timeout_s`` wall seconds; True when one came. For code that
        waits on a condition of the vehicle state: it re-checks when the state changed, not on a
        timer of its own (under ``--time-scale`` a wall-clock poll would see the simulated
        vehicle late)."""
        return await self.updates.sleep(timeout_s)

    async def wait_flight_update(self, timeout_s: float) -> bool:
        """Wait until the armed or in-air state (or the landed state) changes, or ``timeout_s``
        wall seconds; True when it did. For a condition of those alone (a touchdown, the
        disarm after it): the positions that come meanwhile do not wake it."""
        return await self.flight_updates.sleep(timeout_s)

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

    async def wait_ready(
        self, min_battery: float = 0.3, timeout_s: float = 30.0, *, global_from_estimate: bool = False
    ) -> VehicleState:
        """Wait until the vehicle can fly the mission: connected, global and local position,
        home, PX4's pre-arm checks passing (armable), battery at least ``min_battery`` (0..1).
        ``global_from_estimate``: PX4's global position estimate stands for MAVSDK's global
        position health (a mocap mission: PX4's GPS sensor is off).
        Raises :class:`NotReady` naming everything missing at the deadline, or at once when the
        battery is known to be below the minimum (it will not charge)."""
        deadline = time.monotonic() + timeout_s
        while True:
            st = self.state
            missing: list[str] = []
            if not st.connected:
                missing.append("link (no heartbeat)")
            # (a GPS-less PX4 on external vision reports its GPS sensor unhealthy, which MAVSDK
            # reads as no global position: with ``global_from_estimate`` PX4's global position
            # estimate, fresh, counts)
            if not (st.health_global_position_ok or (global_from_estimate and st.latitude_deg is not None)):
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

    # ------------------------------------------------------------------ handlers

    def set_connected(self) -> None:
        """The link found the vehicle (no event: ``connected`` is the link's)."""
        self._s["connected"] = True

    def on_connected(self, connected: bool) -> None:
        was = self._s.get("connected", False)
        self._s["connected"] = bool(connected)
        if was and not connected:
            self._events.emit("link_lost", "no heartbeat from the vehicle (MAVSDK: disconnected)", EventLevel.critical)
        elif connected and not was:
            self._events.emit("link_restored", "heartbeats from the vehicle again", EventLevel.warning)

    def on_heartbeat(self, _mode: Any) -> None:  # MAVSDK's thread
        """MAVSDK's flight mode comes with every HEARTBEAT: the heartbeat's time, when it came."""
        self._last_mode_wall = time.monotonic()

    def on_flight_mode(self, mode: Any) -> FlightMode:
        """MAVSDK's flight mode (a change of it; the loop): stored, and returned as ours."""
        self._last_mode_wall = time.monotonic()
        new = flight_mode_of(mode)
        self._s["flight_mode"] = new
        return new

    def on_armed(self, armed: bool) -> None:
        old = self._s.get("armed")
        self._s["armed"] = bool(armed)
        if old is not None and old != armed:
            self.origin.on_armed_changed(bool(armed))
            self._events.emit("armed" if armed else "disarmed", "vehicle armed" if armed else "vehicle disarmed")

    @property
    def landed_state_known(self) -> bool:
        """The landed state says whether the vehicle is in the air (then it alone decides)."""
        return self._s.get("landed_state") in LANDED_KNOWN

    def on_in_air(self, in_air: bool) -> None:
        """MAVSDK's in-air flag (a change of it, or of :attr:`landed_state_known`; the loop):
        taken only while no landed state is known (a vehicle without EXTENDED_SYS_STATE);
        otherwise the landed state, the same message's, decides alone."""
        if self.landed_state_known:
            return
        self._s["in_air"] = bool(in_air)
        self._say_in_air(bool(in_air))

    def on_landed_state(self, ls: Any) -> bool:  # MAVSDK's thread
        """MAVSDK's landed state, from the same EXTENDED_SYS_STATE as its in-air flag but on a
        stream of its own: the in-air flag follows it, so a state never has the two disagree
        (after a link loss the streams come back in any order, and the other stream's older
        value cannot flip the flag back). Stored at once; True when it changed (the loop then
        reports it: :meth:`on_landed_change`)."""
        name = ls.name
        self._s["landed_state"] = name
        if name in LANDED_KNOWN:
            self._s["in_air"] = name != "ON_GROUND"
        changed, self._landed_name = name != self._landed_name, name
        return changed

    def on_landed_change(self, ls: Any) -> None:
        """A change of the landed state, in the loop: the in-air state's event if it changed."""
        if ls.name in LANDED_KNOWN:
            self._say_in_air(ls.name != "ON_GROUND")

    def _say_in_air(self, in_air: bool) -> None:
        old, self._in_air_said = self._in_air_said, in_air
        if old is not None and old != in_air:
            self._events.emit("in_air" if in_air else "landed", "vehicle in the air" if in_air else "vehicle landed")

    def on_position(self, p: Any) -> None:
        if math.isfinite(p.latitude_deg) and math.isfinite(p.longitude_deg):
            self._s["latitude_deg"] = p.latitude_deg
            self._s["longitude_deg"] = p.longitude_deg
            self._s["absolute_altitude_m"] = _finite(p.absolute_altitude_m)
            self._s["relative_altitude_m"] = _finite(p.relative_altitude_m)
            self._global_wall = time.monotonic()

    def on_position_velocity_ned(self, pv: Any) -> None:
        p, v = pv.position, pv.velocity
        if all(math.isfinite(x) for x in (p.north_m, p.east_m, p.down_m)):
            self._s["position_ned_m"] = self.origin.on_local(
                (p.north_m, p.east_m, p.down_m), (v.north_m_s, v.east_m_s, v.down_m_s), bool(self._s.get("armed"))
            )
            self._s["velocity_ned_m_s"] = (v.north_m_s, v.east_m_s, v.down_m_s)
            self._pos_wall = time.monotonic()

    def on_attitude_quaternion(self, q: Any) -> None:
        w, x, y, z = q.w, q.x, q.y, q.z
        if all(math.isfinite(v) for v in (w, x, y, z)):
            self._s["attitude_q"] = (w, x, y, z)
            # yaw of PX4's ZYX Euler angles (FRD body in NED), from the same message: one stream
            # less to call back into the event loop than subscribing to attitude_euler as well
            self._s["yaw_rad"] = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))

    def on_home(self, h: Any) -> None:  # MAVSDK's callback thread
        if math.isfinite(h.latitude_deg) and math.isfinite(h.longitude_deg) and math.isfinite(h.absolute_altitude_m):
            local = (h.local_north_m, h.local_east_m, h.local_down_m)
            local = local if all(math.isfinite(x) for x in local) else (0.0, 0.0, 0.0)
            move = self.origin.on_home((h.latitude_deg, h.longitude_deg, h.absolute_altitude_m), local)
            if move is None:
                return
            d = move.d_ned_m
            text = f"PX4 moved its home by {d[0]:+.2f} N {d[1]:+.2f} E {d[2]:+.2f} D m (altitude {move.d_alt_m:+.2f} m)"
            if not move.applied:
                text += "; our origin stays where the vehicle armed"
            self._events.emit_threadsafe(
                "home_changed",
                text,
                d_north_m=d[0],
                d_east_m=d[1],
                d_down_m=d[2],
                d_alt_m=move.d_alt_m,
                applied=move.applied,
                px4_home=list(move.px4_home),
                px4_home_local_ned_m=list(move.px4_home_local_ned_m),
            )

    def on_battery(self, b: Any) -> None:
        if math.isfinite(b.remaining_percent):
            # MAVSDK 4 reports percent (0..100); older versions 0..1.
            self._s["battery_remaining"] = max(0.0, min(1.0, b.remaining_percent / 100.0))
        if math.isfinite(b.voltage_v):
            self._s["battery_voltage_v"] = b.voltage_v

    def on_gps_info(self, g: Any) -> None:
        self._s["gps_fix_type"] = g.fix_type.name
        self._s["gps_satellites"] = int(g.num_satellites)

    def on_health(self, h: Any) -> None:
        old = self._s.get("health_global_position_ok")
        self._s["health_global_position_ok"] = bool(h.is_global_position_ok)
        self._s["health_local_position_ok"] = bool(h.is_local_position_ok)
        self._s["health_home_position_ok"] = bool(h.is_home_position_ok)
        self._s["health_armable"] = bool(h.is_armable)
        # MAVSDK's first reports can be all False before SYS_STATUS arrived: only a loss after
        # a good position is an event, and only a return after such a loss.
        if old is True and not h.is_global_position_ok:
            self._position_lost = True
            self._events.emit("position_lost", "PX4 reports no global position (GPS)", EventLevel.critical)
        elif self._position_lost and h.is_global_position_ok:
            self._position_lost = False
            self._events.emit("position_restored", "PX4 reports a global position again", EventLevel.warning)

    def on_status_text(self, st: Any) -> None:
        text = st.text
        self._s["last_status_text"] = text
        self._last_status = (time.monotonic(), text)
        self._events.emit("status_text", text, _STATUS_LEVEL.get(st.type.name, EventLevel.info), severity=st.type.name)
