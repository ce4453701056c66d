"""Whose mode change: ours, PX4's own, or a pilot's or ground station's — a pure judgement.

:class:`ModeJudge` owns everything the judgement keeps: the chain of modes our last mode
command leads to (:class:`Expectation`, the ``CHAIN_*`` tuples), the mode change still being
judged (:class:`PendingChange`), the modes seen lately, PX4's last CURRENT_MODE, PX4's late
COMMAND_ACKs, and when the vehicle last disarmed and PX4 last said "Failsafe". It does no I/O
and reads no clock: every input carries ``now_s`` (wall seconds; the link passes
``time.monotonic()``) and returns a :class:`Judgement` — the verdicts reached
(:class:`ModeVerdict`, which the link reports as events) and, for a change nothing explains
yet, the :class:`PendingChange` to hand back to :meth:`ModeJudge.expire` ``classify_s`` later.

The rules (the conventions are in :mod:`tiltx_mission.vehicle.link`'s docstring, "Whose mode
change?"):

* a new flight mode is **ours** (``mode_changed``) if it is in the chain of our last mode
  command and arrives within ``mode_window_s`` of the command or follows the previous mode of
  the chain;
* it is **PX4's own** (``mode_changed_by_vehicle``, ``reason``): ``takeoff_complete`` (TAKEOFF
  → HOLD), ``after_disarm`` (PX4 leaves LAND / RTL / TAKEOFF for the last mode the user chose
  when it disarms; this beats our chain) or ``failsafe`` (PX4's CURRENT_MODE shows the mode
  with another *intended* mode, or PX4 said "Failsafe activated");
* else it waits up to ``classify_s`` for PX4's word on it (CURRENT_MODE, a failsafe
  STATUSTEXT, the disarm) and is then the safety pilot's or a ground station's
  (``mode_changed_externally``, which clears the chain). A CURRENT_MODE showing that the user
  intended the new mode settles it at once.

Two inputs come from MAVSDK's thread, so that a message that says nothing new does not wake the
event loop (docs/vehicle.md, "What wakes the event loop"): :meth:`ModeJudge.note_flight_mode`
(a heartbeat's mode) and :meth:`ModeJudge.note_current_mode` (PX4's CURRENT_MODE) keep what a
repeat adds — the mode counts as seen (:meth:`ModeJudge.shows`), a repeated CURRENT_MODE is PX4's
latest — and say whether the loop must hear the message (the matching ``on_*`` input): a
heartbeat with another mode than the one before, a CURRENT_MODE with another mode or intended
mode, or any CURRENT_MODE while a change is being judged. A judge fed this way reaches the same
verdicts at the same times as one fed every message (``tests/vehicle/test_mode_judge.py``).

It also answers whether a mode command took (:meth:`ModeJudge.shows`, :meth:`ModeJudge.refusal`:
PX4 main acks DO_SET_MODE twice, and the second ack may refuse).

Piloted flight (``pilot_modes``, the mission's ``vehicle.pilot_modes``): the pilot flies, so a
pilot's change *into* one of those modes is expected — still ``mode_changed_externally`` (it is the
pilot's, and every reader of that kind stays as it was) but at level info with ``data``
``pilot_mode: true``, not a warning. A pilot's change into any other mode is judged as before (a
warning; the supervisor's piloted policy decides what it means).

A new policy of the judgement belongs here, as an input or a constructor argument, with its
fake-clock test in ``tests/vehicle/test_mode_judge.py``.
"""

from __future__ import annotations

import collections
import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, Literal

from tiltx_mission.messages import EventLevel, FlightMode

# Mode chains a command leads to (see the module docstring).
CHAIN_TAKEOFF = (FlightMode.takeoff, FlightMode.hold)
CHAIN_HOLD = (FlightMode.hold,)
CHAIN_LAND = (FlightMode.land,)
CHAIN_RTL = (FlightMode.return_to_launch, FlightMode.land)

VerdictKind = Literal["mode_changed", "mode_changed_by_vehicle", "mode_changed_externally"]
Px4Reason = Literal["takeoff_complete", "after_disarm", "failsafe"]


@dataclass(frozen=True)
class Expectation:
    """The chain of modes our mode command ``command`` leads to, sent at ``t_s``."""

    command: str
    chain: tuple[FlightMode, ...]
    t_s: float


@dataclass(frozen=True)
class PendingChange:
    """A mode change not judged yet, with the vehicle's armed / in-air state when it came."""

    old: FlightMode
    new: FlightMode
    t_s: float
    armed: bool
    in_air: bool


@dataclass(frozen=True)
class ModeVerdict:
    """Whose mode change ``old`` → ``new`` was; ``armed``/``in_air`` as at the change."""

    kind: VerdictKind
    old: FlightMode
    new: FlightMode
    armed: bool
    in_air: bool
    level: EventLevel
    command: str | None = None
    """Ours: the command whose chain it is."""
    reason: Px4Reason | None = None
    """PX4's own: why."""
    intended: FlightMode | None = None
    """PX4's own: the user's intended mode in PX4's CURRENT_MODE for the new mode, if any."""
    pilot_mode: bool = False
    """Someone else's, in piloted flight, into a mode the pilot flies in: expected."""

    @property
    def message(self) -> str:
        change = f"flight mode {self.old.value} → {self.new.value}"
        if self.kind == "mode_changed":
            return f"{change} ({self.command})"
        if self.kind == "mode_changed_by_vehicle":
            return f"{change} by PX4 ({(self.reason or '').replace('_', ' ')})"
        if self.pilot_mode:
            return f"{change} by the pilot (piloted flight: a mode the pilot flies in)"
        return f"{change} without our command (safety pilot RC or a ground station)"

    @property
    def data(self) -> dict[str, Any]:
        """The event's ``data``."""
        change = {"from": self.old.value, "to": self.new.value, "armed": self.armed, "in_air": self.in_air}
        if self.kind == "mode_changed":
            return {"command": self.command, **change}
        if self.kind == "mode_changed_by_vehicle":
            intended = self.intended.value if self.intended is not None else None
            return {"reason": self.reason, "intended": intended, **change}
        return {**change, "pilot_mode": True} if self.pilot_mode else change


@dataclass(frozen=True)
class Judgement:
    """What an input to :class:`ModeJudge` decided."""

    verdicts: tuple[ModeVerdict, ...] = ()
    waiting: PendingChange | None = None
    """A new change nothing explains yet: give it to :meth:`ModeJudge.expire` ``classify_s``
    (wall seconds) later, where it counts as the pilot's unless PX4 explained it meanwhile."""


NOTHING = Judgement()


class ModeJudge:
    """The judgement of flight-mode changes (see the module docstring). Every time is wall
    seconds on one clock the caller chooses (the link: ``time.monotonic()``)."""

    AFTER_DISARM_FROM = frozenset((FlightMode.land, FlightMode.return_to_launch, FlightMode.takeoff))
    """The modes PX4 leaves by itself on disarm (UserModeIntention::onDisarm)."""
    RECENT_S = 3.0
    """A disarm or a failsafe STATUSTEXT this recent explains a mode change."""
    CURRENT_MODE_MATCH_S = 1.0
    """A CURRENT_MODE from up to this long before a change can explain it."""
    ACK_SLACK_S = 0.005
    """A late ack stamped this much before the first ack's return still counts (the two are
    stamped in different threads)."""

    def __init__(
        self,
        *,
        mode_window_s: float = 5.0,
        classify_s: float = 0.6,
        history: int = 64,
        pilot_modes: Iterable[FlightMode] = (),
    ) -> None:
        if not (math.isfinite(mode_window_s) and mode_window_s >= 0):
            raise ValueError(f"mode_window_s must be a non-negative number of seconds, got {mode_window_s!r}")
        if not (math.isfinite(classify_s) and classify_s >= 0):
            raise ValueError(f"classify_s must be a non-negative number of seconds, got {classify_s!r}")
        self.mode_window_s = float(mode_window_s)
        self.classify_s = float(classify_s)
        """How long a mode change we did not command waits for PX4's word on it (CURRENT_MODE,
        a failsafe STATUSTEXT) before it counts as the pilot's or a ground station's."""
        self.pilot_modes = frozenset(FlightMode(m) for m in pilot_modes)
        """Piloted flight: the modes the pilot flies in (a pilot's change into one is expected)."""
        self._mode: FlightMode | None = None
        self._armed: bool | None = None
        self._in_air: bool | None = None
        self._expect: Expectation | None = None
        self._pending: PendingChange | None = None
        self._current_mode: tuple[float, FlightMode, FlightMode] | None = None  # t, mode, intended
        self._seen: collections.deque[tuple[float, FlightMode]] = collections.deque(maxlen=history)
        self._acks: collections.deque[tuple[float, int, int]] = collections.deque(maxlen=history)  # t, cmd, result
        self._disarmed_s = -math.inf
        self._failsafe_text_s = -math.inf
        # written in MAVSDK's thread only (note_*): the last heartbeat mode and CURRENT_MODE
        # noted, and the last repeat of a CURRENT_MODE (t, mode, intended)
        self._noted_mode: FlightMode | None = None
        self._noted_current: tuple[FlightMode, FlightMode] | None = None
        self._current_repeat: tuple[float, FlightMode, FlightMode] | None = None

    # ------------------------------------------------------------------ queries

    @property
    def mode(self) -> FlightMode | None:
        """The last flight mode reported (None before the first)."""
        return self._mode

    @property
    def expected(self) -> Expectation | None:
        """Our last mode command's chain, until a pilot's change or the command's failure clears it."""
        return self._expect

    @property
    def pending(self) -> PendingChange | None:
        """The mode change being judged, if any."""
        return self._pending

    def shows(self, chain: tuple[FlightMode, ...], since_s: float) -> bool:
        """PX4 has shown (a heartbeat's mode or CURRENT_MODE since ``since_s``) the first mode of
        ``chain`` — for a takeoff also HOLD, as a short climb can be over before the next
        heartbeat, but then only once TAKEOFF was seen or the vehicle is in the air."""
        accept = set(chain[:1])
        if chain and chain[0] == FlightMode.takeoff:
            accept.add(FlightMode.hold)
        seen = [m for t, m in list(self._seen) if t >= since_s]
        return any(m in accept for m in seen) and (
            chain[:1] != (FlightMode.takeoff,) or FlightMode.takeoff in seen or bool(self._in_air)
        )

    def refusal(self, command: int | None, since_s: float) -> int | None:
        """PX4's MAV_RESULT when a COMMAND_ACK for ``command`` since ``since_s`` refused it
        (PX4 main's second ack of DO_SET_MODE), else None."""
        for t, cmd, result in list(self._acks):
            if t >= since_s - self.ACK_SLACK_S and cmd == command and result != 0:
                return result
        return None

    # ------------------------------------------------------------------ our commands

    def expect(self, command: str, chain: tuple[FlightMode, ...], now_s: float) -> Expectation:
        """Our mode command ``command`` leading to ``chain`` is being sent now."""
        self._expect = Expectation(command, tuple(chain), now_s)
        return self._expect

    def withdraw(self, command: str, previous: Expectation | None) -> None:
        """``command`` failed: the expectation before it holds again (unless it was the same
        command's)."""
        self._expect = previous if previous is not None and previous.command != command else None

    # ------------------------------------------------------------------ what PX4 says

    def on_flight_mode(self, new: FlightMode, now_s: float) -> Judgement:
        """The flight mode of a heartbeat."""
        self._seen.append((now_s, new))
        old, self._mode = self._mode, new
        if old is None or old == new:
            return NOTHING
        verdicts: list[ModeVerdict] = []
        if self._pending is not None:  # a change still being judged: judge it on what we know
            verdicts += self._resolve(now_s, final=True)
        p = PendingChange(old, new, now_s, bool(self._armed), bool(self._in_air))
        self._pending = p
        if self._px4_reason(p, now_s) == "after_disarm":  # PX4's, whatever we commanded before
            verdicts += self._resolve(now_s, final=True)
            return Judgement(tuple(verdicts))
        self._pending = None
        e = self._expect
        if e is not None and new in e.chain and (now_s - e.t_s <= self.mode_window_s or old in e.chain):
            verdicts.append(
                ModeVerdict("mode_changed", old, new, p.armed, p.in_air, EventLevel.info, command=e.command)
            )
            return Judgement(tuple(verdicts))
        self._pending = p
        verdicts += self._resolve(now_s, final=False)
        return Judgement(tuple(verdicts), p if self._pending is p else None)

    def on_current_mode(self, mode: FlightMode, intended: FlightMode, now_s: float) -> Judgement:
        """PX4's CURRENT_MODE: the mode and the user's intended mode (``unknown`` if none)."""
        self._current_mode = (now_s, mode, intended)
        self._seen.append((now_s, mode))
        return self._settle(now_s)

    def on_armed(self, armed: bool, now_s: float) -> Judgement:
        """The armed state (every report)."""
        old, self._armed = self._armed, bool(armed)
        if old is None or old == armed or armed:
            return NOTHING
        self._disarmed_s = now_s
        return self._settle(now_s)

    def on_in_air(self, in_air: bool) -> None:
        """The in-air state (every report)."""
        self._in_air = bool(in_air)

    def on_status_text(self, text: str, now_s: float) -> Judgement:
        """PX4's STATUSTEXT: "Failsafe activated" (not a warning about one) explains a change."""
        low = text.lower()
        if "failsafe" not in low or "warning" in low:
            return NOTHING
        self._failsafe_text_s = now_s
        return self._settle(now_s)

    def on_command_ack(self, command: int, result: int, now_s: float) -> None:
        """A COMMAND_ACK PX4 sent (every one: PX4 main's second ack of DO_SET_MODE may refuse).
        May come from MAVSDK's thread: it only appends."""
        self._acks.append((now_s, int(command), int(result)))

    # ------------------------------------------------------------------ from MAVSDK's thread

    def note_flight_mode(self, mode: FlightMode, now_s: float) -> bool:
        """A heartbeat's mode, in MAVSDK's thread, before the loop hears of it: True when the
        loop must hear it (:meth:`on_flight_mode`) — the first heartbeat, or another mode than
        the heartbeat before. A repeat changes nothing but what PX4 has shown (:meth:`shows`),
        kept here (an append)."""
        if mode == self._noted_mode:
            self._seen.append((now_s, mode))
            return False
        self._noted_mode = mode
        return True

    def note_current_mode(self, mode: FlightMode, intended: FlightMode, now_s: float) -> bool:
        """PX4's CURRENT_MODE, in MAVSDK's thread, before the loop hears of it: True when the
        loop must hear it (:meth:`on_current_mode`) — another mode or intended mode than the
        CURRENT_MODE before, or any while a change is being judged (a fresh CURRENT_MODE may
        settle it). A repeat is kept here (PX4's latest CURRENT_MODE, and the mode as seen)
        before the judge is asked, so a change that comes meanwhile is judged on it."""
        key = (mode, intended)
        if key != self._noted_current:
            self._noted_current = key
            return True
        self._current_repeat = (now_s, mode, intended)
        self._seen.append((now_s, mode))
        return self._pending is not None

    def _current(self) -> tuple[float, FlightMode, FlightMode] | None:
        """PX4's latest CURRENT_MODE: the last one the loop heard, or a later repeat of it."""
        cm, rep = self._current_mode, self._current_repeat
        if cm is not None and rep is not None and rep[0] > cm[0] and rep[1:] == cm[1:]:
            return rep
        return cm

    def expire(self, change: PendingChange, now_s: float) -> Judgement:
        """``classify_s`` after ``change`` came: judge it on what we know, if it is still pending."""
        if self._pending is not change:
            return NOTHING
        return Judgement(tuple(self._resolve(now_s, final=True)))

    # ------------------------------------------------------------------ the judgement

    def _settle(self, now_s: float) -> Judgement:
        if self._pending is None:
            return NOTHING
        return Judgement(tuple(self._resolve(now_s, final=False)))

    def _px4_reason(self, p: PendingChange, now_s: float) -> Px4Reason | None:
        """Why PX4 changed the mode by itself, or None if nothing says it did (yet).

        * ``takeoff_complete``: TAKEOFF → HOLD (commander, when the takeoff is done);
        * ``after_disarm``: on disarm PX4 returns from LAND / RTL / TAKEOFF to the last mode the
          user chose that allows arming (UserModeIntention::onDisarm);
        * ``failsafe``: PX4's CURRENT_MODE shows the new mode with another intended mode (the
          failsafe state machine chose it, the user did not), or PX4 said "Failsafe activated".
        """
        old, new = p.old, p.new
        if old == FlightMode.takeoff and new == FlightMode.hold:
            return "takeoff_complete"
        if old in self.AFTER_DISARM_FROM and (not self._armed or now_s - self._disarmed_s < self.RECENT_S):
            return "after_disarm"
        cm = self._current()
        if (
            cm is not None
            and cm[1] == new
            and cm[0] >= p.t_s - self.CURRENT_MODE_MATCH_S
            and cm[2] not in (new, FlightMode.unknown)
        ):
            return "failsafe"
        if now_s - self._failsafe_text_s < self.RECENT_S:
            return "failsafe"
        return None

    def _user_intended(self, p: PendingChange) -> bool:
        """PX4's CURRENT_MODE says the user (a pilot, a ground station) asked for the new mode."""
        cm = self._current()
        return cm is not None and cm[1] == p.new and cm[2] == p.new and cm[0] >= p.t_s - self.CURRENT_MODE_MATCH_S

    def _resolve(self, now_s: float, *, final: bool) -> list[ModeVerdict]:
        """Judge the pending change: PX4's if something says so; else, when ``final`` or PX4
        says the user intended it, the pilot's. Not yet: []."""
        p = self._pending
        if p is None:
            return []
        reason = self._px4_reason(p, now_s)
        if reason is None and not final and not self._user_intended(p):
            return []
        self._pending = None
        if reason is not None:
            cm = self._current()
            return [
                ModeVerdict(
                    "mode_changed_by_vehicle",
                    p.old,
                    p.new,
                    p.armed,
                    p.in_air,
                    EventLevel.warning if reason == "failsafe" else EventLevel.info,
                    reason=reason,
                    intended=cm[2] if cm is not None and cm[1] == p.new else None,
                )
            ]
        self._expect = None
        expected = p.new in self.pilot_modes
        level = EventLevel.warning if (self._in_air or self._armed) and not expected else EventLevel.info
        return [ModeVerdict("mode_changed_externally", p.old, p.new, p.armed, p.in_air, level, pilot_mode=expected)]
