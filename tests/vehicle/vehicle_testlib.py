"""Helpers for the vehicle-interface tests (imported by tests here and, later, tests/sitl)."""

from __future__ import annotations

import asyncio
import contextlib
import time

from tiltx_mission.messages import Event, FlightMode, VehicleState
from tiltx_mission.vehicle import HoldMonitor, Vehicle


class EventLog:
    """Records every event of a vehicle; ``wait`` for one of a kind."""

    def __init__(self, vehicle: Vehicle) -> None:
        self.events: list[Event] = []
        self._changed = asyncio.Event()
        vehicle.add_listener(self._on)

    def _on(self, ev: Event) -> None:
        self.events.append(ev)
        self._changed.set()

    def kinds(self) -> list[str]:
        return [e.kind for e in self.events]

    def of(self, kind: str) -> list[Event]:
        return [e for e in self.events if e.kind == kind]

    async def wait(
        self, kind: str, timeout_s: float = 15.0, after: int = 0, text: str | None = None, **data: object
    ) -> Event:
        """The first event of ``kind`` (from index ``after``) whose data has ``data`` and whose
        message contains ``text`` (case-insensitive)."""
        deadline = time.monotonic() + timeout_s
        while True:
            for e in self.events[after:]:
                if (
                    e.kind == kind
                    and all(e.data.get(k) == v for k, v in data.items())
                    and (text is None or text.lower() in e.message.lower())
                ):
                    return e
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"no {kind} event {data or ''} within {timeout_s} s; got {self.kinds()}")
            self._changed.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._changed.wait(), left)


async def take_off(v: Vehicle, alt_m: float = 3.0) -> VehicleState:
    await v.wait_ready(timeout_s=20.0)
    await v.set_takeoff_altitude(alt_m)
    await v.arm()
    await v.takeoff()
    return await v.wait_for(
        lambda s: (
            s.in_air
            and s.flight_mode == FlightMode.hold
            and s.position_ned_m is not None
            and abs(-s.position_ned_m[2] - alt_m) < 0.5  # our fixed frame: PX4 moves its home after takeoff
        ),
        30.0,
        f"holding at {alt_m} m after takeoff",
    )


async def wait_held(
    v: Vehicle,
    target: tuple[float, float, float],
    tolerance_m: float = 0.3,
    max_speed_m_s: float = 0.3,
    duration_s: float = 2.0,
    timeout_s: float = 30.0,
) -> HoldMonitor:
    """Wait until the vehicle holds within ``tolerance_m`` of ``target`` for ``duration_s``
    of the vehicle clock (``state.t_s``)."""
    hm = HoldMonitor(tolerance_m, max_speed_m_s, duration_s)
    await v.wait_for(
        lambda s: hm.update(s.t_s, s.position_ned_m, s.velocity_ned_m_s, target), timeout_s, f"hold at {target}"
    )
    return hm


async def land_and_disarm(v: Vehicle) -> VehicleState:
    await v.land()
    return await v.wait_for(lambda s: not s.armed and not s.in_air, 40.0, "landed and disarmed")
