"""The link's side of the mode judgement: the mode facts into
:class:`~tiltx_mission.vehicle.mode_judge.ModeJudge` (which decides whose change it was), its
verdicts out as events, and the judge's wait for PX4's word on a change it cannot explain yet
(``classify_s``) as a timer on the loop."""

from __future__ import annotations

import asyncio
import time

from tiltx_mission.messages import FlightMode
from tiltx_mission.vehicle.core import VehicleCore
from tiltx_mission.vehicle.mode_judge import Judgement
from tiltx_mission.vehicle.px4_modes import decode_custom_mode


class ModeChanges(VehicleCore):
    """The link's side of the mode judgement (see the module docstring)."""

    def _report_modes(self, j: Judgement) -> None:
        for v in j.verdicts:
            self._emit(v.kind, v.message, v.level, **v.data)
        waiting = j.waiting
        if waiting is not None:
            asyncio.get_running_loop().call_later(
                self._judge.classify_s, lambda: self._report_modes(self._judge.expire(waiting, time.monotonic()))
            )

    def _on_current_mode(self, custom_mode: int, intended_custom_mode: int) -> None:
        """PX4's CURRENT_MODE (MAVLink 436): the mode and the user's intended mode."""
        mode = decode_custom_mode(custom_mode)
        intended = decode_custom_mode(intended_custom_mode) if intended_custom_mode else FlightMode.unknown
        self._report_modes(self._judge.on_current_mode(mode, intended, time.monotonic()))
