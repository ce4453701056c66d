"""Whose mode change: ours, PX4's own, or a pilot's or ground station's.

Before each command that changes the flight mode the command records the chain of modes it
leads to (``_Expect``, the ``CHAIN_*`` tuples) and the time. A new flight mode
(``_on_flight_mode``, MAVSDK's flight-mode stream) is ours (``mode_changed``) if it is in that
chain and arrives within ``mode_window_s`` of the command or follows the previous mode of the
chain; PX4's own (``mode_changed_by_vehicle``, ``data.reason``: ``takeoff_complete``,
``after_disarm``, ``failsafe``: ``_px4_reason``); else it waits up to ``mode_classify_s`` for
PX4's word on it (CURRENT_MODE, ``_on_current_mode``; a failsafe STATUSTEXT) before it counts as
``mode_changed_externally`` (``_resolve_pending_mode``). The conventions are in
:mod:`tiltx_mission.vehicle.link`'s docstring ("Whose mode change?")."""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass
from typing import Any

from tiltx_mission.messages import EventLevel, FlightMode
from tiltx_mission.vehicle.core import VehicleCore
from tiltx_mission.vehicle.px4_modes import decode_custom_mode

# Mode chains a command leads to (see the module docstring).
CHAIN_TAKEOFF = (FlightMode.takeoff, FlightMode.hold)
CHAIN_HOLD = (FlightMode.hold,)
CHAIN_LAND = (FlightMode.land,)
CHAIN_RTL = (FlightMode.return_to_launch, FlightMode.land)


@dataclass
class _Expect:
    chain: tuple[FlightMode, ...]
    t_wall: float
    command: str


class ModeChanges(VehicleCore):
    """The link's judgement of flight-mode changes (see the module docstring)."""

    def _on_flight_mode(self, mode: Any) -> None:
        now = time.monotonic()
        self._last_mode_wall = now
        try:
            new = FlightMode(mode.name)
        except ValueError:
            new = FlightMode.unknown
        self._mode_seen.append((now, new))
        old = self._s.get("flight_mode")
        self._s["flight_mode"] = new
        if old is None or old == new:
            return
        if self._pending_mode is not None:  # a change still being judged: judge it on what we know
            self._resolve_pending_mode(final=True)
        data = {
            "from": old.value,
            "to": new.value,
            "armed": self._s.get("armed", False),
            "in_air": self._s.get("in_air", False),
        }
        self._pending_mode = {"old": old, "new": new, "t_wall": now, "data": data}
        if self._px4_reason(old, new, now) == "after_disarm":  # PX4's, whatever we commanded before
            self._resolve_pending_mode(final=True)
            return
        self._pending_mode = None
        e = self._expect
        if e is not None and new in e.chain and (now - e.t_wall <= self.mode_window_s or old in e.chain):
            self._emit(
                "mode_changed",
                f"flight mode {old.value} → {new.value} ({e.command})",
                EventLevel.info,
                command=e.command,
                **data,
            )
            return
        self._pending_mode = {"old": old, "new": new, "t_wall": now, "data": data}
        if not self._resolve_pending_mode(final=False):
            loop = asyncio.get_running_loop()
            pending = self._pending_mode
            loop.call_later(
                self.mode_classify_s,
                lambda: self._resolve_pending_mode(final=True) if self._pending_mode is pending else None,
            )

    mode_classify_s = 0.6
    """Wall seconds a mode change we did not command waits for PX4's word on it (CURRENT_MODE,
    a failsafe STATUSTEXT) before it counts as the pilot's or a ground station's."""

    _AFTER_DISARM_FROM = frozenset((FlightMode.land, FlightMode.return_to_launch, FlightMode.takeoff))

    def _px4_reason(self, old: FlightMode, new: FlightMode, t_change: float) -> str | None:
        """Why PX4 changed the mode by itself, or None if nothing says it did (yet).

        * ``takeoff_complete``: TAKEOFF → HOLD (commander, when the takeoff is done);
        * ``after_disarm``: on disarm PX4 returns from LAND / RTL / TAKEOFF to the last mode the
          user chose that allows arming (UserModeIntention::onDisarm);
        * ``failsafe``: PX4's CURRENT_MODE shows the new mode with another intended mode (the
          failsafe state machine chose it, the user did not), or PX4 said "Failsafe activated".
        """
        if old == FlightMode.takeoff and new == FlightMode.hold:
            return "takeoff_complete"
        recently_disarmed = time.monotonic() - self._disarmed_wall < 3.0
        if old in self._AFTER_DISARM_FROM and (not self._s.get("armed", False) or recently_disarmed):
            return "after_disarm"
        cm = self._current_mode
        if cm is not None and cm[1] == new and cm[0] >= t_change - 1.0 and cm[2] not in (new, FlightMode.unknown):
            return "failsafe"
        if time.monotonic() - self._failsafe_text_wall < 3.0:
            return "failsafe"
        return None

    def _user_intended(self, new: FlightMode, t_change: float) -> bool:
        """PX4's CURRENT_MODE says the user (a pilot, a ground station) asked for ``new``."""
        cm = self._current_mode
        return cm is not None and cm[1] == new and cm[2] == new and cm[0] >= t_change - 1.0

    def _resolve_pending_mode(self, final: bool) -> bool:
        """Judge the pending mode change; True when it is judged (and reported)."""
        p = self._pending_mode
        if p is None:
            return True
        old, new, t_change, data = p["old"], p["new"], p["t_wall"], p["data"]
        reason = self._px4_reason(old, new, t_change)
        if reason is None and not final and not self._user_intended(new, t_change):
            return False
        self._pending_mode = None
        if reason is not None:
            level = EventLevel.warning if reason == "failsafe" else EventLevel.info
            cm = self._current_mode
            intended = cm[2].value if cm is not None and cm[1] == new else None
            self._emit(
                "mode_changed_by_vehicle",
                f"flight mode {old.value} → {new.value} by PX4 ({reason.replace('_', ' ')})",
                level,
                reason=reason,
                intended=intended,
                **data,
            )
            return True
        self._expect = None
        level = EventLevel.warning if self._s.get("in_air") or self._s.get("armed") else EventLevel.info
        self._emit(
            "mode_changed_externally",
            f"flight mode {old.value} → {new.value} without our command (safety pilot RC or a ground station)",
            level,
            **data,
        )
        return True

    def _on_current_mode(self, custom_mode: int, intended_custom_mode: int) -> None:
        """PX4's CURRENT_MODE (MAVLink 436): the mode and the user's intended mode."""
        mode = decode_custom_mode(custom_mode)
        intended = decode_custom_mode(intended_custom_mode) if intended_custom_mode else FlightMode.unknown
        now = time.monotonic()
        self._current_mode = (now, mode, intended)
        self._mode_seen.append((now, mode))
        if self._pending_mode is not None:
            self._resolve_pending_mode(final=False)
