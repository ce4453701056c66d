"""The manipulator: configuration-space trajectories and the controller that streams them to the
servos (see :mod:`tiltx_mission.manipulator.controller` for the tick and its conventions)."""

from tiltx_mission.manipulator.controller import (
    GoalRecorder,
    ManipulatorBusy,
    ManipulatorController,
    ManipulatorFault,
    MoveCancelled,
    MoveLockedOut,
    TickRecord,
)
from tiltx_mission.manipulator.trajectory import AxisLimits, LinePath, SampledPath, Trajectory

__all__ = [
    "AxisLimits",
    "GoalRecorder",
    "LinePath",
    "ManipulatorBusy",
    "ManipulatorController",
    "ManipulatorFault",
    "MoveCancelled",
    "MoveLockedOut",
    "SampledPath",
    "TickRecord",
    "Trajectory",
]
