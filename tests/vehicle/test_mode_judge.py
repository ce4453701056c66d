"""ModeJudge: whose mode change, pure, on a fake clock.

Every case the link distinguishes: our command's chain (within the mode window, or following
the chain's previous mode), PX4's own changes (takeoff complete, after disarm — also when the
armed state comes late, or was re-armed just now — and its failsafes by CURRENT_MODE or
STATUSTEXT), a pilot's change (after ``classify_s``, or at once when CURRENT_MODE says the user
intended it), late acks, and whether PX4 shows a commanded mode."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tiltx_mission.clock import FakeClock
from tiltx_mission.messages import EventLevel, FlightMode
from tiltx_mission.vehicle.mode_judge import (
    CHAIN_HOLD,
    CHAIN_LAND,
    CHAIN_RTL,
    CHAIN_TAKEOFF,
    Judgement,
    ModeJudge,
    ModeVerdict,
    PendingChange,
)

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute

M = FlightMode
MAV_CMD_DO_SET_MODE = 176


class Link:
    """Feeds a :class:`ModeJudge` as the vehicle link does, on a :class:`FakeClock`: collects
    the verdicts and, like the link's loop timer, hands each waiting change back to
    :meth:`ModeJudge.expire` ``classify_s`` after it came."""

    def __init__(self, **kwargs: float) -> None:
        self.clock = FakeClock(1000.0)
        self.judge = ModeJudge(**kwargs)
        self.verdicts: list[ModeVerdict] = []
        self._timers: list[tuple[float, PendingChange]] = []

    def _take(self, j: Judgement) -> list[ModeVerdict]:
        self.verdicts += j.verdicts
        if j.waiting is not None:
            self._timers.append((j.waiting.t_s + self.judge.classify_s, j.waiting))
        return list(j.verdicts)

    @property
    def now(self) -> float:
        return self.clock.now()

    def after(self, s: float) -> list[ModeVerdict]:
        """Let ``s`` seconds pass, firing the expiry timers due meanwhile at their time."""
        end, out = self.now + s, []
        while True:
            due = sorted((t, i) for i, (t, _) in enumerate(self._timers) if t <= end)
            if not due:
                break
            t, i = due[0]
            _, p = self._timers.pop(i)
            self.clock.t = t
            out += self._take(self.judge.expire(p, t))
        self.clock.t = end
        return out

    def mode(self, m: FlightMode) -> list[ModeVerdict]:
        return self._take(self.judge.on_flight_mode(m, self.now))

    def current(self, m: FlightMode, intended: FlightMode) -> list[ModeVerdict]:
        return self._take(self.judge.on_current_mode(m, intended, self.now))

    def armed(self, a: bool) -> list[ModeVerdict]:
        return self._take(self.judge.on_armed(a, self.now))

    def in_air(self, a: bool) -> None:
        self.judge.on_in_air(a)

    def text(self, t: str) -> list[ModeVerdict]:
        return self._take(self.judge.on_status_text(t, self.now))

    def command(self, name: str, chain: tuple[FlightMode, ...]) -> None:
        self.judge.expect(name, chain, self.now)

    @property
    def waiting(self) -> bool:
        return self.judge.pending is not None

    def feed(self, kind: object, *args: object) -> None:
        """One step of a generated sequence (see ``step`` below)."""
        if kind == "mode":
            self.mode(args[0])  # type: ignore[arg-type]
        elif kind == "current":
            self.current(args[0], args[1])  # type: ignore[arg-type]
        elif kind == "armed":
            self.armed(bool(args[0]))
        elif kind == "in_air":
            self.in_air(bool(args[0]))
        elif kind == "text":
            self.text(str(args[0]))
        elif kind == "command":
            self.command(str(args[0]), CHAINS[str(args[0])])
        elif kind == "after":
            self.after(float(args[0]))  # type: ignore[arg-type]


def flying(**kwargs: float) -> Link:
    link = Link(**kwargs)
    link.armed(True)
    link.in_air(True)
    link.mode(M.hold)
    return link


def on_ground(**kwargs: float) -> Link:
    link = Link(**kwargs)
    link.armed(False)
    link.in_air(False)
    link.mode(M.hold)
    return link


def kinds(vs: list[ModeVerdict]) -> list[str]:
    return [v.kind for v in vs]


# ---------------------------------------------------------------------- our commands


def test_the_first_mode_and_a_repeated_mode_are_no_change() -> None:
    link = Link()
    assert link.mode(M.posctl) == [] and link.mode(M.posctl) == []
    assert link.judge.mode == M.posctl and not link.waiting
    assert link.after(5.0) == []


def test_our_takeoff_chain_is_ours_within_the_window_and_then_its_next_mode_at_any_time() -> None:
    link = on_ground()
    link.armed(True)
    link.command("takeoff", CHAIN_TAKEOFF)
    link.after(0.4)
    [v] = link.mode(M.takeoff)
    assert v.kind == "mode_changed" and v.command == "takeoff" and v.level == EventLevel.info
    assert v.message == "flight mode HOLD → TAKEOFF (takeoff)"
    assert v.data == {"command": "takeoff", "from": "HOLD", "to": "TAKEOFF", "armed": True, "in_air": False}
    link.in_air(True)
    link.after(30.0)  # long past the window: HOLD follows TAKEOFF of the chain
    [v] = link.mode(M.hold)
    assert (v.kind, v.command, v.old, v.new) == ("mode_changed", "takeoff", M.takeoff, M.hold)
    assert v.in_air


def test_the_mode_window_is_inclusive_and_a_late_first_mode_of_the_chain_is_not_ours() -> None:
    link = flying(mode_window_s=5.0)
    link.mode(M.posctl)
    link.after(1.0)  # (the pilot's POSCTL was judged meanwhile)
    link.verdicts.clear()
    link.command("hold", CHAIN_HOLD)
    link.after(5.0)
    assert kinds(link.mode(M.hold)) == ["mode_changed"]  # exactly at the window's end

    late = flying(mode_window_s=5.0)
    late.mode(M.posctl)
    late.after(1.0)
    late.verdicts.clear()
    late.command("hold", CHAIN_HOLD)
    late.after(5.01)
    assert late.mode(M.hold) == [] and late.waiting  # POSCTL is not in the chain: not ours
    assert kinds(late.after(0.6)) == ["mode_changed_externally"]


def test_rtl_then_land_are_ours_and_a_mode_outside_the_chain_is_not() -> None:
    link = flying()
    link.command("return_to_launch", CHAIN_RTL)
    link.after(0.5)
    assert kinds(link.mode(M.return_to_launch)) == ["mode_changed"]
    link.after(60.0)
    [v] = link.mode(M.land)
    assert (v.kind, v.command) == ("mode_changed", "return_to_launch")
    link.command("land", CHAIN_LAND)
    link.after(0.5)
    assert link.mode(M.posctl) == [] and link.waiting  # within the window, but not the chain's


def test_a_failed_command_gives_back_the_chain_before_it() -> None:
    judge = ModeJudge()
    assert judge.expected is None
    hold = judge.expect("hold", CHAIN_HOLD, 1.0)
    assert judge.expected == hold and hold.chain == CHAIN_HOLD and hold.t_s == 1.0
    judge.expect("land", CHAIN_LAND, 2.0)
    judge.withdraw("land", hold)
    assert judge.expected == hold
    judge.expect("hold", CHAIN_HOLD, 3.0)
    judge.withdraw("hold", hold)  # the same command failed again: no chain
    assert judge.expected is None
    judge.withdraw("land", None)
    assert judge.expected is None


# ---------------------------------------------------------------------- PX4's own


def test_takeoff_to_hold_without_our_chain_is_px4s_takeoff_complete() -> None:
    link = on_ground()
    link.armed(True)
    assert link.mode(M.takeoff) == []  # a ground station's takeoff: not ours, not PX4's own
    assert kinds(link.after(0.6)) == ["mode_changed_externally"]
    link.in_air(True)
    link.after(8.0)
    [v] = link.mode(M.hold)
    assert (v.kind, v.reason, v.level, v.intended) == (
        "mode_changed_by_vehicle",
        "takeoff_complete",
        EventLevel.info,
        None,
    )
    assert v.message == "flight mode TAKEOFF → HOLD by PX4 (takeoff complete)"
    assert v.data == {
        "reason": "takeoff_complete",
        "intended": None,
        "from": "TAKEOFF",
        "to": "HOLD",
        "armed": True,
        "in_air": True,
    }


def test_after_disarm_px4s_return_to_the_users_mode_beats_our_chain() -> None:
    link = Link()
    link.armed(False)  # landed and disarmed, still in LAND
    link.in_air(False)
    link.mode(M.land)
    link.command("hold", CHAIN_HOLD)  # our chain would take HOLD
    link.after(0.1)
    [v] = link.mode(M.hold)
    assert (v.kind, v.reason, v.old) == ("mode_changed_by_vehicle", "after_disarm", M.land)
    assert not v.armed and v.level == EventLevel.info


@pytest.mark.parametrize("old", [M.land, M.return_to_launch, M.takeoff])
def test_after_disarm_when_the_armed_state_comes_after_the_mode(old: FlightMode) -> None:
    """PX4's armed state comes with its heartbeat, up to a second late: the disarm settles it."""
    link = flying()
    link.mode(old)
    link.after(1.0)
    link.verdicts.clear()
    assert link.mode(M.posctl) == [] and link.waiting
    link.after(0.3)
    [v] = link.armed(False)
    assert (v.kind, v.reason) == ("mode_changed_by_vehicle", "after_disarm")
    assert v.armed  # as it was when the change came
    assert link.after(5.0) == []  # judged once


def test_a_mode_change_from_land_up_to_3_s_after_a_disarm_is_after_disarm_even_if_rearmed() -> None:
    for dt, expected in ((2.9, "mode_changed_by_vehicle"), (3.1, "mode_changed_externally")):
        link = flying()
        link.mode(M.land)
        link.after(1.0)
        link.armed(False)
        link.armed(True)  # armed again at once
        link.verdicts.clear()
        link.after(dt)
        link.mode(M.hold)
        link.after(0.6)
        assert kinds(link.verdicts) == [expected], dt


def test_the_first_armed_report_is_not_a_disarm() -> None:
    link = Link()
    link.armed(False)  # the first report: the vehicle was never armed here
    link.armed(True)
    link.in_air(True)
    link.mode(M.land)
    link.after(1.0)
    assert link.mode(M.hold) == [] and link.waiting  # not "after disarm"
    assert kinds(link.after(0.6)) == ["mode_changed_externally"]


def test_leaving_another_mode_on_the_ground_is_not_after_disarm() -> None:
    link = on_ground()
    link.mode(M.posctl)
    assert link.waiting
    [v] = link.after(0.6)
    assert v.kind == "mode_changed_externally" and v.level == EventLevel.info  # disarmed, on the ground


def test_px4s_failsafe_by_current_mode_after_the_heartbeat() -> None:
    link = flying()
    assert link.mode(M.return_to_launch) == [] and link.waiting
    link.after(0.1)
    [v] = link.current(M.return_to_launch, M.hold)  # the user's intended mode stays HOLD
    assert (v.kind, v.reason, v.intended, v.level) == (
        "mode_changed_by_vehicle",
        "failsafe",
        M.hold,
        EventLevel.warning,
    )
    assert v.data["intended"] == "HOLD" and v.message == "flight mode HOLD → RETURN_TO_LAUNCH by PX4 (failsafe)"
    assert link.after(1.0) == []  # the expiry finds it judged


def test_px4s_failsafe_by_a_current_mode_up_to_1_s_before_the_heartbeat() -> None:
    link = flying()
    link.current(M.hold, M.hold)
    link.after(0.5)
    link.current(M.land, M.hold)
    link.after(0.9)
    [v] = link.mode(M.land)  # judged at once
    assert (v.kind, v.reason) == ("mode_changed_by_vehicle", "failsafe") and not link.waiting

    stale = flying()
    stale.current(M.land, M.hold)
    stale.after(1.1)
    assert stale.mode(M.land) == []  # that CURRENT_MODE is too old to explain this change
    assert kinds(stale.after(0.6)) == ["mode_changed_externally"]


def test_current_mode_without_an_intended_mode_explains_nothing() -> None:
    link = flying()
    link.mode(M.land)
    assert link.current(M.land, M.unknown) == [] and link.waiting
    assert kinds(link.after(0.6)) == ["mode_changed_externally"]


def test_px4s_failsafe_by_statustext_before_or_after_the_change() -> None:
    before = flying()
    before.text("Failsafe activated: no RC")
    before.after(2.9)
    [v] = before.mode(M.return_to_launch)
    assert (v.kind, v.reason, v.intended) == ("mode_changed_by_vehicle", "failsafe", None)

    after = flying()
    assert after.mode(M.land) == []
    after.after(0.2)
    [v] = after.text("Failsafe activated")
    assert (v.kind, v.reason) == ("mode_changed_by_vehicle", "failsafe")

    old = flying()
    old.text("Failsafe activated")
    old.after(3.1)
    old.mode(M.land)
    assert kinds(old.after(0.6)) == ["mode_changed_externally"]


def test_a_failsafe_warning_text_explains_nothing() -> None:
    link = flying()
    link.mode(M.posctl)
    assert link.text("Failsafe warning: low battery") == [] and link.text("Takeoff detected") == []
    assert kinds(link.after(0.6)) == ["mode_changed_externally"]


# ---------------------------------------------------------------------- a pilot's change


def test_a_pilots_change_waits_classify_s_then_is_external_and_clears_our_chain() -> None:
    link = flying(classify_s=0.6)
    link.command("hold", CHAIN_HOLD)
    link.after(0.2)
    assert kinds(link.mode(M.posctl)) == []
    assert link.after(0.5) == []
    [v] = link.after(0.2)
    assert v.kind == "mode_changed_externally" and v.level == EventLevel.warning
    assert v.message == "flight mode HOLD → POSCTL without our command (safety pilot RC or a ground station)"
    assert v.data == {"from": "HOLD", "to": "POSCTL", "armed": True, "in_air": True}
    assert link.judge.expected is None
    link.after(0.5)  # still within hold's window, but the pilot has the vehicle
    assert link.mode(M.hold) == [] and link.waiting


def test_a_current_mode_with_the_users_intention_settles_a_pilots_change_at_once() -> None:
    link = flying()
    link.mode(M.posctl)
    link.after(0.1)
    [v] = link.current(M.posctl, M.posctl)
    assert v.kind == "mode_changed_externally" and not link.waiting
    assert link.after(1.0) == []
    # and when it came first (up to 1 s before the heartbeat)
    link.current(M.altctl, M.altctl)
    link.after(0.5)
    assert kinds(link.mode(M.altctl)) == ["mode_changed_externally"]


def test_a_second_change_judges_the_first_on_what_is_known() -> None:
    link = flying()
    link.mode(M.posctl)
    link.after(0.2)
    [v] = link.mode(M.altctl)
    assert (v.kind, v.new) == ("mode_changed_externally", M.posctl) and link.waiting
    [w] = link.after(1.0)
    assert (w.kind, w.old, w.new) == ("mode_changed_externally", M.posctl, M.altctl)


def test_the_first_changes_timer_does_not_judge_the_second() -> None:
    link = flying()
    link.mode(M.posctl)
    link.after(0.2)
    assert kinds(link.mode(M.return_to_launch)) == ["mode_changed_externally"]  # POSCTL's
    assert link.after(0.5) == [] and link.waiting  # POSCTL's timer came and went
    [v] = link.current(M.return_to_launch, M.posctl)
    assert (v.kind, v.reason) == ("mode_changed_by_vehicle", "failsafe")


def test_the_level_of_a_pilots_change_is_the_vehicles_state_when_it_is_judged() -> None:
    link = on_ground()
    link.mode(M.posctl)
    link.armed(True)  # armed meanwhile
    [v] = link.after(0.6)
    assert v.level == EventLevel.warning and not v.armed  # the data: as at the change


def piloted(modes: tuple[FlightMode, ...] = (M.posctl,)) -> Link:
    """A link whose judge knows the piloted mission's modes (on the ground, disarmed, HOLD)."""
    link = Link()
    link.judge = ModeJudge(pilot_modes=modes)
    link.armed(False)
    link.in_air(False)
    link.mode(M.hold)
    return link


def test_in_piloted_flight_a_pilots_switch_into_a_pilot_mode_is_expected_not_a_warning() -> None:
    link = piloted()
    link.mode(M.posctl)  # the pilot's switch before arming
    [v] = link.after(0.6)
    assert v.kind == "mode_changed_externally" and v.level == EventLevel.info and v.pilot_mode
    link.armed(True)
    link.in_air(True)
    link.mode(M.stabilized)  # out of the pilot's modes, flying: the warning as ever
    [w] = link.after(0.6)
    assert w.kind == "mode_changed_externally" and w.level == EventLevel.warning and not w.pilot_mode
    assert w.message == "flight mode POSCTL → STABILIZED without our command (safety pilot RC or a ground station)"
    assert w.data == {"from": "POSCTL", "to": "STABILIZED", "armed": True, "in_air": True}
    link.mode(M.posctl)  # back into POSCTL in the air: expected, settled at once by CURRENT_MODE too
    [x] = link.current(M.posctl, M.posctl)
    assert x.kind == "mode_changed_externally" and x.level == EventLevel.info and x.pilot_mode
    assert x.message == "flight mode STABILIZED → POSCTL by the pilot (piloted flight: a mode the pilot flies in)"
    assert x.data == {"from": "STABILIZED", "to": "POSCTL", "armed": True, "in_air": True, "pilot_mode": True}


def test_in_piloted_flight_px4s_own_change_into_a_pilot_mode_is_still_px4s() -> None:
    link = piloted((M.posctl, M.hold))
    link.armed(True)
    link.in_air(True)
    link.mode(M.posctl)
    link.after(0.6)
    link.text("Failsafe activated: no RC")
    [v] = link.mode(M.hold)
    assert (v.kind, v.reason, v.level) == ("mode_changed_by_vehicle", "failsafe", EventLevel.warning)


def test_without_pilot_modes_the_same_switch_in_the_air_is_a_warning() -> None:
    link = flying()
    link.mode(M.posctl)
    [v] = link.after(0.6)
    assert v.level == EventLevel.warning and not v.pilot_mode and "pilot_mode" not in v.data
    assert ModeJudge().pilot_modes == frozenset()


def test_expiring_a_change_already_judged_does_nothing() -> None:
    link = flying()
    j = link.judge.on_flight_mode(M.posctl, link.now)
    assert j.waiting is not None and not j.verdicts
    link.judge.on_current_mode(M.posctl, M.posctl, link.now)
    assert link.judge.expire(j.waiting, link.now + 0.6) == Judgement()


# ---------------------------------------------------------------------- confirming our commands


def test_a_late_refusal_of_our_command() -> None:
    judge = ModeJudge()
    judge.on_command_ack(MAV_CMD_DO_SET_MODE, 0, 10.0)  # mavlink_receiver: ACCEPTED
    judge.on_command_ack(MAV_CMD_DO_SET_MODE, 1, 10.2)  # commander: TEMPORARILY_REJECTED
    judge.on_command_ack(400, 4, 10.3)  # another command's
    assert judge.refusal(MAV_CMD_DO_SET_MODE, 10.0) == 1
    assert judge.refusal(MAV_CMD_DO_SET_MODE, 10.204) == 1  # stamped in another thread: 5 ms of slack
    assert judge.refusal(MAV_CMD_DO_SET_MODE, 10.206) is None  # an earlier command's
    assert judge.refusal(400, 10.0) == 4 and judge.refusal(None, 0.0) is None


def test_px4_shows_our_mode_by_heartbeat_or_current_mode_after_the_command() -> None:
    judge = ModeJudge()
    judge.on_flight_mode(M.hold, 1.0)
    assert not judge.shows(CHAIN_HOLD, 2.0)  # HOLD from before the command
    judge.on_current_mode(M.hold, M.hold, 2.1)
    assert judge.shows(CHAIN_HOLD, 2.0)
    judge.on_flight_mode(M.return_to_launch, 3.5)
    assert judge.shows(CHAIN_RTL, 3.0) and not judge.shows(CHAIN_LAND, 3.0)


def test_a_takeoff_shows_as_takeoff_or_as_hold_once_in_the_air() -> None:
    judge = ModeJudge()
    judge.on_flight_mode(M.hold, 1.0)
    judge.on_current_mode(M.hold, M.hold, 2.5)
    assert not judge.shows(CHAIN_TAKEOFF, 2.0)  # HOLD on the ground: the takeoff has not begun
    judge.on_in_air(True)
    assert judge.shows(CHAIN_TAKEOFF, 2.0)  # a short climb over before the next heartbeat
    judge.on_in_air(False)
    judge.on_flight_mode(M.takeoff, 3.0)
    assert judge.shows(CHAIN_TAKEOFF, 2.0)


def test_bad_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="mode_window_s"):
        ModeJudge(mode_window_s=float("nan"))
    with pytest.raises(ValueError, match="classify_s"):
        ModeJudge(classify_s=-1.0)


# ---------------------------------------------------------------------- every change judged once

MODES = [M.hold, M.takeoff, M.land, M.return_to_launch, M.posctl, M.altctl]
CHAINS = {"takeoff": CHAIN_TAKEOFF, "hold": CHAIN_HOLD, "land": CHAIN_LAND, "return_to_launch": CHAIN_RTL}
step = st.one_of(
    st.tuples(st.just("mode"), st.sampled_from(MODES)),
    st.tuples(st.just("current"), st.sampled_from(MODES), st.sampled_from([*MODES, M.unknown])),
    st.tuples(st.just("armed"), st.booleans()),
    st.tuples(st.just("in_air"), st.booleans()),
    st.tuples(st.just("text"), st.sampled_from(["Failsafe activated", "Failsafe warning", "Takeoff detected"])),
    st.tuples(st.just("command"), st.sampled_from(sorted(CHAINS))),
    st.tuples(st.just("after"), st.floats(0.0, 4.0)),
)


@settings(max_examples=300, deadline=None)
@given(st.lists(step, max_size=40))
def test_every_mode_change_gets_exactly_one_verdict_in_order(steps: list[tuple[object, ...]]) -> None:
    link = Link()
    changes: list[tuple[FlightMode, FlightMode]] = []
    last: FlightMode | None = None
    for s in steps:
        kind, *args = s
        if kind == "mode":
            (m,) = args
            assert isinstance(m, FlightMode)
            if last is not None and m != last:
                changes.append((last, m))
            last = m
        link.feed(kind, *args)
    link.after(10.0)
    assert [(v.old, v.new) for v in link.verdicts] == changes
    assert not link.waiting
    for v in link.verdicts:
        assert (v.command is not None) == (v.kind == "mode_changed")
        assert (v.reason is not None) == (v.kind == "mode_changed_by_vehicle")


# ---------------------------------------------------------------------- repeats kept in MAVSDK's thread


class GatedLink(Link):
    """Feeds the judge as the link does since repeats stay in MAVSDK's thread: a heartbeat or a
    CURRENT_MODE reaches ``on_*`` only when ``note_*`` says the loop must hear it."""

    def mode(self, m: FlightMode) -> list[ModeVerdict]:
        if self.judge.note_flight_mode(m, self.now):
            return super().mode(m)
        return []

    def current(self, m: FlightMode, intended: FlightMode) -> list[ModeVerdict]:
        if self.judge.note_current_mode(m, intended, self.now):
            return super().current(m, intended)
        return []


few_modes = st.sampled_from([M.hold, M.takeoff, M.land, M.posctl])
gated_step = st.one_of(
    st.tuples(st.just("mode"), few_modes),
    st.tuples(st.just("mode_again")),
    st.tuples(st.just("current"), few_modes, st.sampled_from([M.hold, M.posctl, M.unknown])),
    st.tuples(st.just("current_again")),
    st.tuples(st.just("armed"), st.booleans()),
    st.tuples(st.just("in_air"), st.booleans()),
    st.tuples(st.just("text"), st.sampled_from(["Failsafe activated", "Takeoff detected"])),
    st.tuples(st.just("command"), st.sampled_from(sorted(CHAINS))),
    st.tuples(st.just("after"), st.sampled_from([0.0, 0.1, 0.2, 0.5, 0.7, 1.1, 3.5])),
)


@settings(max_examples=400, deadline=None)
@given(st.lists(gated_step, max_size=50))
def test_repeats_kept_in_the_thread_give_the_same_verdicts_at_the_same_times(steps: list[tuple[object, ...]]) -> None:
    """A judge that hears a heartbeat or CURRENT_MODE only when ``note_*`` says so reaches every
    verdict at the same moment as one that hears every message, and shows the same modes — so no
    mode change, takeover or PX4 failsafe is lost or comes later for the repeats it was spared."""
    every, gated = Link(), GatedLink()
    last_mode: FlightMode | None = None
    last_current: tuple[FlightMode, FlightMode] | None = None
    t_commands: list[float] = []
    for s in steps:
        kind, *args = s
        before = (len(every.verdicts), len(gated.verdicts))
        for link in (every, gated):
            if kind == "mode_again" and last_mode is not None:
                link.mode(last_mode)
            elif kind == "current_again" and last_current is not None:
                link.current(*last_current)
            else:
                link.feed(kind, *args)
        if kind == "mode":
            last_mode = args[0]  # type: ignore[assignment]
        elif kind == "current":
            last_current = (args[0], args[1])  # type: ignore[assignment]
        elif kind == "command":
            t_commands.append(every.now)
        # the same verdicts, reached at this same step (not at a later message)
        assert every.verdicts[before[0] :] == gated.verdicts[before[1] :], s
        assert every.waiting == gated.waiting
        for since in [every.now - 0.5, *t_commands[-2:]]:
            for chain in CHAINS.values():
                assert every.judge.shows(chain, since) == gated.judge.shows(chain, since), (s, chain, since)
    every.after(10.0)
    gated.after(10.0)
    assert every.verdicts == gated.verdicts


def test_a_repeated_current_mode_is_heard_while_a_change_waits_and_kept_as_the_latest() -> None:
    """The cases the property above finds rarely: a pilot's switch judged at once by a repeated
    CURRENT_MODE that comes while the change waits, and PX4's failsafe judged on a CURRENT_MODE
    whose last copy the loop never heard (it came 1.5 s after the first, 0.4 s before the
    heartbeat: only the repeat is fresh enough)."""
    link = GatedLink()
    link.armed(True)
    link.in_air(True)
    link.mode(M.hold)
    link.current(M.hold, M.hold)
    link.after(0.2)
    assert link.mode(M.posctl) == [] and link.waiting  # a change nothing explains yet
    assert link.judge.note_current_mode(M.hold, M.hold, link.now)  # a repeat, but a change waits
    link.after(0.1)
    assert kinds(link.current(M.posctl, M.posctl)) == ["mode_changed_externally"]

    link = GatedLink()
    link.armed(True)
    link.in_air(True)
    link.mode(M.posctl)
    link.current(M.land, M.posctl)  # PX4's failsafe chose LAND; the heartbeat is late
    link.after(1.5)
    assert not link.judge.note_current_mode(M.land, M.posctl, link.now)  # kept in the thread
    link.after(0.4)
    v = link.mode(M.land)
    assert kinds(v) == ["mode_changed_by_vehicle"] and v[0].reason == "failsafe"
