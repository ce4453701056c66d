"""The telemetry streams handled in MAVSDK's thread that hand only their changes to the loop
(armed, in air, landed state, health): each change reaches the loop with
the very message that carries it — the event is emitted for that message, not a later one — and
a repeat hands nothing over and changes nothing the loop would have changed.

Each stream is fed as the link's stream table does (:meth:`Vehicle._subscribe`): its thread
handlers for every message, its loop handlers for a message one of them finds new
(``Connection.subscribe(..., on_loop=...)``); the placement itself is checked against MAVSDK in
``test_vehicle_link.py`` (``test_value_streams_are_handled_off_the_loop_and_stop_at_close``)."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

import pytest

from tiltx_mission.clock import FakeClock
from tiltx_mission.messages import Event
from tiltx_mission.vehicle.connection import VehicleEvents
from tiltx_mission.vehicle.telemetry import Telemetry, changes, health_key

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute

Handler = Callable[[Any], Any]


class Feed:
    """A stream as the link subscribes it: ``thread`` handlers for every item, ``loop`` handlers
    for an item a thread handler returns True for. Counts the items handed to the loop."""

    def __init__(self, thread: tuple[Handler, ...], loop: tuple[Handler, ...]) -> None:
        self.thread, self.loop = thread, loop
        self.to_loop = 0

    def __call__(self, item: Any) -> None:
        news = False
        for h in self.thread:
            news = bool(h(item)) or news
        if news:
            self.to_loop += 1
            for h in self.loop:
                h(item)


@pytest.fixture
def rig() -> tuple[Telemetry, list[Event]]:
    clock = FakeClock()
    events = VehicleEvents(clock, 100, asyncio.new_event_loop())
    seen: list[Event] = []
    events.add_listener(seen.append)
    return Telemetry(clock, events), seen


def after_each(feed: Feed, items: list[Any], seen: list[Event]) -> list[list[str]]:
    out = []
    for item in items:
        n = len(seen)
        feed(item)
        out.append([e.kind for e in seen[n:]])
    return out


def test_armed_each_change_with_its_message_and_no_repeat(rig: tuple[Telemetry, list[Event]]) -> None:
    t, seen = rig
    feed = Feed((changes(bool),), (t.on_armed,))
    got = after_each(feed, [False, False, True, True, True, False, False, True], seen)
    assert got == [[], [], ["armed"], [], [], ["disarmed"], [], ["armed"]]
    assert feed.to_loop == 4 and t.armed is True


def test_health_position_lost_and_restored_with_their_messages(rig: tuple[Telemetry, list[Event]]) -> None:
    t, seen = rig

    def h(ok: bool, armable: bool = True) -> SimpleNamespace:
        return SimpleNamespace(
            is_global_position_ok=ok, is_local_position_ok=True, is_home_position_ok=True, is_armable=armable
        )

    feed = Feed((changes(health_key),), (t.on_health,))
    items = [h(False), h(True), h(True), h(False), h(False), h(False, armable=False), h(True), h(True)]
    got = after_each(feed, items, seen)
    assert got == [[], [], [], ["position_lost"], [], [], ["position_restored"], []]
    assert feed.to_loop == 5  # the first, and each item that differs from the one before
    assert t.state.health_global_position_ok and t.state.health_armable


def test_landed_state_stored_at_once_its_in_air_event_with_its_message(rig: tuple[Telemetry, list[Event]]) -> None:
    """The landed state (and the in-air flag it decides) is stored in MAVSDK's thread as it
    comes; its change goes to the loop with that message, where the in-air event is emitted (the
    thread emits nothing: an event emitted there would reach the loop's queue unseen)."""
    t, seen = rig
    names = ["ON_GROUND", "ON_GROUND", "TAKING_OFF", "IN_AIR", "IN_AIR", "LANDING", "ON_GROUND", "ON_GROUND"]
    in_air, thread_events, loop_events, to_loop = [], [], [], 0
    for name in names:
        item = SimpleNamespace(name=name)
        n = len(seen)
        news = t.on_landed_state(item)  # MAVSDK's thread
        in_air.append(t.state.in_air)
        thread_events.append(len(seen) - n)
        if news:
            to_loop += 1
            t.on_landed_change(item)  # the loop
        loop_events.append([e.kind for e in seen[n:]])
    assert in_air == [False, False, True, True, True, True, False, False]
    assert thread_events == [0] * len(names)
    assert loop_events == [[], [], ["in_air"], [], [], [], ["landed"], []]
    assert to_loop == 5  # each landed state that differs from the one before (LANDING too)


def test_the_in_air_flag_counts_again_when_the_landed_state_stops_saying(rig: tuple[Telemetry, list[Event]]) -> None:
    """The in-air flag's filter keys on whether a landed state is known too, so the loop hears
    the flag again (the same value) when the landed state stops deciding — as it did hear every
    message before."""
    t, seen = rig
    feed = Feed((changes(lambda a: (bool(a), t.landed_state_known)),), (t.on_in_air,))
    feed(False)
    t.on_landed_state(SimpleNamespace(name="ON_GROUND"))
    feed(True)  # a message behind: the landed state decides
    assert t.state.in_air is False and feed.to_loop == 2
    feed(True)
    assert feed.to_loop == 2  # a repeat: nothing for the loop
    t.on_landed_state(SimpleNamespace(name="UNKNOWN"))
    n = len(seen)
    feed(True)  # the same flag, but now it counts
    assert feed.to_loop == 3 and t.state.in_air is True and [e.kind for e in seen[n:]] == ["in_air"]
