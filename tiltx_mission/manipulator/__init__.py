"""The manipulator: configuration-space trajectories and the controller that streams them to the
servos (see :mod:`tiltx_mission.manipulator.controller` for the controller and the parts it
composes, who owns what; :mod:`tiltx_mission.manipulator.streaming` for the tick and its
conventions; docs/architecture.md, "Manipulator controller", for the picture)."""

from tiltx_mission.manipulator.controller import ManipulatorController
from tiltx_mission.manipulator.errors import ManipulatorBusy, ManipulatorFault, MoveCancelled, MoveLockedOut
from tiltx_mission.manipulator.streaming import GoalRecorder, TickRecord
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
