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
  the judge's ``classify_s`` (0.6 s, usually much less: CURRENT_MODE is asked for at 5 Hz, and one
  showing the user's intention settles it at once) is the safety pilot's RC or a ground station:
  ``mode_changed_externally``, which clears the chain.
* **Mode commands complete when PX4 shows the mode.** PX4 main acks DO_SET_MODE twice
  (mavlink_receiver ACCEPTED at once, then commander, which may refuse with
  TEMPORARILY_REJECTED and, to a ground station only, "Switching to X is currently not
  available"): hold, land, RTL, takeoff and goto return only once a heartbeat or CURRENT_MODE
  after the command shows the mode (within ``Commands.mode_confirm_s``); a late refusal or a mode that
  never shows raises :class:`VehicleCommandDenied` with PX4's answer and its text if any.
* **Companion computer.** MAVSDK is configured as an onboard computer (system 1, component 195),
  so PX4 counts QGC's heartbeats, not ours, for its data-link-loss failsafe (docs/sitl.md).
* **Timeouts.** Each call waits at most ``timeout_s`` (wall clock) for PX4's acknowledgement
  via MAVSDK's callback API, so no executor thread is held; MAVSDK itself gives up after its
  retries (~2 s without an ack) with TIMEOUT. Both become :class:`VehicleTimeout`.
* **Telemetry.** MAVSDK's streams keep the state current, in MAVSDK's callback thread (all but
  the link state and STATUSTEXT, which an asyncio task each handles): a message goes to the loop
  only when it says something new there (a change of the flight mode, armed, in air, landed
  state, health; CURRENT_MODE's change, or any while a mode change is judged: docs/vehicle.md,
  "What wakes the event loop"). MAVSDK reports
  the flight mode on every HEARTBEAT, so ``heartbeat_age_s`` is the wall-clock time since the
  last flight-mode report (taken in MAVSDK's thread, as it comes). Positions and velocities not refreshed for ``stale_after_s``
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

``system_id_mismatch`` (we are not the vehicle's MAVLink system).

Where things live (docs/architecture.md, "Vehicle link", has the picture): :class:`Vehicle`
(here) assembles four parts that each own their state and talk through a few methods, and
exposes them as MAVSDK's ``System`` exposes its plugins — :attr:`Vehicle.connection`
(:mod:`~tiltx_mission.vehicle.connection`: MAVSDK, its plugins, the streams, the system id;
with the events, :class:`~tiltx_mission.vehicle.connection.VehicleEvents`),
:attr:`Vehicle.telemetry` (:mod:`~tiltx_mission.vehicle.telemetry`: the state store, the
origin, freshness), :attr:`Vehicle.mode_judge` (:mod:`~tiltx_mission.vehicle.mode_judge`:
whose mode change, pure) and :attr:`Vehicle.commands` (:mod:`~tiltx_mission.vehicle.commands`:
the commands over the other three). The stream table (:meth:`Vehicle._subscribe`) says which
part hears which MAVSDK stream, in which order; the supervisor uses the :class:`Vehicle`'s own
methods (its gate logs and latches each command by name), not the parts.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from collections.abc import Callable, Iterable, Sequence
from typing import TYPE_CHECKING, Any

from tiltx_mission.clock import Clock, ScaledClock
from tiltx_mission.errors import UserError
from tiltx_mission.messages import Event, EventLevel, FlightMode, VehicleState
from tiltx_mission.vehicle.commands import MAV_CMD_SET_MESSAGE_INTERVAL, MAVLINK_MSG_ID_CURRENT_MODE, Commands
from tiltx_mission.vehicle.connection import Connection, Listener, VehicleEvents
from tiltx_mission.vehicle.errors import NotReady, VehicleError
from tiltx_mission.vehicle.estimator import Estimator, Finding, judge_estimate, judge_params
from tiltx_mission.vehicle.mode_judge import Judgement, ModeJudge
from tiltx_mission.vehicle.px4_modes import decode_custom_mode
from tiltx_mission.vehicle.telemetry import (
    CURRENT_MODE_HZ,
    FLIGHT_STREAMS,
    TELEMETRY_RATES_HZ,
    THREAD_STREAMS,
    WAKING_STREAMS,
    Telemetry,
    changes,
    flight_mode_of,
    health_key,
)

if TYPE_CHECKING:
    from tiltx_mission.mocap.bridge import BridgeStatus
    from tiltx_mission.mocap.config import MocapConfig
    from tiltx_mission.mocap.natnet_client import NatNetClient
    from tiltx_mission.vehicle.vision import ExternalVision

    VisionSource = tuple[NatNetClient, MocapConfig]


class PositioningMismatch(NotReady):
    """PX4 does not fuse what the mission's positioning needs; ``findings`` say why (each with
    the parameter, its value and the value wanted when a parameter is the cause)."""

    def __init__(self, findings: Sequence[Finding]) -> None:
        super().__init__("; ".join(f.message for f in findings), [f.message for f in findings])
        self.findings = list(findings)


URL_SCHEMES = ("udpin://", "udpout://", "tcpin://", "tcpout://", "serial://")


def check_system_id(system_id: int, what: str = "MAVLink system id") -> int:
    """Raise :class:`UserError` unless ``system_id`` is a vehicle's MAVLink system id (1..254)."""
    if not 1 <= system_id <= 254:
        raise UserError(f"{what} {system_id}: must be 1..254 (the vehicle's MAV_SYS_ID)")
    return system_id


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


class Vehicle:
    """A connected vehicle. Create with ``await Vehicle.connect(url)``; close with
    ``await v.close()`` (or ``async with``). Its parts: :attr:`connection`, :attr:`telemetry`,
    :attr:`mode_judge`, :attr:`commands` (see the module docstring)."""

    def __init__(
        self,
        connection: Connection,
        *,
        clock: Clock,
        mode_window_s: float = 5.0,
        event_queue_size: int = 1000,
        stale_after_s: float = 1.5,
        vision: VisionSource | None = None,
        pilot_modes: Iterable[FlightMode] = (),
    ) -> None:
        """The parts over an open ``connection``; :meth:`connect` makes one and starts it.
        ``vision``: (the NatNet client, the mocap config naming the vehicle's rigid body) for the
        external-vision part (:mod:`.vision`), None for none. ``pilot_modes``: piloted flight's
        modes, for the mode judgement (a pilot's switch into one is expected)."""
        self.clock = clock
        self._connection = connection
        self._events = VehicleEvents(clock, event_queue_size, connection.loop)
        self._telemetry = Telemetry(clock, self._events, stale_after_s=stale_after_s)
        self._judge = ModeJudge(mode_window_s=mode_window_s, pilot_modes=pilot_modes)
        self._commands = Commands(connection, self._telemetry, self._telemetry.origin, self._judge, self._events, clock)
        self._estimator = Estimator(connection)
        self._vision: ExternalVision | None = None
        if vision is not None:
            from tiltx_mission.vehicle.vision import ExternalVision

            self._vision = ExternalVision(connection, vision[0], vision[1], self._events)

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
        system_id: int = 1,
        vision: VisionSource | None = None,
        pilot_modes: Iterable[FlightMode] = (),
    ) -> Vehicle:
        """Listen/connect on ``url`` (MAVSDK syntax: ``udpin://0.0.0.0:14540``,
        ``udpout://host:port``, ``tcpout://host:port``, ``serial:///dev/ttyAMA0:921600``) and
        wait for the first autopilot. ``system_id``: ours, the vehicle's own MAVLink system id
        (its ``MAV_SYS_ID``; PX4 SITL instance N is N+1): PX4 counts an onboard controller's
        heartbeats only from its own system; a mismatch is reported as a ``system_id_mismatch``
        warning. ``vision``: (NatNet client, mocap config) to feed PX4 the vehicle's rigid body as
        external vision (:mod:`.vision`; the client is its owner's to start and stop).
        ``pilot_modes``: piloted flight's modes (:class:`ModeJudge`). Raises
        :class:`UserError` for a malformed URL or system id,
        :class:`VehicleLinkError` if the link cannot be opened, :class:`VehicleTimeout` if no
        autopilot is heard within ``timeout_s``."""
        url = check_url(url)
        check_system_id(system_id)
        conn = await Connection.open(url, timeout_s, system_id=system_id)
        try:
            self = cls(
                conn,
                clock=clock or ScaledClock(1.0),
                mode_window_s=mode_window_s,
                event_queue_size=event_queue_size,
                stale_after_s=stale_after_s,
                vision=vision,
                pilot_modes=pilot_modes,
            )
            await self._start()
        except BaseException:
            await conn.close()
            raise
        emit, vehicle = self._events.emit, conn.system_id
        emit("connected", f"vehicle (system {vehicle}) connected on {url}")
        if vehicle != system_id:
            emit(
                "system_id_mismatch",
                f"the vehicle is MAVLink system {vehicle} but we are system {system_id}: PX4 does not "
                f"count us as its onboard controller (it reports no 'mission computer lost'); "
                f"use --system-id {vehicle}",
                EventLevel.warning,
                vehicle=vehicle,
                ours=system_id,
            )
        return self

    async def _start(self) -> None:
        conn = self._connection
        conn.subscribe_message("CURRENT_MODE", self._on_current_mode_message)
        conn.subscribe_message("COMMAND_ACK", self._on_ack_message)
        self._telemetry.set_connected()
        # The telemetry rates (SET_MESSAGE_INTERVAL through MAVSDK; best effort: a vehicle that
        # refuses keeps its own), and CURRENT_MODE (PX4 streams it at 0.5 Hz): the mode and the
        # user's intended mode, to tell PX4's failsafe modes from a pilot's switch soon after
        # the heartbeat shows the change
        await conn.set_rates(TELEMETRY_RATES_HZ)
        with contextlib.suppress(VehicleError, ValueError):
            await self._commands.command_long(
                "set_message_interval",
                MAV_CMD_SET_MESSAGE_INTERVAL,
                (MAVLINK_MSG_ID_CURRENT_MODE, 1e6 / CURRENT_MODE_HZ),
                timeout_s=2.0,
            )
        self._subscribe()

    def _subscribe(self) -> None:
        """The stream table: which part hears each MAVSDK stream, in order — in MAVSDK's thread,
        and for a stream whose news the loop must hear, in the loop (the items a thread handler
        finds new: a change). The telemetry stores a value before the mode judge hears of it (a
        listener of the judge's event sees the new state), except STATUSTEXT, whose "Failsafe"
        is judged before the text's own event."""
        t = self._telemetry
        Row = tuple[str, tuple[Callable[[Any], Any], ...], tuple[Callable[[Any], None], ...]]
        streams: list[Row] = [
            ("connection", (t.on_connected,), ()),
            # every heartbeat: its time, and the mode as seen; a new mode to the judge
            ("flight_mode", (t.on_heartbeat, self._note_flight_mode), (self._judge_flight_mode,)),
            ("armed", (changes(bool),), (t.on_armed, self._judge_armed)),
            # (the in-air flag counts only while no landed state is known: a change of that too)
            ("in_air", (changes(lambda a: (bool(a), t.landed_state_known)),), (t.on_in_air, self._judge_in_air)),
            ("landed_state", (t.on_landed_state,), (t.on_landed_change,)),
            ("position", (t.on_position,), ()),
            ("position_velocity_ned", (t.on_position_velocity_ned,), ()),
            ("attitude_quaternion", (t.on_attitude_quaternion,), ()),
            ("home", (t.on_home,), ()),
            ("battery", (t.on_battery,), ()),
            ("gps_info", (t.on_gps_info,), ()),
            ("health", (changes(health_key),), (t.on_health,)),
            ("status_text", (self._judge_status_text, t.on_status_text), ()),
        ]
        for name, handlers, on_loop in streams:
            wakes = (t.updates, t.flight_updates) if name in FLIGHT_STREAMS else (t.updates,)
            self._connection.subscribe(
                name,
                *handlers,
                in_thread=name in THREAD_STREAMS,
                wakes=wakes if name in WAKING_STREAMS else (),
                on_loop=on_loop,
            )

    async def close(self) -> None:
        """Stop the telemetry tasks and release MAVSDK (idempotent)."""
        if self._connection.closed:
            return
        if self._vision is not None:
            self._vision.stop()
        self._commands.stop()
        await self._connection.close()

    async def __aenter__(self) -> Vehicle:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    # ------------------------------------------------------------------ the parts

    @property
    def connection(self) -> Connection:
        """MAVSDK: its plugins, the streams, the vehicle's system id."""
        return self._connection

    @property
    def telemetry(self) -> Telemetry:
        """The state store, the origin (``telemetry.origin``), freshness."""
        return self._telemetry

    @property
    def mode_judge(self) -> ModeJudge:
        """Whose mode change (pure)."""
        return self._judge

    @property
    def commands(self) -> Commands:
        """The commands (the supervisor sends them through the Vehicle's own methods)."""
        return self._commands

    @property
    def estimator(self) -> Estimator:
        """PX4's estimator: EKF2's parameters, ESTIMATOR_STATUS."""
        return self._estimator

    @property
    def vision(self) -> ExternalVision | None:
        """The external-vision part (the mocap bridge to PX4), None without a mocap source."""
        return self._vision

    # ------------------------------------------------------------------ the mode judgement

    def _note_flight_mode(self, mode: Any) -> bool:  # MAVSDK's thread
        return self._judge.note_flight_mode(flight_mode_of(mode), time.monotonic())

    def _judge_flight_mode(self, mode: Any) -> None:
        self._report(self._judge.on_flight_mode(self._telemetry.on_flight_mode(mode), time.monotonic()))

    def _judge_armed(self, armed: bool) -> None:
        self._report(self._judge.on_armed(bool(armed), time.monotonic()))

    def _judge_in_air(self, in_air: bool) -> None:
        self._judge.on_in_air(bool(in_air))

    def _judge_status_text(self, st: Any) -> None:
        self._report(self._judge.on_status_text(st.text, time.monotonic()))

    def _on_current_mode_message(self, msg: Any) -> None:  # MAVSDK's thread
        """PX4's CURRENT_MODE (MAVLink 436): the mode and the user's intended mode, judged in the
        loop when the judge must hear it (:meth:`ModeJudge.note_current_mode`: a change, or
        while a change is being judged); a repeat is kept in MAVSDK's thread."""
        try:
            f = json.loads(msg.fields_json)
            custom, intended = int(f.get("custom_mode", 0)), int(f.get("intended_custom_mode", 0))
        except (ValueError, TypeError, AttributeError):
            return
        mode = decode_custom_mode(custom)
        intended_mode = decode_custom_mode(intended) if intended else FlightMode.unknown
        if self._judge.note_current_mode(mode, intended_mode, time.monotonic()):
            with contextlib.suppress(RuntimeError):  # the loop is closing
                self._connection.loop.call_soon_threadsafe(self._judge_current_mode, mode, intended_mode)

    def _judge_current_mode(self, mode: FlightMode, intended: FlightMode) -> None:
        self._report(self._judge.on_current_mode(mode, intended, time.monotonic()))

    def _on_ack_message(self, msg: Any) -> None:  # MAVSDK's thread
        try:
            f = json.loads(msg.fields_json)
            self._judge.on_command_ack(int(f["command"]), int(f["result"]), time.monotonic())
        except (ValueError, TypeError, KeyError, AttributeError):
            return

    def _report(self, j: Judgement) -> None:
        """The judge's verdicts as events; a change it cannot explain yet back to it
        ``classify_s`` later (a timer on the loop)."""
        for v in j.verdicts:
            self._events.emit(v.kind, v.message, v.level, **v.data)
        waiting = j.waiting
        if waiting is not None:
            asyncio.get_running_loop().call_later(
                self._judge.classify_s, lambda: self._report(self._judge.expire(waiting, time.monotonic()))
            )

    # ------------------------------------------------------------------ link, events

    @property
    def url(self) -> str:
        return self._connection.url

    @property
    def system_id(self) -> int:
        """The vehicle's MAVLink system id."""
        return self._connection.system_id

    @property
    def mode_window_s(self) -> float:
        """Wall seconds after a mode command within which a mode of its chain is ours."""
        return self._judge.mode_window_s

    @property
    def stale_after_s(self) -> float:
        """Positions and velocities older than this (wall seconds) read as None."""
        return self._telemetry.stale_after_s

    @property
    def events(self) -> asyncio.Queue[Event]:
        """The link's events (``Event.source == "vehicle"``; the oldest dropped when full)."""
        return self._events.queue

    def add_listener(self, callback: Listener) -> Callable[[], None]:
        """Call ``callback(event)`` for every event (in the loop's thread). Returns a function
        that removes it."""
        return self._events.add_listener(callback)

    # ------------------------------------------------------------------ telemetry

    @property
    def state(self) -> VehicleState:
        """The telemetry now (:attr:`Telemetry.state <tiltx_mission.vehicle.telemetry.Telemetry.state>`:
        positions older than ``stale_after_s`` are None)."""
        return self._telemetry.state

    @property
    def home(self) -> tuple[float, float, float] | None:
        """The origin of our positions and goto targets as (latitude_deg, longitude_deg,
        altitude_amsl_m): PX4's home as it was when the vehicle armed (before the first arming,
        PX4's current home), once PX4 has sent one. PX4's later corrections of its home (its
        altitude after takeoff) are ``home_changed`` events and do not move it."""
        return self._telemetry.origin.home

    @property
    def px4_home(self) -> tuple[float, float, float] | None:
        """PX4's home position as PX4 reports it now (it moves after takeoff)."""
        return self._telemetry.origin.px4_home

    def ned_to_global(self, north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
        """Local NED relative to our origin → (latitude_deg, longitude_deg, altitude_amsl_m)."""
        return self._telemetry.origin.ned_to_global(north_m, east_m, down_m)

    async def wait_update(self, timeout_s: float) -> bool:
        """:meth:`Telemetry.wait_update <tiltx_mission.vehicle.telemetry.Telemetry.wait_update>`."""
        return await self._telemetry.wait_update(timeout_s)

    async def wait_flight_update(self, timeout_s: float) -> bool:
        """:meth:`Telemetry.wait_flight_update <tiltx_mission.vehicle.telemetry.Telemetry.wait_flight_update>`."""
        return await self._telemetry.wait_flight_update(timeout_s)

    async def wait_for(
        self, predicate: Callable[[VehicleState], bool], timeout_s: float, what: str, poll_s: float = 0.05
    ) -> VehicleState:
        """:meth:`Telemetry.wait_for <tiltx_mission.vehicle.telemetry.Telemetry.wait_for>`."""
        return await self._telemetry.wait_for(predicate, timeout_s, what, poll_s)

    def vision_status(self) -> BridgeStatus | None:
        """The mocap bridge now (tracking, rate, latency; a copy), None without one."""
        return None if self._vision is None else self._vision.status()

    async def check_positioning(
        self,
        positioning: str,
        timeout_s: float = 8.0,
        *,
        global_origin: tuple[float, float, float] | None = None,
    ) -> list[Finding]:
        """Check that PX4 fuses what the mission's ``positioning`` needs (:mod:`.estimator`):
        EKF2's parameters at once, then, within ``timeout_s``, the estimate (ESTIMATOR_STATUS,
        the GPS fix, the mocap bridge's tracking). A mocap mission on a PX4 with no global
        position or home is given ``global_origin`` (SET_GPS_GLOBAL_ORIGIN, through the vision part)
        once the bridge tracks, until PX4 has both. Raises :class:`PositioningMismatch` naming each refusal (a parameter:
        its name, value and the value wanted); returns the warnings."""
        vision = self._vision
        st = None if vision is None else vision.status()
        latency = None if st is None else st.latency_ms_p50
        params = await self._estimator.read_params()
        found = judge_params(positioning, params, latency_ms=latency)
        refused = [f for f in found if f.refuse]
        if refused:
            raise PositioningMismatch(refused)
        deadline = time.monotonic() + timeout_s
        next_origin = 0.0
        while True:
            state = self._telemetry.state
            vstate = None
            if vision is not None:
                vs = vision.status()
                vstate = (vs.state, vs.reason)
            now = time.monotonic()
            if (
                positioning == "mocap-vision"
                and global_origin is not None
                and vision is not None
                and vstate is not None
                and vstate[0] == "tracking"
                and not (state.latitude_deg is not None and state.home_set)
                and not state.armed
                and now >= next_origin
            ):
                vision.send_global_origin(global_origin)
                next_origin = now + 1.0
            problems = judge_estimate(positioning, self._estimator.flags(), gps_fix=state.gps_fix_type, vision=vstate)
            if next_origin and not (state.latitude_deg is not None and state.home_set):
                problems.append(Finding("PX4 has no global position and home yet after its origin was sent"))
            if not problems:
                return [f for f in found if not f.refuse]
            if now >= deadline:
                raise PositioningMismatch(problems)
            await asyncio.sleep(0.1)

    async def wait_ready(
        self, min_battery: float = 0.3, timeout_s: float = 30.0, *, global_from_estimate: bool = False
    ) -> VehicleState:
        """:meth:`Telemetry.wait_ready <tiltx_mission.vehicle.telemetry.Telemetry.wait_ready>`."""
        return await self._telemetry.wait_ready(min_battery, timeout_s, global_from_estimate=global_from_estimate)

    # ------------------------------------------------------------------ commands (Commands')

    async def set_takeoff_altitude(self, alt_m: float, timeout_s: float = 10.0) -> None:
        """:meth:`Commands.set_takeoff_altitude <tiltx_mission.vehicle.commands.Commands.set_takeoff_altitude>`."""
        await self._commands.set_takeoff_altitude(alt_m, timeout_s)

    async def arm(self, timeout_s: float = 10.0) -> None:
        """:meth:`Commands.arm <tiltx_mission.vehicle.commands.Commands.arm>`."""
        await self._commands.arm(timeout_s)

    async def disarm(self, timeout_s: float = 10.0) -> None:
        """:meth:`Commands.disarm <tiltx_mission.vehicle.commands.Commands.disarm>`."""
        await self._commands.disarm(timeout_s)

    async def takeoff(self, alt_m: float | None = None, timeout_s: float = 10.0) -> None:
        """:meth:`Commands.takeoff <tiltx_mission.vehicle.commands.Commands.takeoff>`."""
        await self._commands.takeoff(alt_m, timeout_s)

    async def hold(self, timeout_s: float = 10.0) -> None:
        """:meth:`Commands.hold <tiltx_mission.vehicle.commands.Commands.hold>`."""
        await self._commands.hold(timeout_s)

    async def land(self, timeout_s: float = 10.0) -> None:
        """:meth:`Commands.land <tiltx_mission.vehicle.commands.Commands.land>`."""
        await self._commands.land(timeout_s)

    async def return_to_launch(self, timeout_s: float = 10.0) -> None:
        """:meth:`Commands.return_to_launch <tiltx_mission.vehicle.commands.Commands.return_to_launch>`."""
        await self._commands.return_to_launch(timeout_s)

    async def goto_ned(
        self, north_m: float, east_m: float, down_m: float, yaw_rad: float | None = None, timeout_s: float = 10.0
    ) -> None:
        """:meth:`Commands.goto_ned <tiltx_mission.vehicle.commands.Commands.goto_ned>`."""
        await self._commands.goto_ned(north_m, east_m, down_m, yaw_rad, timeout_s)

    async def command_long(self, name: str, command: int, params: Sequence[float], timeout_s: float = 10.0) -> None:
        """:meth:`Commands.command_long <tiltx_mission.vehicle.commands.Commands.command_long>`."""
        await self._commands.command_long(name, command, params, timeout_s)

    async def motor_test(
        self, throttle: float, duration_s: float, motor_count: int = 4, timeout_s: float = 10.0
    ) -> None:
        """:meth:`Commands.motor_test <tiltx_mission.vehicle.commands.Commands.motor_test>`."""
        await self._commands.motor_test(throttle, duration_s, motor_count, timeout_s)
