"""Tracking judgement: how far each servo is from where it should be, and when that stops a batch.

The reference is the goal the servos have had a period to reach (``_tracking_reference``:
normally the previous tick's goal; after a tick that came early, the one before it). Under
``--time-scale X`` (simulators only) a servo is also judged against where a healthy servo could
be (:class:`_Follower`), and after a bus watchdog trip (the host held up for longer than the
watchdog) against every angle it could have stopped at since the previous read
(``_scaled_tracking_error``); the smaller error counts. ``_stop_check`` is the predicate the bus
thread runs after each cycle of a batch, to end the batch at once when a reading needs acting on.
The tick that takes the readings in and raises the tracking fault is in
:mod:`~tiltx_mission.manipulator.streaming`."""

from __future__ import annotations

import collections
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from tiltx_mission.manipulator.core import ControllerCore
from tiltx_mission.servo.bus import ServoReading


class _Follower:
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


class TrackingJudge(ControllerCore):
    """The controller's tracking judgement (see the module docstring)."""

    def _stop_check(
        self, refs: list[np.ndarray], refs2: list[np.ndarray], replies: list[float]
    ) -> Callable[[int, dict[int, ServoReading]], bool]:
        """For the bus thread: end the stream after a cycle whose readings the controller must act
        on at once — a hardware error or alert, torque off, a tripped watchdog, or a servo farther
        from the previous goal than the tracking limit (the tick's own check decides; this only
        makes sure it comes right after that cycle). Under ``--time-scale`` a servo between the
        previous goal and the one before it is not stopped for: a late goal may still be on its
        way there. Also notes when each cycle's reply came in (``replies``, monotonic)."""
        ids, limit = self.ids, self.tracking_limit_rad
        scaled = self.scaled_tracking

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
                    if lo - x > limit or x - hi > limit:
                        return True
                elif abs(ref[j] - x) > limit:
                    return True
            return False

        return stop_after

    def _scaled_tracking_error(
        self, readings: dict[int, ServoReading], replied: float | None, ref_err: np.ndarray, tripped: bool = False
    ) -> np.ndarray:
        """Under ``--time-scale``: the smaller of the error against the previous goal and the
        distance from where healthy servos could be (``_Follower``) at the read's time.

        ``tripped``: the read shows a servo whose bus watchdog tripped (the host was quiet for
        longer than the watchdog: a loaded machine held the process up). That servo stopped at
        the trip, at some moment since the previous read, and took no goal after it (the bus
        re-arms it before the next write), so it is judged against every angle a healthy servo
        could have had since that read, not against a goal it was not allowed to follow — one
        tick of motion, X times more under ``--time-scale X``, than at scale 1, where the same
        stall costs a tenth of the limit. The follower then starts again from the angles read."""
        assert self._meas_motors is not None
        at_monotonic = getattr(self.clock, "at_monotonic", None)
        t_req_m = next(iter(readings.values())).t_s
        if at_monotonic is None:
            return ref_err
        t_req = float(at_monotonic(t_req_m))
        t_rx = float(at_monotonic(replied)) if replied is not None else t_req
        last_read, self._last_read_t = self._last_read_t, t_req
        if self._follower_stale or not self._follower.ready:
            err = ref_err
            if tripped and self._follower.ready and last_read is not None:
                self._follower.replied(t_rx)
                err = np.minimum(ref_err, self._follower.distance(self._meas_motors, last_read, t_rx))
            self._follower.reset(t_req, self._meas_motors, self._cmd_motors)
            self._follower_stale = False
            return np.asarray(err)
        self._follower.replied(t_rx)
        return np.asarray(np.minimum(ref_err, self._follower.distance(self._meas_motors, t_req, t_rx)))

    def _tracking_reference(self, t_read: float) -> np.ndarray:
        """The goal the servos have had a period to reach by ``t_read``: the newest goal written at
        least 3/4 of a period before (normally the previous tick's; after a tick that came early —
        a segment's end, a preempting retract — the one before it), else the oldest one kept."""
        assert self._cmd_motors is not None
        if not self._goal_history:
            return self._cmd_motors
        for t, motors in reversed(self._goal_history):
            if t_read - t >= 0.75 * self.period_s:
                return motors
        return self._goal_history[0][1]
