"""The scripted pilot of the piloted-flight tests (issue #25): a second MAVLink client on the
vehicle's ground-station port (PX4 SITL's 18570+N, or the built-in simulated vehicle's
``--sim-output``), flying in POSCTL by the supervisor's guidance as a pilot reading the ground
station would.

* :class:`GuidanceFeed` reads the guidance where another display would: the run's dashboard link
  (``StateMsg.guidance``, a :class:`~tiltx_mission.link.LinkClient` in its own thread and loop).
* :class:`ScriptedPilot` is :class:`tiltx_mission.vehicle.sim.pilot.PilotController` (the
  simulated pilot's law: a human's latency and unsteady hand, position-mode sticks from the
  offsets) on a :class:`mavgcs.MavlinkGcs`: MANUAL_CONTROL sticks at 20 Hz, the mode switch as
  QGC's or the RC's (``pilot_switch``: PX4 refuses POSCTL until it has seen stick input), the arm
  switch as QGC's arm button (MAV_CMD_COMPONENT_ARM_DISARM from the ground station: the pilot's,
  not ours). It also records what it flew by, for the figures.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
import time
from dataclasses import dataclass, field

from mavgcs import MavlinkGcs
from pymavlink.dialects.v20 import common as mav

from tiltx_mission.messages import FlightMode, PilotGuidance, StateMsg
from tiltx_mission.vehicle.sim.pilot import PilotController, PilotSkill


class GuidanceFeed:
    """The latest guidance on the run's link ``url`` (ws://HOST:PORT), kept by a thread."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.latest: PilotGuidance | None = None
        self.received = 0
        self._stop = threading.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread = threading.Thread(target=self._run, name="guidance-feed", daemon=True)

    def start(self) -> GuidanceFeed:
        self._thread.start()
        return self

    def _run(self) -> None:
        self._loop = asyncio.new_event_loop()
        with contextlib.suppress(Exception):
            self._loop.run_until_complete(self._read())
        self._loop.close()

    async def _read(self) -> None:
        from tiltx_mission.link import LinkClient

        async with LinkClient(self.url, backoff_initial_s=0.2, backoff_max_s=1.0) as client:
            async for item in client:
                if self._stop.is_set():
                    return
                if isinstance(item, StateMsg) and item.guidance is not None:
                    self.latest = item.guidance
                    self.received += 1

    def __call__(self) -> PilotGuidance | None:
        return self.latest

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)


@dataclass
class Flown:
    """What the scripted pilot did: every guidance it acted on, with the time (its clock)."""

    acted: list[tuple[float, PilotGuidance]] = field(default_factory=list)
    armed_at: float | None = None
    mode_switches: list[FlightMode] = field(default_factory=list)


class ScriptedPilot:
    """See the module docstring. ``speed``: the vehicle's speed factor (PX4_SIM_SPEED_FACTOR, or
    the simulator's --time-scale): the pilot's reaction time is in the vehicle's time."""

    def __init__(
        self,
        gcs: MavlinkGcs,
        guidance: GuidanceFeed,
        *,
        speed: float = 1.0,
        mode: FlightMode = FlightMode.posctl,
        seed: int = 0,
        skill: PilotSkill | None = None,
    ) -> None:
        self.gcs = gcs
        self.guidance = guidance
        self.speed = speed
        self.mode = mode
        self.controller = PilotController(allowed_mode=mode, seed=seed, skill=skill)
        self.flown = Flown()
        self.errors: list[str] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="scripted-pilot", daemon=True)
        self._t0 = time.monotonic()

    def now(self) -> float:
        return (time.monotonic() - self._t0) * self.speed

    def start(self) -> ScriptedPilot:
        self.gcs.sticks()  # centred sticks from the start: PX4 needs stick input for POSCTL
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        self._thread.join(10.0)

    def _run(self) -> None:
        from px4faults import pilot_switch

        c, gcs = self.controller, self.gcs
        while not self._stop.is_set():
            now = self.now()
            c.see(now, self.guidance())
            armed = bool(gcs.armed)
            act = c.update(now, armed=armed, in_air=armed, mode=gcs.mode)
            s = act.sticks
            gcs.sticks(round(s.x * 1000), round(s.y * 1000), round(s.z * 1000), round(s.r * 1000))
            g = c.acting_on(now)
            if g is not None:
                self.flown.acted.append((now, g))
            try:
                if act.mode is not None:
                    self.flown.mode_switches.append(act.mode)
                    pilot_switch(gcs, act.mode, timeout_s=10.0)
                if act.arm:
                    result = gcs.command_long(mav.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), timeout_s=5.0)
                    if result == mav.MAV_RESULT_ACCEPTED and self.flown.armed_at is None:
                        self.flown.armed_at = now
            except Exception as exc:  # a command without an answer: the pilot tries again
                self.errors.append(repr(exc))
            self._stop.wait(0.05)
