"""A minimal in-memory ServoBus, used only while the servo layer (driver + emulator) is not in
the tree yet; the final tests run against the real DynamixelBus and the emulator."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

from tiltx_mission.servo.bus import ServoBus, ServoInfo, ServoMissing, ServoReading


class MemBus(ServoBus):
    def __init__(self, ids: Iterable[int], clock, speed_rad_s: float = 80 * 2 * math.pi / 60) -> None:
        self.ids = tuple(ids)
        self.clock = clock
        self.speed = speed_rad_s
        self.pos = {i: 0.0 for i in self.ids}
        self.goal = {i: 0.0 for i in self.ids}
        self.torque = {i: False for i in self.ids}
        self.hw = {i: 0 for i in self.ids}
        self.stalled: set[int] = set()
        self.missing: set[int] = set()
        self.writes: list[dict[int, float]] = []
        self._t = clock.now()

    async def open(self) -> None: ...
    async def close(self) -> None: ...

    async def scan(self, ids=None) -> list[ServoInfo]:
        return [ServoInfo(i, 1200, 52) for i in self.ids if i not in self.missing]

    async def configure(self) -> None: ...

    async def set_torque(self, enabled: bool, ids=None) -> None:
        for i in ids or self.ids:
            self.torque[i] = enabled

    async def write_goals(self, goals_rad: Mapping[int, float]) -> None:
        self.writes.append(dict(goals_rad))
        for i, g in goals_rad.items():
            if i not in self.missing and not self.hw[i]:
                self.goal[i] = g

    def _advance(self) -> None:
        t = self.clock.now()
        dt = t - self._t
        self._t = t
        for i in self.ids:
            if self.torque[i] and i not in self.stalled and not self.hw[i]:
                d = self.goal[i] - self.pos[i]
                step = max(-self.speed * dt, min(self.speed * dt, d))
                self.pos[i] += step

    async def read_states(self) -> dict[int, ServoReading]:
        self._advance()
        if self.missing:
            raise ServoMissing(sorted(self.missing))
        t = self.clock.now()
        return {
            i: ServoReading(i, self.pos[i], 0.0, 0.1, 30.0, 5.0, self.hw[i], bool(self.hw[i]), False, t)
            for i in self.ids
        }

    async def reboot(self, id: int, restore_multiturn: bool = True) -> None:
        self.hw[id] = 0
