"""The manipulator controller's exceptions: a fault stopped the move (:class:`ManipulatorFault`),
the move was cancelled or preempted (:class:`MoveCancelled`), the controller cannot take the move
now (:class:`ManipulatorBusy`), or a failsafe locked the moves out (:class:`MoveLockedOut`)."""

from __future__ import annotations

from tiltx_mission.errors import HardwareError, TiltxError, UserError


class ManipulatorFault(HardwareError):
    """The controller stopped a move because of a fault; ``reason`` says which."""

    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(reason)


class MoveCancelled(TiltxError):
    """The move was cancelled (by ``cancel()`` or preempted by ``emergency_retract()``)."""


class ManipulatorBusy(UserError):
    """A move was requested while another one runs (or the controller is not active)."""


class MoveLockedOut(TiltxError):
    """A move was requested after :meth:`ManipulatorController.lockout` (a failsafe): only the
    emergency retract may move the arm."""
