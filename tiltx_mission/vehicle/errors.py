"""Typed errors of the vehicle link.

Every failure of a vehicle call carries the command that failed and, where there is one, PX4's
(or MAVSDK's) answer as a string in ``result`` — e.g. ``"COMMAND_DENIED"``, ``"TIMEOUT"``,
``"BUSY"`` — so that the supervisor can log it and the operator can read it.
"""

from __future__ import annotations

from tiltx_mission.errors import HardwareError


class VehicleError(HardwareError):
    """A vehicle call failed. ``command`` names the call, ``result`` is PX4's/MAVSDK's answer."""

    def __init__(self, message: str, *, command: str = "", result: str | None = None) -> None:
        super().__init__(message)
        self.command = command
        self.result = result


class VehicleCommandDenied(VehicleError):
    """PX4 answered and refused (DENIED, BUSY, FAILED, UNSUPPORTED, ...); ``result`` says which."""


class VehicleTimeout(VehicleError):
    """No answer in time: PX4 did not acknowledge (MAVSDK's TIMEOUT after its retries), or our
    own deadline for the call or for a condition passed."""


class VehicleLinkError(VehicleError):
    """No vehicle on the link (MAVSDK's NO_SYSTEM / CONNECTION_ERROR) or a socket problem."""


class NotReady(VehicleError):
    """The vehicle is not ready to fly. ``reason`` names what is missing, ``missing`` lists each
    item (e.g. ``["global position", "battery 22% < 30%"]``)."""

    def __init__(self, reason: str, missing: list[str] | None = None) -> None:
        super().__init__(f"vehicle not ready: {reason}", command="wait_ready", result="NOT_READY")
        self.reason = reason
        self.missing = list(missing or [reason])
