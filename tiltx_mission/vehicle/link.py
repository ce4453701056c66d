"""The vehicle link: PX4 through MAVSDK 4's in-process core.

One small interface for the supervisor (:class:`Vehicle`): connect, wait until ready, arm,
take off, go to a local NED position, hold, land, return to launch, disarm, and on the bench a PX4
actuator (motor) test — every call with a timeout and a typed error (:mod:`.errors`) that carries PX4's
answer — plus a telemetry state
(:attr:`Vehicle.state`, a :class:`~tiltx_mission.messages.VehicleState`) and events.

Conventions
-----------
* **Frames.** Positions are PX4 local NED in metres relative to a **fixed origin**: PX4's home
  where the vehicle stood when it armed (before the first arming, PX4's current home). PX4 keeps
  moving its home after that — at the takeoff detection, and its altitude for up to 120 s after
  takeoff in steps above 1 m (commander ``HomePosition.cpp``; on SITL by ±1 m every few
  seconds) — so subtracting the live HOME_POSITION would make positions and holds jump while PX4
  holds still. Each such move is a ``home_changed`` event (with the deltas, ``applied=False``
  once the origin is latched); :attr:`Vehicle.px4_home` is PX4's home as it reports it now.
  MAVSDK's ``position_velocity_ned`` is relative to PX4's EKF origin; the origin's local
  coordinates are subtracted. Yaw is radians, NED (0 = north, clockwise positive).
* **Going to a local position.** :meth:`Vehicle.goto_ned` turns the NED offset into latitude,
  longitude and AMSL altitude from the origin with PX4's own projection (:mod:`.geo`) and sends
  PX4's DO_REPOSITION itself (MavlinkDirect): a COMMAND_INT in MAV_FRAME_GLOBAL_INT (PX4 main
  refuses any other frame with UNSUPPORTED_MAV_FRAME, ``mavlink_receiver.cpp``; MAVSDK 4.1's
  ``goto_location`` sends frame 0) with the mode-change flag that PX4's commander requires;
  PX4 flies there and holds in Hold mode. MAVLink's 1e-7° integer coordinates give about 1 cm.
* **Holding near a target: PX4 Hold / reposition, not offboard.** With Hold the position loop
  runs on the flight controller: if our process stalls, crashes or loses the companion link the
  vehicle keeps holding where it was told, the pilot can take over with the RC mode switch, and
  PX4's speed and acceleration limits apply. Offboard would make our asyncio loop the position
  controller, and its failsafe would not protect us: MAVSDK's core re-sends the last offboard
  setpoint on its own thread even when our loop is blocked (seen: a 3 s stall kept setpoints
  flowing), so PX4's offboard-loss failsafe never fires while the supervisor is frozen. Fine
  approach moves are therefore successive repositions, and "are we there?" is answered by
  :class:`~tiltx_mission.vehicle.hold.HoldMonitor` on the telemetry.
* **Whose mode change?** Before each command that changes the flight mode we record the chain
  of modes it leads to (takeoff → TAKEOFF, HOLD; RTL → RETURN_TO_LAUNCH, LAND; land → LAND; hold
  and goto → HOLD) and the time. A new mode is ours (``mode_changed``) if it is in that chain and
  either arrives within ``mode_window_s`` of the command or follows the previous mode of the
  chain. PX4's own changes are ``mode_changed_by_vehicle`` with ``data.reason``:
  ``takeoff_complete`` (TAKEOFF → HOLD), ``after_disarm`` (PX4 leaves LAND / RTL / TAKEOFF for
  the last mode the user chose when it disarms, UserModeIntention::onDisarm) and ``failsafe``
  (PX4's CURRENT_MODE shows the new mode with a different *intended* mode — its failsafe state
  machine chose it — or PX4 said "Failsafe activated", which PX4 main sends to a ground
  station's link only, not to our companion link). A change nothing explains within
  ``mode_classify_s`` (0.6 s, usually much less: CURRENT_MODE is asked for at 5 Hz, and one
  showing the user's intention settles it at once) is the safety pilot's RC or a ground station:
  ``mode_changed_externally``, which clears the chain.
* **Mode commands complete when PX4 shows the mode.** PX4 main acks DO_SET_MODE twice
  (mavlink_receiver ACCEPTED at once, then commander, which may refuse with
  TEMPORARILY_REJECTED and, to a ground station only, "Switching to X is currently not
  available"): hold, land, RTL, takeoff and goto return only once a heartbeat or CURRENT_MODE
  after the command shows the mode (within ``mode_confirm_s``); a late refusal or a mode that
  never shows raises :class:`VehicleCommandDenied` with PX4's answer and its text if any.
* **Companion computer.** MAVSDK is configured as an onboard computer (system 1, component 195),
  so PX4 counts QGC's heartbeats, not ours, for its data-link-loss failsafe (docs/sitl.md).
* **Timeouts.** Each call waits at most ``timeout_s`` (wall clock) for PX4's acknowledgement
  via MAVSDK's callback API, so no executor thread is held; MAVSDK itself gives up after its
  retries (~2 s without an ack) with TIMEOUT. Both become :class:`VehicleTimeout`.
* **Telemetry.** One asyncio task per MAVSDK stream keeps the state current. MAVSDK reports
  the flight mode on every HEARTBEAT, so ``heartbeat_age_s`` is the wall-clock time since the
  last flight-mode report. Positions and velocities not refreshed for ``stale_after_s``
  (1.5 s wall) read as None — an old position must never look like a good hold. ``t_s`` of the
  state and of events is the ``clock`` given to :meth:`Vehicle.connect` (the supervisor's;
  scaled in simulation).

Events (``Event.source == "vehicle"``), on :attr:`Vehicle.events` (an ``asyncio.Queue``; the
oldest is dropped when it is full) and to every :meth:`Vehicle.add_listener` callback:
``connected``, ``link_lost``, ``link_restored``, ``armed``, ``disarmed``, ``in_air``,
``landed``, ``mode_changed`` (ours), ``mode_changed_by_vehicle`` (PX4's own; ``data.reason``),
``mode_changed_externally`` (a pilot or ground station), ``home_changed``, ``position_lost``,
``position_restored``, ``status_text`` (PX4's STATUSTEXT; ``data.severity``),
``motor_test_stopped`` (a renewal of the bench motor test failed).
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import logging
import math
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

from tiltx_mission.clock import Clock, ScaledClock, Wakeup
from tiltx_mission.errors import UserError
from tiltx_mission.messages import Event, EventLevel, FlightMode, VehicleState
from tiltx_mission.vehicle.errors import (
    NotReady,
    VehicleCommandDenied,
    VehicleError,
    VehicleLinkError,
    VehicleTimeout,
)
from tiltx_mission.vehicle.geo import ned_to_global
from tiltx_mission.vehicle.px4_modes import decode_custom_mode

log = logging.getLogger(__name__)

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


URL_SCHEMES = ("udpin://", "udpout://", "tcpin://", "tcpout://", "serial://")

# Mode chains a command leads to (see the module docstring).
GROUND_STILL_M_S = 0.2  # a disarmed vehicle slower than this on each axis stands where it will arm
CHAIN_TAKEOFF = (FlightMode.takeoff, FlightMode.hold)
CHAIN_HOLD = (FlightMode.hold,)
CHAIN_LAND = (FlightMode.land,)
CHAIN_RTL = (FlightMode.return_to_launch, FlightMode.land)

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

Listener = Callable[[Event], Any]


def check_url(url: str) -> str:
    """Raise :class:`UserError` unless ``url`` looks like a MAVSDK connection URL."""
    text = url.strip()
    if not text.startswith(URL_SCHEMES):
        raise UserError(
            f"vehicle URL {url!r}: expected one of {', '.join(s + '...' for s in URL_SCHEMES)} (e.g. udpin://0.0.0.0:14540)"
        )
    rest = text.split("://", 1)[1]
    if text.startswith("serial://"):
        if ":" not in rest or not rest.rsplit(":", 1)[1].isdigit():
            raise UserError(f"vehicle URL {url!r}: a serial URL needs the baud rate, e.g. serial:///dev/ttyAMA0:921600")
    else:
        _host, sep, port = rest.rpartition(":")
        if not sep or not port.isdigit() or not 0 < int(port) < 65536:
            raise UserError(f"vehicle URL {url!r}: expected HOST:PORT with a port 1..65535")
    return text


@dataclass
class _Expect:
    chain: tuple[FlightMode, ...]
    t_wall: float
    command: str


class Vehicle:
    """A connected vehicle. Create with ``await Vehicle.connect(url)``; close with
    ``await v.close()`` (or ``async with``)."""

    def __init__(self, url: str, *, clock: Clock, mode_window_s: float, event_queue_size: int) -> None:
        self.url = url
        self.clock = clock
        self.mode_window_s = mode_window_s
        self.stale_after_s = 1.5
        self.events: asyncio.Queue[Event] = asyncio.Queue(maxsize=event_queue_size)
        self._listeners: list[Listener] = []
        self._mavsdk: Any = None
        self._system: Any = None
        self._telemetry: Any = None
        self._action: Any = None
        self._direct: Any = None
        self._tasks: list[asyncio.Task[None]] = []
        self._thread_subscriptions: list[tuple[Callable[[Any], None], Any]] = []  # (unsubscribe, handle)
        self._update = Wakeup()  # see wait_update
        self._closed = False
        self._expect: _Expect | None = None
        self._s: dict[str, Any] = {}
        # The origin of our positions: PX4's home latched at arming (before the first arming,
        # PX4's current home); PX4's later moves of its home are events, not applied.
        self._home: tuple[float, float, float] | None = None  # origin: lat, lon, alt AMSL
        self._home_local = (0.0, 0.0, 0.0)  # origin in PX4's local frame
        self._px4_home: tuple[float, float, float] | None = None
        self._px4_home_local = (0.0, 0.0, 0.0)
        self._home_latched = False
        self._raw_local: tuple[float, float, float] | None = None  # PX4's local position, last
        # PX4's local position, last seen with the vehicle disarmed and standing still: where the
        # next arming latches our origin. (PX4's armed state comes with its heartbeat, up to a
        # second late: by then our takeoff may have lifted the vehicle.)
        self._ground_local: tuple[float, float, float] | None = None
        self._latched_this_arming = False  # by arm()'s ack, before the armed state came
        self._direct_subs: list[Any] = []
        self._current_mode: tuple[float, FlightMode, FlightMode] | None = None  # wall, mode, intended
        self._mode_seen: collections.deque[tuple[float, FlightMode]] = collections.deque(maxlen=64)
        self._late_acks: collections.deque[tuple[float, int, int]] = collections.deque(maxlen=64)  # wall, cmd, result
        self._pending_mode: dict[str, Any] | None = None
        self._disarmed_wall = -math.inf
        self._failsafe_text_wall = -math.inf
        self._motor_task: asyncio.Task[None] | None = None
        self._last_mode_wall: float | None = None
        self._last_status: tuple[float, str] | None = None
        self._position_lost = False
        self._takeoff_alt_m: float | None = None
        self._pos_wall = -math.inf  # when the last local / global position arrived
        self._global_wall = -math.inf
        self.system_id: int | None = None
        self._loop: asyncio.AbstractEventLoop | None = None

    # ------------------------------------------------------------------ connect / close

    @classmethod
    async def connect(
        cls,
        url: str,
        timeout_s: float = 10.0,
        *,
        clock: Clock | None = None,
        mode_window_s: float = 5.0,
        event_queue_size: int = 1000,
        stale_after_s: float = 1.5,
    ) -> Vehicle:
        """Listen/connect on ``url`` (MAVSDK syntax: ``udpin://0.0.0.0:14540``,
        ``udpout://host:port``, ``tcpout://host:port``, ``serial:///dev/ttyAMA0:921600``) and
        wait for the first autopilot. Raises :class:`UserError` for a malformed URL,
        :class:`VehicleLinkError` if the link cannot be opened, :class:`VehicleTimeout` if no
        autopilot is heard within ``timeout_s``."""
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
        from mavsdk.plugins.action import Action
        from mavsdk.plugins.mavlink_direct import MavlinkDirect

        url = check_url(url)
        self = cls(url, clock=clock or ScaledClock(1.0), mode_window_s=mode_window_s, event_queue_size=event_queue_size)
        self.stale_after_s = stale_after_s
        self._loop = asyncio.get_running_loop()
        # The companion computer it is (MAVSDK: system 1, component 195, heartbeats of type
        # MAV_TYPE_ONBOARD_CONTROLLER), not a ground station: PX4 then does not count our link
        # as its GCS link (the data-link-loss failsafe watches QGC's), see docs/sitl.md.
        config = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        self._mavsdk = Mavsdk(config)
        try:
            try:
                await asyncio.wait_for(self._mavsdk.add_any_connection(url), timeout=max(1.0, timeout_s))
            except TimeoutError:
                raise VehicleTimeout(
                    f"opening {url} took longer than {timeout_s:g} s", command="connect", result="TIMEOUT"
                ) from None
            except Exception as exc:
                text = str(exc)
                if "URL_INVALID" in text:
                    raise UserError(f"vehicle URL {url!r}: MAVSDK rejects it ({text})") from None
                raise VehicleLinkError(f"cannot open {url}: {text}", command="connect", result=text) from None
            try:
                system = await asyncio.wait_for(self._mavsdk.first_autopilot(timeout_s), timeout=timeout_s + 2.0)
            except TimeoutError:
                system = None
            if system is None:
                raise VehicleTimeout(
                    f"no autopilot heard on {url} within {timeout_s:g} s", command="connect", result="TIMEOUT"
                )
            self._system = system
            # Plugins right after discovery (one created late was seen to report stale state).
            self._telemetry = TelemetryAsync(system)
            self._action = Action(system._system)
            self._direct = MavlinkDirect(system._system)
            self.system_id = await system.get_system_id()
            self._subscribe_direct()
        except BaseException:
            await self._destroy()
            raise
        self._s["connected"] = True
        await self._set_rates()
        self._start_streams()
        self._emit("connected", f"vehicle (system {self.system_id}) connected on {url}")
        return self

    async def close(self) -> None:
        """Stop the telemetry tasks and release MAVSDK (idempotent)."""
        if self._closed:
            return
        self._closed = True
        if self._motor_task is not None:
            self._motor_task.cancel()
        for t in self._tasks:
            t.cancel()
        if self._tasks:
            await asyncio.gather(*self._tasks, return_exceptions=True)
        self._tasks = []
        subs, self._thread_subscriptions = self._thread_subscriptions, []
        if self._direct is not None:
            subs += [(self._direct.unsubscribe_message, h) for h in self._direct_subs]
        self._direct_subs = []
        for unsubscribe, handle in subs:
            try:
                unsubscribe(handle)
            except Exception:  # the plugin is gone with the link: nothing left to stop
                log.debug("vehicle: unsubscribing failed", exc_info=True)
        await self._destroy()

    async def _destroy(self) -> None:
        m, self._mavsdk = self._mavsdk, None
        if m is not None:
            # destroy() joins MAVSDK's threads: keep the loop free meanwhile.
            await asyncio.get_running_loop().run_in_executor(None, m.destroy)

    async def __aenter__(self) -> Vehicle:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    # ------------------------------------------------------------------ events

    def add_listener(self, callback: Listener) -> Callable[[], None]:
        """Call ``callback(event)`` for every event (in the loop's thread). Returns a function
        that removes it."""
        self._listeners.append(callback)
        return lambda: self._listeners.remove(callback) if callback in self._listeners else None

    def _emit(self, kind: str, message: str, level: EventLevel = EventLevel.info, **data: Any) -> None:
        ev = Event(t_s=self.clock.now(), level=level, source="vehicle", kind=kind, message=message, data=data)
        log.log(
            logging.WARNING if level in (EventLevel.warning, EventLevel.error, EventLevel.critical) else logging.INFO,
            "%s: %s",
            kind,
            message,
        )
        if self.events.full():
            with contextlib.suppress(asyncio.QueueEmpty):
                self.events.get_nowait()
        self.events.put_nowait(ev)
        for cb in list(self._listeners):
            try:
                cb(ev)
            except Exception:
                log.exception("vehicle event listener failed")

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

    def _on_flight_mode(self, mode: Any) -> None:
        now = time.monotonic()
        self._last_mode_wall = now
        try:
            new = FlightMode(mode.name)
        except ValueError:
            new = FlightMode.unknown
        self._mode_seen.append((now, new))
        old = self._s.get("flight_mode")
        self._s["flight_mode"] = new
        if old is None or old == new:
            return
        if self._pending_mode is not None:  # a change still being judged: judge it on what we know
            self._resolve_pending_mode(final=True)
        data = {
            "from": old.value,
            "to": new.value,
            "armed": self._s.get("armed", False),
            "in_air": self._s.get("in_air", False),
        }
        self._pending_mode = {"old": old, "new": new, "t_wall": now, "data": data}
        if self._px4_reason(old, new, now) == "after_disarm":  # PX4's, whatever we commanded before
            self._resolve_pending_mode(final=True)
            return
        self._pending_mode = None
        e = self._expect
        if e is not None and new in e.chain and (now - e.t_wall <= self.mode_window_s or old in e.chain):
            self._emit(
                "mode_changed",
                f"flight mode {old.value} → {new.value} ({e.command})",
                EventLevel.info,
                command=e.command,
                **data,
            )
            return
        self._pending_mode = {"old": old, "new": new, "t_wall": now, "data": data}
        if not self._resolve_pending_mode(final=False):
            loop = asyncio.get_running_loop()
            pending = self._pending_mode
            loop.call_later(
                self.mode_classify_s,
                lambda: self._resolve_pending_mode(final=True) if self._pending_mode is pending else None,
            )

    mode_classify_s = 0.6
    """Wall seconds a mode change we did not command waits for PX4's word on it (CURRENT_MODE,
    a failsafe STATUSTEXT) before it counts as the pilot's or a ground station's."""

    _AFTER_DISARM_FROM = frozenset((FlightMode.land, FlightMode.return_to_launch, FlightMode.takeoff))

    def _px4_reason(self, old: FlightMode, new: FlightMode, t_change: float) -> str | None:
        """Why PX4 changed the mode by itself, or None if nothing says it did (yet).

        * ``takeoff_complete``: TAKEOFF → HOLD (commander, when the takeoff is done);
        * ``after_disarm``: on disarm PX4 returns from LAND / RTL / TAKEOFF to the last mode the
          user chose that allows arming (UserModeIntention::onDisarm);
        * ``failsafe``: PX4's CURRENT_MODE shows the new mode with another intended mode (the
          failsafe state machine chose it, the user did not), or PX4 said "Failsafe activated".
        """
        if old == FlightMode.takeoff and new == FlightMode.hold:
            return "takeoff_complete"
        recently_disarmed = time.monotonic() - self._disarmed_wall < 3.0
        if old in self._AFTER_DISARM_FROM and (not self._s.get("armed", False) or recently_disarmed):
            return "after_disarm"
        cm = self._current_mode
        if cm is not None and cm[1] == new and cm[0] >= t_change - 1.0 and cm[2] not in (new, FlightMode.unknown):
            return "failsafe"
        if time.monotonic() - self._failsafe_text_wall < 3.0:
            return "failsafe"
        return None

    def _user_intended(self, new: FlightMode, t_change: float) -> bool:
        """PX4's CURRENT_MODE says the user (a pilot, a ground station) asked for ``new``."""
        cm = self._current_mode
        return cm is not None and cm[1] == new and cm[2] == new and cm[0] >= t_change - 1.0

    def _resolve_pending_mode(self, final: bool) -> bool:
        """Judge the pending mode change; True when it is judged (and reported)."""
        p = self._pending_mode
        if p is None:
            return True
        old, new, t_change, data = p["old"], p["new"], p["t_wall"], p["data"]
        reason = self._px4_reason(old, new, t_change)
        if reason is None and not final and not self._user_intended(new, t_change):
            return False
        self._pending_mode = None
        if reason is not None:
            level = EventLevel.warning if reason == "failsafe" else EventLevel.info
            cm = self._current_mode
            intended = cm[2].value if cm is not None and cm[1] == new else None
            self._emit(
                "mode_changed_by_vehicle",
                f"flight mode {old.value} → {new.value} by PX4 ({reason.replace('_', ' ')})",
                level,
                reason=reason,
                intended=intended,
                **data,
            )
            return True
        self._expect = None
        level = EventLevel.warning if self._s.get("in_air") or self._s.get("armed") else EventLevel.info
        self._emit(
            "mode_changed_externally",
            f"flight mode {old.value} → {new.value} without our command (safety pilot RC or a ground station)",
            level,
            **data,
        )
        return True

    def _on_current_mode(self, custom_mode: int, intended_custom_mode: int) -> None:
        """PX4's CURRENT_MODE (MAVLink 436): the mode and the user's intended mode."""
        mode = decode_custom_mode(custom_mode)
        intended = decode_custom_mode(intended_custom_mode) if intended_custom_mode else FlightMode.unknown
        now = time.monotonic()
        self._current_mode = (now, mode, intended)
        self._mode_seen.append((now, mode))
        if self._pending_mode is not None:
            self._resolve_pending_mode(final=False)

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
                self._late_acks.append((time.monotonic(), int(f["command"]), int(f["result"])))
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
                self._disarmed_wall = time.monotonic()
            self._emit("armed" if armed else "disarmed", "vehicle armed" if armed else "vehicle disarmed")
            if not armed and self._pending_mode is not None:
                self._resolve_pending_mode(final=False)

    def _on_in_air(self, in_air: bool) -> None:
        old = self._s.get("in_air")
        self._s["in_air"] = bool(in_air)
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

    def _emit_threadsafe(self, kind: str, message: str, **data: Any) -> None:
        loop = self._loop
        if loop is None:
            return
        with contextlib.suppress(RuntimeError):  # the loop is closing
            loop.call_soon_threadsafe(lambda: self._emit(kind, message, EventLevel.info, **data))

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
        if "failsafe" in text.lower() and "warning" not in text.lower():
            self._failsafe_text_wall = time.monotonic()
            if self._pending_mode is not None:
                self._resolve_pending_mode(final=False)
        self._emit("status_text", text, _STATUS_LEVEL.get(st.type.name, EventLevel.info), severity=st.type.name)

    # ------------------------------------------------------------------ commands

    async def _call(self, name: str, start: Callable[[Callable[..., None]], None], timeout_s: float) -> None:
        if self._closed or self._action is None:
            raise VehicleLinkError(f"{name}: the vehicle link is closed", command=name, result="CLOSED")
        from mavsdk.plugins.action import ActionResult

        loop = asyncio.get_running_loop()
        fut: asyncio.Future[Any] = loop.create_future()

        def deliver(result: Any) -> None:
            if not fut.done():
                fut.set_result(result)

        def callback(result: Any, _user_data: Any = None) -> None:  # MAVSDK's callback thread
            with contextlib.suppress(RuntimeError):  # the loop may be gone after a timeout
                loop.call_soon_threadsafe(deliver, result)

        t_sent = time.monotonic()
        try:
            start(callback)
        except Exception as exc:  # e.g. MAVSDK already destroyed
            raise VehicleLinkError(
                f"{name}: MAVSDK could not send it ({exc})", command=name, result="CONNECTION_ERROR"
            ) from exc
        try:
            result = await asyncio.wait_for(fut, timeout_s)
        except TimeoutError:
            raise VehicleTimeout(
                f"{name}: no answer from the vehicle within {timeout_s:g} s", command=name, result="TIMEOUT"
            ) from None
        if result == ActionResult.SUCCESS:
            return
        rname = result.name
        if rname == "TIMEOUT":
            raise VehicleTimeout(
                f"{name}: the vehicle did not acknowledge (MAVSDK: TIMEOUT after its retries)",
                command=name,
                result=rname,
            )
        if rname in ("NO_SYSTEM", "CONNECTION_ERROR"):
            raise VehicleLinkError(f"{name}: no vehicle on the link (MAVSDK: {rname})", command=name, result=rname)
        # PX4 explains a refusal in a STATUSTEXT sent with the ack; give it a moment to arrive.
        # (PX4 main sends STATUSTEXT only on a link where it hears a ground station's heartbeats,
        # streams/STATUSTEXT.hpp: our companion link hears none, so on PX4 the ack is all we get)
        text = await self._status_since(t_sent - 0.05, wait_s=0.3)
        why = f": {text}" if text else ""
        raise VehicleCommandDenied(f"{name} refused by the vehicle ({rname}){why}", command=name, result=rname)

    async def _status_since(self, t: float, wait_s: float) -> str | None:
        deadline = time.monotonic() + wait_s
        while True:
            last = self._last_status
            if last is not None and last[0] >= t:
                return last[1]
            if time.monotonic() >= deadline:
                return None
            await asyncio.sleep(0.02)

    async def _mode_call(
        self,
        name: str,
        chain: tuple[FlightMode, ...],
        start: Callable[[Callable[..., None]], None] | None,
        timeout_s: float,
        *,
        command: int | None = None,
        send: Callable[[], Awaitable[None]] | None = None,
    ) -> None:
        """Send a mode-changing command and return once PX4 shows the mode (see
        :meth:`_confirm_mode`). ``start`` is a MAVSDK action call, or ``send`` our own sender;
        ``command`` the MAV_CMD that PX4 acks twice (DO_SET_MODE: a later ack may still refuse it)."""
        previous = self._expect
        t_sent = time.monotonic()
        self._expect = _Expect(chain, t_sent, name)
        try:
            if send is not None:
                await send()
            else:
                assert start is not None
                await self._call(name, start, timeout_s)
            await self._confirm_mode(name, chain, command, t_sent, time.monotonic(), timeout_s)
        except VehicleError:
            self._expect = previous if previous is not None and previous.command != name else None
            raise

    mode_confirm_s = 3.0
    """Wall seconds a mode command waits, after PX4's ack, for PX4 to show the mode (heartbeats
    come at 1 Hz; CURRENT_MODE, asked for at 5 Hz, usually first)."""

    async def _confirm_mode(
        self,
        name: str,
        chain: tuple[FlightMode, ...],
        command: int | None,
        t_sent: float,
        t_acked: float,
        timeout_s: float,
    ) -> None:
        """PX4 main acks DO_SET_MODE twice: mavlink_receiver ACCEPTED at once, then commander,
        which may refuse (TEMPORARILY_REJECTED; to a ground station it also says "Switching to
        X is currently not available"). So a mode command is done only when PX4 shows the mode
        (a heartbeat or CURRENT_MODE after the command); a later refusal raises
        :class:`VehicleCommandDenied` with PX4's answer and its text."""
        accept = set(chain[:1])
        if chain and chain[0] == FlightMode.takeoff:
            accept.add(FlightMode.hold)  # a short climb can be over before the next heartbeat
        deadline = time.monotonic() + min(timeout_s, self.mode_confirm_s)
        while True:
            for t, cmd, result in list(self._late_acks):
                if t >= t_acked - 0.005 and cmd == command and result != 0:
                    rname = MAV_RESULT_NAMES.get(result, f"MAV_RESULT {result}")
                    text = await self._status_since(t_sent - 0.05, wait_s=0.3)
                    raise VehicleCommandDenied(
                        f"{name} refused by the vehicle after its first ack ({rname})" + (f": {text}" if text else ""),
                        command=name,
                        result=rname,
                    )
            seen = [m for t, m in list(self._mode_seen) if t >= t_sent]
            if any(m in accept for m in seen) and (
                chain[:1] != (FlightMode.takeoff,) or FlightMode.takeoff in seen or self._s.get("in_air")
            ):
                return
            if time.monotonic() >= deadline:
                mode = self._s.get("flight_mode")
                text = await self._status_since(t_sent - 0.05, wait_s=0.0)
                raise VehicleCommandDenied(
                    f"{name}: PX4 acknowledged it but stays in {getattr(mode, 'value', mode)}"
                    + (f": {text}" if text else ""),
                    command=name,
                    result="NOT_APPLIED",
                )
            await asyncio.sleep(0.02)

    async def set_takeoff_altitude(self, alt_m: float, timeout_s: float = 10.0) -> None:
        """Set PX4's MIS_TAKEOFF_ALT (m above home) — the altitude ``takeoff`` climbs to."""
        if not (math.isfinite(alt_m) and alt_m > 0):
            raise ValueError(f"takeoff altitude must be a positive number of metres, got {alt_m!r}")
        await self._call(
            "set_takeoff_altitude", lambda cb: self._action.set_takeoff_altitude_async(float(alt_m), cb), timeout_s
        )
        self._takeoff_alt_m = float(alt_m)

    async def arm(self, timeout_s: float = 10.0) -> None:
        """Arm. Once PX4 accepted, our origin is latched where the vehicle stands (its armed
        state, which comes with PX4's heartbeat, can arrive after our takeoff has begun)."""
        was_armed = self._s.get("armed")
        await self._call("arm", self._action.arm_async, timeout_s)
        if not was_armed and not self._latched_this_arming:
            self._latch_home()
            self._latched_this_arming = True

    async def disarm(self, timeout_s: float = 10.0) -> None:
        """Disarm; PX4 refuses in the air (:class:`VehicleCommandDenied`)."""
        await self._call("disarm", self._action.disarm_async, timeout_s)

    async def takeoff(self, alt_m: float | None = None, timeout_s: float = 10.0) -> None:
        """Take off to ``alt_m`` above home (sets MIS_TAKEOFF_ALT first unless it is the value
        last set), then PX4 holds there. Returns when PX4 accepted; wait for the altitude with
        :meth:`wait_for` if needed."""
        if alt_m is not None and self._takeoff_alt_m != float(alt_m):
            await self.set_takeoff_altitude(alt_m, timeout_s)
        await self._mode_call("takeoff", CHAIN_TAKEOFF, self._action.takeoff_async, timeout_s)

    async def hold(self, timeout_s: float = 10.0) -> None:
        """PX4 Hold: brake and hold the current position."""
        await self._mode_call("hold", CHAIN_HOLD, self._action.hold_async, timeout_s, command=MAV_CMD_DO_SET_MODE)

    async def land(self, timeout_s: float = 10.0) -> None:
        await self._mode_call("land", CHAIN_LAND, self._action.land_async, timeout_s)

    async def return_to_launch(self, timeout_s: float = 10.0) -> None:
        await self._mode_call(
            "return_to_launch",
            CHAIN_RTL,
            self._action.return_to_launch_async,
            timeout_s,
            command=MAV_CMD_DO_SET_MODE,
        )

    def ned_to_global(self, north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
        """Local NED relative to home → (latitude_deg, longitude_deg, altitude_amsl_m)."""
        if self._home is None:
            raise NotReady("home position not known yet", ["home position"])
        return ned_to_global(*self._home, north_m, east_m, down_m)

    async def goto_ned(
        self, north_m: float, east_m: float, down_m: float, yaw_rad: float | None = None, timeout_s: float = 10.0
    ) -> None:
        """Fly to a local NED position relative to our origin (:attr:`home`; ``down_m``
        negative above it) and hold there, facing ``yaw_rad`` (None: keep the current yaw).
        PX4's DO_REPOSITION as a COMMAND_INT in MAV_FRAME_GLOBAL_INT (the only frame PX4 main
        accepts for a COMMAND_INT; MAVSDK's goto_location sends frame 0 and is refused), with
        the mode-change flag PX4 requires, at latitude/longitude/AMSL altitude computed from
        the origin — so a target does not move when PX4 corrects its home. Returns when PX4
        accepted and holds, not on arrival."""
        for name, x in (("north_m", north_m), ("east_m", east_m), ("down_m", down_m)):
            if not math.isfinite(x):
                raise ValueError(f"goto_ned: {name} must be finite, got {x!r}")
        lat, lon, alt = self.ned_to_global(north_m, east_m, down_m)
        if yaw_rad is None:
            yaw_rad = self._s.get("yaw_rad", 0.0)
        yaw = float(yaw_rad if yaw_rad is not None else 0.0)
        fields = {
            "frame": MAV_FRAME_GLOBAL_INT,
            "current": 0,
            "autocontinue": 0,
            "param1": -1.0,  # default speed
            "param2": float(MAV_DO_REPOSITION_FLAGS_CHANGE_MODE),
            "param3": 0.0,
            "param4": yaw,  # rad
            "x": round(lat * 1e7),
            "y": round(lon * 1e7),
            "z": float(alt),  # AMSL
        }
        await self._mode_call(
            "goto_ned",
            CHAIN_HOLD,
            None,
            timeout_s,
            send=lambda: self._direct_command("goto_ned", "COMMAND_INT", MAV_CMD_DO_REPOSITION, fields, timeout_s),
        )

    async def command_long(self, name: str, command: int, params: Sequence[float], timeout_s: float = 10.0) -> None:
        """Send a MAVLink COMMAND_LONG that MAVSDK has no plugin call for (MAVSDK retries it and
        waits for the final COMMAND_ACK); a refusal raises :class:`VehicleCommandDenied` with
        PX4's MAV_RESULT name."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        fields: dict[str, Any] = {"confirmation": 0}
        fields.update({f"param{i + 1}": p[i] for i in range(7)})
        await self._direct_command(name, "COMMAND_LONG", command, fields, timeout_s)

    async def _direct_command(
        self, name: str, message: str, command: int, fields: dict[str, Any], timeout_s: float
    ) -> None:
        """COMMAND_LONG / COMMAND_INT through MAVSDK's MavlinkDirect (retries, final ack)."""
        if self._closed or self._direct is None:
            raise VehicleLinkError(f"{name}: the vehicle link is closed", command=name, result="CLOSED")
        from mavsdk.plugins.mavlink_direct import MavlinkDirectResult, MavlinkMessage

        body: dict[str, Any] = {"target_system": self.system_id, "target_component": 1, "command": int(command)}
        body.update(fields)
        for k, v in body.items():
            if isinstance(v, float) and not math.isfinite(v):
                raise ValueError(f"{name}: {k} must be finite, got {v!r}")
        msg = MavlinkMessage(message, 0, 0, self.system_id, 1, json.dumps(body))
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[Any] = loop.create_future()

        def deliver(value: Any) -> None:
            if not fut.done():
                fut.set_result(value)

        def callback(result: Any, ack: Any, _user_data: Any = None) -> None:  # MAVSDK's thread
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(deliver, (result, ack.fields_json))

        t_sent = time.monotonic()
        try:
            self._direct.send_command_async(msg, callback)
        except Exception as exc:
            raise VehicleLinkError(
                f"{name}: MAVSDK could not send it ({exc})", command=name, result="CONNECTION_ERROR"
            ) from exc
        try:
            result, ack_json = await asyncio.wait_for(fut, timeout_s)
        except TimeoutError:
            raise VehicleTimeout(
                f"{name}: no answer from the vehicle within {timeout_s:g} s", command=name, result="TIMEOUT"
            ) from None
        if result == MavlinkDirectResult.TIMEOUT:
            raise VehicleTimeout(
                f"{name}: the vehicle did not acknowledge (MAVSDK: TIMEOUT after its retries)",
                command=name,
                result="TIMEOUT",
            )
        if result != MavlinkDirectResult.SUCCESS:
            raise VehicleLinkError(
                f"{name}: MAVSDK could not send it ({result.name})", command=name, result=result.name
            )
        try:
            mav_result = int(json.loads(ack_json).get("result", -1))
        except (ValueError, TypeError, AttributeError):
            mav_result = -1
        if mav_result == 0:
            return
        rname = MAV_RESULT_NAMES.get(mav_result, f"MAV_RESULT {mav_result}")
        text = await self._status_since(t_sent - 0.05, wait_s=0.3)
        raise VehicleCommandDenied(
            f"{name} refused by the vehicle ({rname})" + (f": {text}" if text else ""), command=name, result=rname
        )

    async def motor_test(
        self, throttle: float, duration_s: float, motor_count: int = 4, timeout_s: float = 10.0
    ) -> None:
        """Bench only: spin every motor at ``throttle`` (0..1; 0 stops) for ``duration_s``
        seconds of the vehicle clock, with PX4's MAV_CMD_ACTUATOR_TEST (310; PX4 removed
        DO_MOTOR_TEST in 2022 and answers it UNSUPPORTED). PX4 accepts it only disarmed, with
        COM_MOT_TEST_EN = 1 and the safety switch off (else DENIED), and ends each test after
        at most 3 s (Commander::handleCommandActuatorTest), so for a longer ``duration_s`` the
        command is sent again every second in the background until the duration is over
        (a refusal or a lost link ends that: PX4 stops the motors by itself within 3 s).
        Returns when PX4 accepted the first command for every motor. A new call (or
        :meth:`close`) replaces the running one; throttle 0 ends the test at once."""
        if not (math.isfinite(throttle) and 0.0 <= throttle <= 1.0):
            raise ValueError(f"motor_test: throttle must be 0..1, got {throttle!r}")
        if not (math.isfinite(duration_s) and duration_s > 0):
            raise ValueError(f"motor_test: duration_s must be positive, got {duration_s!r}")
        if self._motor_task is not None:
            self._motor_task.cancel()
            self._motor_task = None
        if throttle == 0.0:
            await self._actuator_test_all(0.0, 0.0, motor_count, timeout_s)  # timeout 0: release control
            return
        t_end = self.clock.now() + duration_s
        await self._actuator_test_all(throttle, min(duration_s, ACTUATOR_TEST_MAX_S), motor_count, timeout_s)
        if duration_s > ACTUATOR_TEST_MAX_S:
            self._motor_task = asyncio.create_task(
                self._keep_motors(throttle, t_end, motor_count, timeout_s), name="vehicle-motor-test"
            )

    async def _actuator_test_all(self, value: float, test_s: float, motor_count: int, timeout_s: float) -> None:
        for motor in range(1, motor_count + 1):
            # param1 value, param2 timeout (s), param5 ACTUATOR_OUTPUT_FUNCTION_MOTORn (= n)
            await self.command_long("motor_test", MAV_CMD_ACTUATOR_TEST, (value, test_s, 0, 0, motor, 0, 0), timeout_s)

    async def _keep_motors(self, throttle: float, t_end: float, motor_count: int, timeout_s: float) -> None:
        scale = float(getattr(self.clock, "scale", 1.0)) or 1.0
        try:
            while True:
                await asyncio.sleep(ACTUATOR_TEST_REPEAT_S / scale)
                left = t_end - self.clock.now()
                if left <= 0.05:
                    return
                await self._actuator_test_all(throttle, min(left, ACTUATOR_TEST_MAX_S), motor_count, timeout_s)
        except VehicleError as exc:
            self._emit("motor_test_stopped", f"motor test not renewed: {exc}", EventLevel.warning)


MAV_CMD_DO_SET_MODE = 176
MAV_CMD_DO_REPOSITION = 192
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_ACTUATOR_TEST = 310
MAV_FRAME_GLOBAL_INT = 5
MAV_DO_REPOSITION_FLAGS_CHANGE_MODE = 1
MAVLINK_MSG_ID_CURRENT_MODE = 436
ACTUATOR_TEST_MAX_S = 3.0
"""PX4 ends an actuator test after at most 3 s (Commander::handleCommandActuatorTest)."""
ACTUATOR_TEST_REPEAT_S = 1.0
MAV_RESULT_NAMES = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
    7: "COMMAND_LONG_ONLY",
    8: "COMMAND_INT_ONLY",
    9: "UNSUPPORTED_MAV_FRAME",
}


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None
