"""Tracking judgement: how far each servo is from where it should be, and when that stops a batch.

:class:`TrackingJudge` owns what the judgement remembers between readings: the goals that went
out (the reference: the goal the servos have had a period to reach, :func:`tracking_reference`:
normally the previous tick's goal; after a tick that came early, the one before it) and, under
``--time-scale X`` (simulators only), the :class:`Follower` — where healthy servos could be — and
whether it is stale (after a bus watchdog trip or a reading that failed, it starts again from the
angles read). The smaller of the error against the reference and the distance from the follower
counts; after a watchdog trip (the host held up for longer than the watchdog) a servo is judged
against every angle it could have stopped at since the previous read. At X = 1 only the
reference counts.

The streamer tells the judge what went out (:meth:`~TrackingJudge.wrote`,
:meth:`~TrackingJudge.went_out`) and asks it to judge each reading
(:meth:`~TrackingJudge.error`); the judge does no I/O and changes nothing but its own state.
:func:`stop_check` is the predicate the bus thread runs after each cycle of a batch, to end the
batch at once when a reading needs acting on. The tick that takes the readings in and raises the
tracking fault is :class:`~tiltx_mission.manipulator.streaming.Streamer`'s."""

from __future__ import annotations

import collections
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from tiltx_mission.servo.bus import ServoReading


class Follower:
    """Where healthy servos can be, under ``--time-scale X`` (the tracking reference there).

    An ideal servo heads for its goal at its speed cap from the moment the goal is written (the
    emulator's servo with Profile Acceleration 0 does exactly that). The servos' own time is not
    the host's: a goal takes effect when the emulator's thread takes the packet in, some time
    between the host's write and the reply to the read after it, and the state is sampled
    between the read's request and its reply. So a healthy servo's motor angle, at the read of
    tick k, is this follower's at some time of the window [request − lag, reply], lag the
    longest write → reply of the goals since (a uniform lag shifts the whole follower in
    time). The host's own records are late too: a write's time is taken after the write call,
    and the emulator's thread may have taken the packet in before it (the GIL), so a goal may
    have taken effect as early as the moment the previous reply was in hand ("lead"): the window
    runs to reply + lead. Each motor's follower is monotone between two writes, so its range
    over the window is spanned by the window's ends and the writes inside it. Times are clock
    (mission) seconds.
    """

    def __init__(self, vmax_rad_s: np.ndarray, keep: int = 8) -> None:
        self.vmax = vmax_rad_s
        self._writes: collections.deque[list[Any]] = collections.deque(maxlen=keep)
        """[t written, angles then, goal, write → reply lag, previous reply → write lead] per
        write, oldest first."""

    def reset(self, t: float, motors: np.ndarray, goal: np.ndarray | None = None) -> None:
        """The servos are at ``motors`` at ``t``, heading for ``goal`` (default: nowhere)."""
        self._writes.clear()
        self._writes.append([t, motors.copy(), (motors if goal is None else goal).copy(), 0.0, 0.0])

    @property
    def ready(self) -> bool:
        return bool(self._writes)

    def at(self, t: float) -> np.ndarray:
        w = self._writes
        k = len(w) - 1
        while k > 0 and w[k][0] > t:
            k -= 1
        t_w, pos, goal = w[k][0], w[k][1], w[k][2]
        reach = self.vmax * max(0.0, t - t_w)
        return np.asarray(pos + np.clip(goal - pos, -reach, reach))

    def write(self, t: float, goal: np.ndarray, lead: float = 0.0) -> None:
        if self._writes and t < self._writes[-1][0]:
            t = self._writes[-1][0]
        self._writes.append([t, self.at(t), goal.copy(), 0.0, max(0.0, lead)])

    def replied(self, t_reply: float) -> None:
        """The reply of the read after the newest write came in at ``t_reply``."""
        if self._writes:
            last = self._writes[-1]
            last[3] = max(last[3], t_reply - last[0])

    def distance(self, measured: np.ndarray, t_request: float, t_reply: float) -> np.ndarray:
        """Per motor: how far ``measured`` is outside every angle a healthy servo could have had
        when it was sampled, between ``t_request`` and ``t_reply`` (0 inside)."""
        recent = list(self._writes)[-3:]
        lag, lead = max(w[3] for w in recent), max(w[4] for w in recent)
        t0, t1 = t_request - lag, max(t_reply, t_request) + lead
        pts = [self.at(t0), self.at(t1)] + [w[1] for w in self._writes if t0 < w[0] < t1]
        arr = np.array(pts)
        lo, hi = arr.min(axis=0), arr.max(axis=0)
        return np.asarray(np.maximum(lo - measured, 0.0) + np.maximum(measured - hi, 0.0))


def tracking_reference(
    history: collections.deque[tuple[float, np.ndarray]], t_read: float, period_s: float, fallback: np.ndarray
) -> np.ndarray:
    """The goal the servos have had a period to reach by ``t_read``: the newest of ``history``
    ((clock time written, motor goals), oldest first) written at least 3/4 of a period before
    (normally the previous tick's; after a tick that came early — a segment's end, a preempting
    retract — the one before it), else the oldest one kept; ``fallback`` when there is none."""
    if not history:
        return fallback
    for t, motors in reversed(history):
        if t_read - t >= 0.75 * period_s:
            return motors
    return history[0][1]


def stop_check(
    ids: tuple[int, ...],
    limit_rad: float,
    scaled: bool,
    refs: list[np.ndarray],
    refs2: list[np.ndarray],
    replies: list[float],
) -> Callable[[int, dict[int, ServoReading]], bool]:
    """For the bus thread: end the stream after a cycle whose readings the controller must act
    on at once — a hardware error or alert, torque off, a tripped watchdog, or a servo farther
    from the previous goal (``refs[k]``, bus angles) than the tracking limit (the tick's own check
    decides; this only makes sure it comes right after that cycle). Under ``--time-scale``
    (``scaled``) a servo between the previous goal and the one before it (``refs2[k]``) is not
    stopped for: a late goal may still be on its way there. Also notes when each cycle's reply
    came in (``replies``, monotonic)."""

    def stop_after(k: int, readings: dict[int, ServoReading]) -> bool:
        replies.append(time.monotonic())
        ref, ref2 = refs[k], refs2[k]
        for j, i in enumerate(ids):
            r = readings.get(i)
            if r is None or r.hardware_error or r.alert or r.torque_enabled is False or r.watchdog_tripped:
                return True
            x = r.position_rad
            if scaled:
                lo, hi = min(ref[j], ref2[j]), max(ref[j], ref2[j])
                if lo - x > limit_rad or x - hi > limit_rad:
                    return True
            elif abs(ref[j] - x) > limit_rad:
                return True
        return False

    return stop_after


class TrackingJudge:
    """The tracking judgement and what it remembers (see the module docstring).

    ``limit_rad``: the profile's tracking limit, as written, at every time scale; ``scaled``:
    the clock runs at a scale other than 1 (then the follower counts too); ``vmax_rad_s``: each
    motor's speed for the follower; ``at_monotonic``: the clock's map from ``time.monotonic()``
    to clock time (None when the clock has none: then only the reference counts)."""

    def __init__(
        self,
        ids: tuple[int, ...],
        limit_rad: float,
        period_s: float,
        vmax_rad_s: np.ndarray,
        *,
        scaled: bool,
        at_monotonic: Callable[[float], float] | None,
    ) -> None:
        self.ids = ids
        self.limit_rad = float(limit_rad)
        self.period_s = float(period_s)
        self.scaled = bool(scaled)
        self._at_monotonic = at_monotonic
        self._follower = Follower(vmax_rad_s)
        self._stale = True  # reset to the measured angles at the next good reading
        self._last_read_t: float | None = None  # clock time of the last state read judged by the follower
        self._history: collections.deque[tuple[float, np.ndarray]] = collections.deque(maxlen=4)
        """(clock time written, motor goals) of the last ticks, for the tracking reference."""

    def restart(self, heading: tuple[float, np.ndarray, np.ndarray] | None = None) -> None:
        """Forget the goals that went out and follow from the next reading (at activation; when
        the commanded state is reset to the measured one).

        ``heading``: (clock time of a reading, the motor angles read, the goals the servos had
        then). The commanded state is reset to a reading while the goals last written were not
        reached (after a tracking fault): until the next goals go out, a servo that moves again
        heads for those. Under a time scale the follower starts from that reading, heading there,
        so a servo freed after the fault is judged by how far it could have run toward its old
        goal before the new one came (the time between the reading and the next write is load —
        X times more motion under ``--time-scale X``), not against the new goal alone."""
        self._history.clear()
        if heading is not None and self.scaled:
            t, motors, goals = heading
            self._follower.reset(t, motors, goals)
            self._stale = False
        else:
            self._stale = True

    def stop_check(
        self, refs: list[np.ndarray], refs2: list[np.ndarray], replies: list[float]
    ) -> Callable[[int, dict[int, ServoReading]], bool]:
        """:func:`stop_check` with this judge's servos, limit and scale."""
        return stop_check(self.ids, self.limit_rad, self.scaled, refs, refs2, replies)

    def wrote(self, t_written: float, motors: np.ndarray, before_m: float | None) -> None:
        """A tick's goals (``motors``, axis frame) went out at clock time ``t_written``;
        ``before_m``: when the reply before that write came in (monotonic), if known."""
        if self.scaled and not self._stale:
            at = self._at_monotonic
            lead = t_written - float(at(before_m)) if at is not None and before_m else 0.0
            self._follower.write(t_written, motors, lead)

    def went_out(self, t_written: float, motors: np.ndarray) -> None:
        """A tick went out (its goals written or its reading taken): its goals are a reference."""
        self._history.append((t_written, motors))

    def tripped(self, readings: dict[int, ServoReading]) -> bool:
        """Under a time scale: does the reading show a tripped bus watchdog? Then the servos
        stopped at the trip, and the follower starts again from what is read."""
        if self.scaled and any(r.watchdog_tripped for r in readings.values()):
            self._stale = True
            return True
        return False

    def lost(self) -> None:
        """A reading could not be judged (a servo missing or in error): follow from the next one."""
        self._stale = True

    def error(
        self,
        readings: dict[int, ServoReading],
        measured: np.ndarray,
        commanded: np.ndarray,
        t_written: float,
        replied: float | None,
        tripped: bool,
    ) -> np.ndarray:
        """Per motor, the tracking error (rad) of a good reading whose motor angles are
        ``measured``, of the tick whose goals (``commanded``, axis frame) went out at
        ``t_written``; ``replied``: when its reply came in (monotonic), if known."""
        abs_err = np.abs(tracking_reference(self._history, t_written, self.period_s, commanded) - measured)
        if self.scaled:
            abs_err = self._scaled_error(readings, measured, commanded, replied, abs_err, tripped)
        return abs_err

    def _scaled_error(
        self,
        readings: dict[int, ServoReading],
        measured: np.ndarray,
        commanded: np.ndarray,
        replied: float | None,
        ref_err: np.ndarray,
        tripped: bool,
    ) -> np.ndarray:
        """Under ``--time-scale``: the smaller of the error against the previous goal and the
        distance from where healthy servos could be (:class:`Follower`) at the read's time.

        ``tripped``: the read shows a servo whose bus watchdog tripped (the host was quiet for
        longer than the watchdog: a loaded machine held the process up). That servo stopped at
        the trip, at some moment since the previous read, and took no goal after it (the bus
        re-arms it before the next write), so it is judged against every angle a healthy servo
        could have had since that read, not against a goal it was not allowed to follow — one
        tick of motion, X times more under ``--time-scale X``, than at scale 1, where the same
        stall costs a tenth of the limit. The follower then starts again from the angles read."""
        at_monotonic = self._at_monotonic
        t_req_m = next(iter(readings.values())).t_s
        if at_monotonic is None:
            return ref_err
        t_req = float(at_monotonic(t_req_m))
        t_rx = float(at_monotonic(replied)) if replied is not None else t_req
        last_read, self._last_read_t = self._last_read_t, t_req
        if self._stale or not self._follower.ready:
            err = ref_err
            if tripped and self._follower.ready and last_read is not None:
                self._follower.replied(t_rx)
                err = np.minimum(ref_err, self._follower.distance(measured, last_read, t_rx))
            self._follower.reset(t_req, measured, commanded)
            self._stale = False
            return np.asarray(err)
        self._follower.replied(t_rx)
        return np.asarray(np.minimum(ref_err, self._follower.distance(measured, t_req, t_rx)))
