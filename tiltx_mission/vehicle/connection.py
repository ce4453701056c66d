"""The vehicle link's plumbing: the MAVSDK connection and the link's events.

:class:`Connection` owns everything MAVSDK: the in-process core (``Mavsdk``), the system found
on the URL, the plugins (:attr:`~Connection.telemetry`, :attr:`~Connection.action`,
:attr:`~Connection.direct`: MAVSDK's own objects, as ``mavsdk.System`` exposes its plugins),
the vehicle's system id, the stream tasks and subscriptions. It knows nothing of what the
messages mean: :meth:`~Connection.subscribe` hands each item of a MAVSDK stream to the handlers
it is given, in order (in MAVSDK's callback thread, or in the event loop by an asyncio task per
stream), :meth:`~Connection.subscribe_message` a MAVLink message through MavlinkDirect;
:meth:`~Connection.call` runs a MAVSDK action and :meth:`~Connection.send_command` a
COMMAND_LONG / COMMAND_INT, each with a wall-clock timeout, returning MAVSDK's / PX4's answer
for the caller to judge. :meth:`~Connection.close` stops it all.

:class:`VehicleEvents` owns the link's event queue and listeners: :meth:`~VehicleEvents.emit`
makes an :class:`~tiltx_mission.messages.Event` (``source == "vehicle"``), logs it, queues it
(the oldest dropped when the queue is full) and gives it to every listener, in the loop's
thread; :meth:`~VehicleEvents.emit_threadsafe` does it from MAVSDK's callback thread.

A new MAVSDK plugin (e.g. Mocap for external vision) is created in :meth:`Connection.open`
with the others and read as an attribute by the part that uses it."""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import threading
from collections.abc import AsyncIterator, Callable, Mapping
from dataclasses import dataclass
from typing import Any, Literal

from tiltx_mission.clock import Clock, Wakeup
from tiltx_mission.errors import UserError
from tiltx_mission.messages import Event, EventLevel
from tiltx_mission.vehicle.errors import VehicleLinkError, VehicleTimeout

log = logging.getLogger("tiltx_mission.vehicle.link")
"""The link's one logger, for all its modules (named as before the split)."""

Listener = Callable[[Event], Any]


class VehicleEvents:
    """The link's events (see the module docstring). ``t_s`` of an event is ``clock``'s."""

    def __init__(self, clock: Clock, queue_size: int, loop: asyncio.AbstractEventLoop | None = None) -> None:
        self.clock = clock
        self.queue: asyncio.Queue[Event] = asyncio.Queue(maxsize=queue_size)
        self._listeners: list[Listener] = []
        self._event_loop = loop

    def add_listener(self, callback: Listener) -> Callable[[], None]:
        """Call ``callback(event)`` for every event (in the loop's thread). Returns a function
        that removes it."""
        self._listeners.append(callback)
        return lambda: self._listeners.remove(callback) if callback in self._listeners else None

    def emit(self, kind: str, message: str, level: EventLevel = EventLevel.info, **data: Any) -> None:
        ev = Event(t_s=self.clock.now(), level=level, source="vehicle", kind=kind, message=message, data=data)
        log.log(
            logging.WARNING if level in (EventLevel.warning, EventLevel.error, EventLevel.critical) else logging.INFO,
            "%s: %s",
            kind,
            message,
        )
        if self.queue.full():
            with contextlib.suppress(asyncio.QueueEmpty):
                self.queue.get_nowait()
        self.queue.put_nowait(ev)
        for cb in list(self._listeners):
            try:
                cb(ev)
            except Exception:
                log.exception("vehicle event listener failed")

    def emit_threadsafe(self, kind: str, message: str, level: EventLevel = EventLevel.info, **data: Any) -> None:
        """:meth:`emit` from another thread: in the loop's, soon."""
        loop = self._event_loop
        if loop is None:
            return
        with contextlib.suppress(RuntimeError):  # the loop is closing
            loop.call_soon_threadsafe(lambda: self.emit(kind, message, level, **data))


Handler = Callable[[Any], Any]


@dataclass(frozen=True)
class StreamStats:
    """How a stream is handled: ``where`` (``"thread"``: MAVSDK's callback thread, ``"loop"``:
    an asyncio task), how many items its handlers were given, the threads that ran them, and how
    many items a thread stream handed over to the event loop (``to_loop``)."""

    where: Literal["thread", "loop"]
    items: int
    thread_ids: frozenset[int]
    to_loop: int = 0


class _Stream:
    def __init__(self, where: Literal["thread", "loop"]) -> None:
        self.where = where
        self.items = 0
        self.to_loop = 0
        self.thread_ids: set[int] = set()


class _ThreadWake:
    """Wakes ``wake``'s sleepers from MAVSDK's thread with at most one ``call_soon_threadsafe``
    outstanding: messages that come before the loop ran the last one add nothing (the sleepers,
    once woken, read the state with all of them)."""

    def __init__(self, loop: asyncio.AbstractEventLoop, wake: Wakeup) -> None:
        self._waking_loop = loop
        self._wake = wake
        self._posted = False

    def __call__(self) -> None:  # MAVSDK's thread
        if self._posted or not self._wake.sleepers:  # (a sleeper that came just now: the next one)
            return
        self._posted = True
        try:
            self._waking_loop.call_soon_threadsafe(self._run)
        except RuntimeError:  # the loop is closing
            self._posted = False

    def _run(self) -> None:
        self._posted = False  # (before the wake: a message from now on posts again)
        self._wake.wake()


class Connection:
    """One MAVSDK connection to the vehicle (see the module docstring). Open with
    ``await Connection.open(url)``."""

    def __init__(self, url: str, mavsdk: Any, system: Any, system_id: int, loop: asyncio.AbstractEventLoop) -> None:
        from mavsdk.asyncio.plugins.param import ParamAsync
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
        from mavsdk.plugins.action import Action
        from mavsdk.plugins.mavlink_direct import MavlinkDirect
        from mavsdk.plugins.mocap import Mocap

        self.url = url
        self.system_id = system_id
        """The vehicle's MAVLink system id, as MAVSDK found it."""
        self.loop = loop
        self._mavsdk: Any = mavsdk
        self.system: Any = system
        """MAVSDK's asyncio ``System`` of the vehicle."""
        # Plugins right after discovery (one created late was seen to report stale state).
        self.telemetry: Any = TelemetryAsync(system)
        """MAVSDK's telemetry plugin (asyncio)."""
        self.action: Any = Action(system._system)
        """MAVSDK's action plugin (callback API)."""
        self.direct: Any = MavlinkDirect(system._system)
        """MAVSDK's MavlinkDirect plugin (our own MAVLink messages and commands)."""
        self.mocap: Any = Mocap(system._system)
        """MAVSDK's Mocap plugin (callback API): external vision for PX4 (the vision part)."""
        self.param: Any = ParamAsync(system)
        """MAVSDK's Param plugin (asyncio): PX4's parameters (the estimator check reads EKF2's)."""
        self._closed = False
        self._stream_tasks: list[asyncio.Task[None]] = []
        self._thread_subscriptions: list[tuple[Callable[[Any], None], Any]] = []  # (unsubscribe, handle)
        self._direct_subs: list[Any] = []
        self._streams: dict[str, _Stream] = {}

    @classmethod
    async def open(cls, url: str, timeout_s: float = 10.0, *, system_id: int = 1) -> Connection:
        """Listen/connect on ``url`` as the companion computer with MAVLink ``system_id`` and
        wait for the first autopilot (see :meth:`Vehicle.connect
        <tiltx_mission.vehicle.link.Vehicle.connect>` for the errors)."""
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

        # (and the plugins' modules now, so that nothing comes between discovery and the plugins)
        from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: F401
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: F401
        from mavsdk.plugins.action import Action  # noqa: F401
        from mavsdk.plugins.mavlink_direct import MavlinkDirect  # noqa: F401
        from mavsdk.plugins.mocap import Mocap  # noqa: F401

        # The companion computer it is (MAVSDK: system 1, component 195, heartbeats of type
        # MAV_TYPE_ONBOARD_CONTROLLER), not a ground station: PX4 then does not count our link
        # as its GCS link (the data-link-loss failsafe watches QGC's), see docs/sitl.md.
        config = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        config.system_id = system_id
        mavsdk = Mavsdk(config)
        try:
            try:
                await asyncio.wait_for(mavsdk.add_any_connection(url), timeout=max(1.0, timeout_s))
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
                system = await asyncio.wait_for(mavsdk.first_autopilot(timeout_s), timeout=timeout_s + 2.0)
            except TimeoutError:
                system = None
            if system is None:
                raise VehicleTimeout(
                    f"no autopilot heard on {url} within {timeout_s:g} s", command="connect", result="TIMEOUT"
                )
            conn = cls(url, mavsdk, system, 0, asyncio.get_running_loop())
            conn.system_id = await system.get_system_id()
        except BaseException:
            await _destroy(mavsdk)
            raise
        return conn

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def stream_stats(self) -> Mapping[str, StreamStats]:
        """Each subscribed stream, how it is handled (a copy)."""
        return {k: StreamStats(v.where, v.items, frozenset(v.thread_ids), v.to_loop) for k, v in self._streams.items()}

    # ------------------------------------------------------------------ streams

    def subscribe(
        self,
        name: str,
        *handlers: Handler,
        in_thread: bool,
        wakes: tuple[Wakeup, ...] = (),
        on_loop: tuple[Handler, ...] = (),
    ) -> None:
        """Give each item of MAVSDK's stream ``name`` (``connection``: the link state; else a
        telemetry stream, e.g. ``position``) to ``handlers`` in order, then wake ``wakes``.

        ``in_thread``: in MAVSDK's callback thread (handlers that only store values). Without
        ``on_loop`` the loop is woken only when someone sleeps on a wake-up, at most once for the
        messages that come before it ran. With ``on_loop`` an item goes to the loop only when a
        handler returns True (it says something new: a change): there the ``on_loop`` handlers
        take it in order, then ``wakes`` are woken; the other items wake nothing.
        Else (``in_thread`` false) in the event loop, by an asyncio task."""
        stream = self._streams[name] = _Stream("thread" if in_thread else "loop")
        seen = stream.thread_ids

        def run(hs: tuple[Handler, ...], item: Any) -> bool:
            news = False
            for h in hs:
                try:
                    news = bool(h(item)) or news
                except Exception:
                    log.exception("vehicle: handling %s update failed", name)
            return news

        def handle(item: Any) -> bool:
            stream.items += 1
            seen.add(threading.get_ident())
            return run(handlers, item)

        if not in_thread:
            assert not on_loop, "on_loop is for a stream in the thread"
            source = (
                self.system.is_connected_state if name == "connection" else getattr(self.telemetry, f"subscribe_{name}")
            )
            self._stream_tasks.append(
                asyncio.create_task(self._run_stream(name, source, handle, wakes), name=f"vehicle-{name}")
            )
            return
        loop = self.loop
        if not on_loop:
            thread_wakes = tuple(_ThreadWake(loop, w) for w in wakes)

            def in_thread_only(item: Any) -> None:
                handle(item)
                for w in thread_wakes:
                    w()

            self._subscribe_in_thread(name, in_thread_only)
            return

        def on_the_loop(item: Any) -> None:
            if self._closed:
                return
            run(on_loop, item)
            for w in wakes:
                w.wake()

        def to_loop(item: Any) -> None:
            if handle(item):
                stream.to_loop += 1
                with contextlib.suppress(RuntimeError):  # the loop is closing
                    loop.call_soon_threadsafe(on_the_loop, item)

        self._subscribe_in_thread(name, to_loop)

    def _subscribe_in_thread(self, name: str, callback: Callable[[Any], None]) -> None:
        """On the synchronous plugin under MAVSDK's asyncio wrapper: in MAVSDK's callback thread."""
        plugin = self.telemetry._plugin  # the wrapper's own plugin: a second one would parse every message twice

        def on_item(item: Any, _user_data: Any) -> None:
            if not self._closed:
                callback(item)

        h = getattr(plugin, f"subscribe_{name}")(on_item)
        self._thread_subscriptions.append((getattr(plugin, f"unsubscribe_{name}"), h))

    async def _run_stream(
        self, name: str, subscribe: Callable[[], AsyncIterator[Any]], handle: Handler, wakes: tuple[Wakeup, ...]
    ) -> None:
        while not self._closed:
            try:
                async for item in subscribe():
                    handle(item)
                    for w in wakes:
                        w.wake()
                await asyncio.sleep(0.5)  # the stream ended (it should not): subscribe again
            except asyncio.CancelledError:
                raise
            except Exception:
                log.exception("vehicle: stream %s failed; resubscribing", name)
                await asyncio.sleep(0.5)

    def subscribe_message(self, name: str, callback: Callable[[Any], None]) -> None:
        """Call ``callback(message)`` (MAVSDK's MavlinkMessage) in MAVSDK's callback thread for
        every MAVLink message ``name`` through MavlinkDirect. An old MAVSDK without the message:
        logged, nothing subscribed."""
        try:
            self._direct_subs.append(self.direct.subscribe_message(name, lambda msg, _user_data=None: callback(msg)))
        except Exception as exc:
            log.debug("vehicle: cannot subscribe to %s: %s", name, exc)

    async def set_rates(self, rates_hz: Mapping[str, float]) -> None:
        """Call the telemetry plugin's ``set_rate_*`` for each; best effort — a vehicle that
        refuses keeps its own rates."""
        for name, hz in rates_hz.items():
            try:
                await asyncio.wait_for(getattr(self.telemetry, name)(hz), 2.0)
            except Exception as exc:  # a refusal or a timeout is not a reason to fail the connection
                log.debug("telemetry %s(%s) not accepted: %s", name, hz, exc)

    # ------------------------------------------------------------------ calls

    async def call(self, name: str, start: Callable[[Callable[..., None]], None], timeout_s: float) -> Any:
        """Run a MAVSDK action (``start(callback)``, e.g. ``action.arm_async``) and return its
        result (an ``ActionResult``). :class:`VehicleLinkError` when the link is closed or
        MAVSDK cannot send it, :class:`VehicleTimeout` after ``timeout_s`` wall seconds."""
        if self._closed:
            raise VehicleLinkError(f"{name}: the vehicle link is closed", command=name, result="CLOSED")
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[Any] = loop.create_future()

        def deliver(result: Any) -> None:
            if not fut.done():
                fut.set_result(result)

        def callback(result: Any, _user_data: Any = None) -> None:  # MAVSDK's callback thread
            with contextlib.suppress(RuntimeError):  # the loop may be gone after a timeout
                loop.call_soon_threadsafe(deliver, result)

        try:
            start(callback)
        except Exception as exc:  # e.g. MAVSDK already destroyed
            raise VehicleLinkError(
                f"{name}: MAVSDK could not send it ({exc})", command=name, result="CONNECTION_ERROR"
            ) from exc
        try:
            return await asyncio.wait_for(fut, timeout_s)
        except TimeoutError:
            raise VehicleTimeout(
                f"{name}: no answer from the vehicle within {timeout_s:g} s", command=name, result="TIMEOUT"
            ) from None

    async def send_command(
        self, name: str, message: str, command: int, fields: dict[str, Any], timeout_s: float
    ) -> int:
        """Send ``message`` (COMMAND_LONG / COMMAND_INT) with ``command`` and ``fields`` to the
        vehicle's autopilot through MavlinkDirect (MAVSDK retries it and waits for the final
        COMMAND_ACK) and return PX4's MAV_RESULT (-1 if the ack does not say).
        :class:`ValueError` for a field that is not finite; :class:`VehicleLinkError`,
        :class:`VehicleTimeout` as :meth:`call`."""
        if self._closed:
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

        try:
            self.direct.send_command_async(msg, callback)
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
            return int(json.loads(ack_json).get("result", -1))
        except (ValueError, TypeError, AttributeError):
            return -1

    # ------------------------------------------------------------------ close

    async def close(self) -> None:
        """Stop the stream tasks, unsubscribe everything and release MAVSDK (idempotent)."""
        if self._closed:
            return
        self._closed = True
        for t in self._stream_tasks:
            t.cancel()
        if self._stream_tasks:
            await asyncio.gather(*self._stream_tasks, return_exceptions=True)
        self._stream_tasks = []
        subs, self._thread_subscriptions = self._thread_subscriptions, []
        subs += [(self.direct.unsubscribe_message, h) for h in self._direct_subs]
        self._direct_subs = []
        for unsubscribe, handle in subs:
            try:
                unsubscribe(handle)
            except Exception:  # the plugin is gone with the link: nothing left to stop
                log.debug("vehicle: unsubscribing failed", exc_info=True)
        m, self._mavsdk = self._mavsdk, None
        await _destroy(m)


async def _destroy(mavsdk: Any) -> None:
    if mavsdk is not None:
        # destroy() joins MAVSDK's threads: keep the loop free meanwhile.
        await asyncio.get_running_loop().run_in_executor(None, mavsdk.destroy)
