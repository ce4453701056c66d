"""Scripted states for the dashboard tests, a scripted source, and the screen as plain text."""

from __future__ import annotations

import asyncio
import io
import math
from collections.abc import Iterable
from typing import Any

from rich.console import Console

from tiltx_mission.link.source import LinkStatus
from tiltx_mission.messages import (
    ArmConfig,
    CommandReply,
    Event,
    EventLevel,
    EventMsg,
    FlightMode,
    HelloMsg,
    ManipulatorState,
    MissionProgress,
    MoveStatus,
    OperatorCommand,
    RunState,
    SafetyAction,
    SafetyDecision,
    SafetyMsg,
    ServoState,
    StateMsg,
    StepInfo,
    StepStatus,
    VehicleState,
)
from tiltx_mission.profile import SERVO_ROLES


class MutableClock:
    def __init__(self, t: float = 100.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def screen_text(app: Any) -> str:
    """What the terminal shows, as plain text (the same render the SVG snapshot uses)."""
    w, h = app.size
    console = Console(width=w, height=h, file=io.StringIO(), force_terminal=True, record=True, legacy_windows=False)
    console.print(app.screen._compositor.render_update(full=True, screen_stack=app._background_screens))
    return console.export_text()


def vehicle_state(t: float = 10.0, **kw: Any) -> VehicleState:
    base: dict[str, Any] = dict(
        t_s=t,
        connected=True,
        heartbeat_age_s=0.2,
        armed=True,
        in_air=True,
        landed_state="IN_AIR",
        flight_mode=FlightMode.offboard,
        position_ned_m=(4.98, 0.03, -2.01),
        velocity_ned_m_s=(0.01, 0.0, -0.02),
        yaw_rad=0.0,
        relative_altitude_m=2.01,
        battery_remaining=0.72,
        battery_voltage_v=15.6,
        gps_fix_type="FIX_3D",
        gps_satellites=14,
        health_global_position_ok=True,
        health_local_position_ok=True,
        health_home_position_ok=True,
        health_armable=True,
    )
    base.update(kw)
    return VehicleState(**base)


def servo_list(bad: bool = True) -> list[ServoState]:
    out = []
    for i, role in enumerate(SERVO_ROLES):
        out.append(
            ServoState(
                role=role,
                id=i + 1,
                position_rad=0.35 * (i + 1),
                goal_position_rad=0.35 * (i + 1),
                velocity_rad_s=0.0,
                current_a=0.04 * (i + 1),
                temperature_c=34.0 + i,
                voltage_v=5.0,
                torque_enabled=True,
            )
        )
    if bad:
        out[2] = out[2].model_copy(update=dict(hardware_error=0b100100, alert=True, temperature_c=71.0))
        out[4] = out[4].model_copy(update=dict(voltage_v=3.4))
    return out


def arm_state(t: float = 10.0, **kw: Any) -> ManipulatorState:
    cfg = ArmConfig(tilt_rad=math.radians(90), extension_m=0.075, kappa_per_m=2.0, phi_rad=math.radians(20))
    base: dict[str, Any] = dict(
        t_s=t,
        status=MoveStatus.holding,
        move="tilt",
        move_progress=1.0,
        commanded=cfg,
        measured=cfg,
        tip_position_u_m=(0.461, 0.014, -0.077),
        tracking_error_rad=math.radians(0.8),
        servos=servo_list(),
    )
    base.update(kw)
    return ManipulatorState(**base)


STEPS = [
    ("preflight", StepStatus.done),
    ("takeoff to 2 m", StepStatus.done),
    ("goto near wall", StepStatus.done),
    ("approach conduit", StepStatus.waiting),
    ("insert 40 mm", StepStatus.pending),
    ("retract", StepStatus.pending),
    ("land", StepStatus.pending),
]

WALL = {
    "target_ned_m": [5.55, 0.0, -2.0],
    "direction_ned": [1.0, 0.0, 0.0],
    "hover_ned_m": [5.0, 0.0, -2.0],
    "yaw_rad": 0.0,
    "clearance_m": 0.16,
}


def mission_state(t: float = 10.0, state: RunState = RunState.waiting_confirm, **kw: Any) -> MissionProgress:
    steps = [
        StepInfo(index=i, kind="step", label=label, status=st, estimate_s=20.0) for i, (label, st) in enumerate(STEPS)
    ]
    base: dict[str, Any] = dict(
        t_s=t,
        mission="wall-inspection",
        state=state,
        steps=steps,
        current=3,
        elapsed_s=83.0,
        estimate_total_s=300.0,
        prompt="extend into the conduit?" if state == RunState.waiting_confirm else None,
        hold_target_ned_m=(5.0, 0.0, -2.0),
        hold_distance_m=0.04,
        wall=WALL,
    )
    base.update(kw)
    return MissionProgress(**base)


def full_state(t: float = 10.0, **mission_kw: Any) -> StateMsg:
    return StateMsg(vehicle=vehicle_state(t), manipulator=arm_state(t), mission=mission_state(t, **mission_kw))


def log_items() -> list[Any]:
    return [
        EventMsg(event=Event(t_s=0.0, source="supervisor", kind="start", message="mission wall-inspection started")),
        EventMsg(event=Event(t_s=41.2, source="vehicle", kind="mode", message="OFFBOARD")),
        SafetyMsg(
            decision=SafetyDecision(
                t_s=60.5, rule="servo_overheat", reason="tendon3 at 71 °C", actions=[SafetyAction.pause_mission]
            )
        ),
        EventMsg(
            event=Event(t_s=61.0, level=EventLevel.warning, source="servo", kind="alert", message="tendon3 alert")
        ),
    ]


class ScriptedSource:
    """A DashboardSource that yields a fixed script, then waits; records the commands."""

    def __init__(self, items: Iterable[Any], reply: CommandReply | None = None) -> None:
        self.items = list(items)
        self.commands: list[OperatorCommand] = []
        self.reply = reply
        self._closed = asyncio.Event()

    async def _gen(self) -> Any:
        for item in self.items:
            yield item
        await self._closed.wait()

    def __aiter__(self) -> Any:
        return self._gen()

    async def send_command(self, command: OperatorCommand) -> CommandReply:
        self.commands.append(command)
        return self.reply or CommandReply(command=command.command, accepted=True)

    async def close(self) -> None:
        self._closed.set()


def connected_script(role: str = "operator") -> list[Any]:
    return [
        LinkStatus(connected=True, role=role, attempt=1),
        HelloMsg(version="0.1.0", role=role, mission="wall-inspection"),
    ]  # type: ignore[arg-type]
