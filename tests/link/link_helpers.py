"""Test-side helpers for the link: a scripted fake supervisor and a condition poller."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import Any

from tiltx_mission.messages import (
    ArmConfig,
    CommandReply,
    Event,
    ManipulatorState,
    MissionProgress,
    MoveStatus,
    OperatorCommand,
    RunState,
    VehicleState,
)


async def wait_for(cond: Callable[[], Any], timeout_s: float = 10.0, what: str = "condition") -> Any:
    """Poll ``cond`` until it is truthy (generous timeout; no fixed sleeps)."""
    async with asyncio.timeout(timeout_s):
        while True:
            value = cond()
            if value:
                return value
            await asyncio.sleep(0.01)


async def next_of(it: Any, kind: type, timeout_s: float = 10.0) -> Any:
    """The next item of type ``kind`` from async iterator ``it`` (skipping the rest)."""
    async with asyncio.timeout(timeout_s):
        while True:
            item = await anext(it)
            if isinstance(item, kind):
                return item


class FakeSupervisor:
    """Records the commands it gets; replies accepted unless told otherwise."""

    def __init__(self) -> None:
        self.commands: list[tuple[OperatorCommand, str]] = []
        self.events: list[Event] = []
        self.refuse: dict[str, str] = {}
        self.gates: dict[str, asyncio.Event] = {}

    async def on_command(self, cmd: OperatorCommand, client: str) -> CommandReply:
        self.commands.append((cmd, client))
        gate = self.gates.get(cmd.command.value)
        if gate is not None:
            await gate.wait()
        if cmd.command.value in self.refuse:
            return CommandReply(command=cmd.command, accepted=False, reason=self.refuse[cmd.command.value])
        return CommandReply(command=cmd.command, accepted=True, reason="ok")

    def on_event(self, event: Event) -> None:
        self.events.append(event)

    def kinds(self) -> list[str]:
        return [e.kind for e in self.events]


def vehicle(t: float = 1.0, **kw: Any) -> VehicleState:
    base: dict[str, Any] = dict(t_s=t, connected=True, armed=True, in_air=True, position_ned_m=(1.0, 2.0, -3.0))
    base.update(kw)
    return VehicleState(**base)


def manipulator(t: float = 1.0, tilt: float = 0.5) -> ManipulatorState:
    cfg = ArmConfig(tilt_rad=tilt, extension_m=0.02, kappa_per_m=1.0, phi_rad=0.0)
    return ManipulatorState(t_s=t, status=MoveStatus.holding, measured=cfg, commanded=cfg)


def mission(t: float = 1.0, state: RunState = RunState.running) -> MissionProgress:
    return MissionProgress(t_s=t, mission="demo", state=state)
