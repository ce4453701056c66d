"""The emulator under ``--time-scale X`` (issue 16, "Time-scaled runs that stay true").

Its servos move on the emulator's clock. Under a time scale a wall-clock hiccup of its thread (the
GIL, a loaded machine) is X times longer in simulated time, and every integration covers X times
more simulated time. These tests pin down, without wall-clock assertions (the clock is a
FakeClock moved by hand, or the model is stepped directly):

* a thread held up for any length of simulated time still moves its servos for all of it (it
  used to integrate at most 1 s per step, so a servo fell behind its goals for good);
* a goal takes effect when its packet arrives, not from the last integration before it;
* the integration's cost does not grow with the step where the motion has a closed form
  (Profile Acceleration 0): under X = 50 the 2 ms sub-steps cost more than a core;
* the exact integration is the same motion (and heat) as the sub-steps.
"""

from __future__ import annotations

import math

import pytest

from tiltx_mission.clock import FakeClock
from tiltx_mission.servo import control_table as ct
from tiltx_mission.servo import protocol as p
from tiltx_mission.servo.emulator import Emulator, VirtualServo
from tiltx_mission.servo.emulator.model import MAX_SUBSTEPS, SUBSTEP_S

PV = 349  # 80 rev/min, the shipped profile's Profile Velocity
V_TICKS_S = PV * ct.VELOCITY_UNIT_REV_MIN * ct.TICKS_PER_REV / 60.0


def _servo(pa: int = 0, goal: int = 400_000) -> VirtualServo:
    s = VirtualServo(1)
    s.set("operating_mode", ct.MODE_EXTENDED_POSITION)
    s.set("profile_velocity", PV)
    s.set("profile_acceleration", pa)
    s.set("goal_position", goal)
    s.set("torque_enable", 1)
    return s


def _configure(emu: Emulator, goal: int) -> VirtualServo:
    s = emu.servo(1)
    with emu._lock:
        s.set("operating_mode", ct.MODE_EXTENDED_POSITION)
        s.set("profile_velocity", PV)
        s.set("profile_acceleration", 0)
        s.set("goal_position", goal)
        s.set("torque_enable", 1)
    return s


def test_a_held_up_emulator_catches_up_with_all_the_simulated_time() -> None:
    """The thread is held (here: its lock) while 3 s of simulated time pass — 60 ms of wall time
    at scale 50. Afterwards the servo has moved for all 3 s, not for 1 s."""
    clock = FakeClock()
    emu = Emulator((1,), wire_model=False, clock=clock).start()
    try:
        s = _configure(emu, 400_000)
        with emu._lock:
            clock.advance(3.0)  # the emulator's thread cannot run meanwhile
        assert emu.wait_for(lambda: s.pos > 0.0, 10.0)
        assert s.pos == pytest.approx(3.0 * V_TICKS_S, rel=1e-9)
    finally:
        emu.stop()


def test_a_goal_takes_effect_when_it_arrives_not_from_the_last_integration() -> None:
    """The servo rests at its goal; simulated time passes with no integration (the thread held
    up); then a goal arrives. The servo starts for it then: the time before the packet is time
    at rest, not time moving toward a goal it had not been given yet."""
    clock = FakeClock()
    emu = Emulator((1,), wire_model=False, clock=clock).start()
    try:
        s = _configure(emu, 0)
        goal = 100_000
        pkt = p.build_packet(1, p.INST_WRITE, ct.ADDR_GOAL_POSITION.to_bytes(2, "little") + goal.to_bytes(4, "little"))
        with emu._lock:
            clock.advance(0.5)
            emu._receive(pkt, emu._t_integrated_wall)  # as the thread takes the packet in
            assert s.get("goal_position") == goal
            emu._integrate(emu._t_integrated_wall + 1.0)  # the next tick: no simulated time since
        assert s.pos == 0.0
        with emu._lock:
            clock.advance(0.25)
        assert emu.wait_for(lambda: s.pos > 0.0, 10.0)
        assert s.pos == pytest.approx(0.25 * V_TICKS_S, rel=1e-9)
    finally:
        emu.stop()


@pytest.mark.parametrize("dt", [0.01, 0.05, 0.25, 1.0, 30.0])
def test_exact_integration_is_the_motion_of_the_substeps(dt: float) -> None:
    fine, coarse = _servo(goal=40_000), _servo(goal=40_000)
    fine.load_a = coarse.load_a = 0.1
    t = 0.0
    while t < dt - 1e-12:
        h = min(SUBSTEP_S, dt - t)
        fine.step(h)
        t += h
    coarse.step(dt)
    assert coarse.pos == pytest.approx(fine.pos, abs=1e-6)
    assert coarse.vel == pytest.approx(fine.vel)
    assert coarse.current_a == pytest.approx(fine.current_a)
    # the sub-steps heat by one 2 ms sub-step at the current cap where the speed jumps (start,
    # arrival: "unlimited" acceleration); the exact advance has no such spike (< 0.01 °C)
    assert coarse.temp_c == pytest.approx(fine.temp_c, abs=0.01)
    assert coarse.get("present_position") == fine.get("present_position")


def test_the_cost_of_a_step_does_not_grow_with_the_step(monkeypatch: pytest.MonkeyPatch) -> None:
    """Profile Acceleration 0: one exact advance and one 2 ms sub-step, however long the step
    (the emulator took 125 sub-steps per servo every 5 ms of wall time at scale 50)."""
    calls = 0
    orig = VirtualServo._step

    def counting(self: VirtualServo, h: float) -> None:
        nonlocal calls
        calls += 1
        orig(self, h)

    monkeypatch.setattr(VirtualServo, "_step", counting)
    s = _servo()
    s.step(0.25)  # 5 ms of wall time at scale 50
    assert calls == 1
    calls = 0
    s.step(3600.0)
    assert calls == 1
    # a finite Profile Acceleration has no closed form here: sub-stepped, but never more often
    calls = 0
    _servo(pa=50).step(3600.0)
    assert calls == MAX_SUBSTEPS


def test_a_stall_still_overloads_after_a_long_step() -> None:
    s = _servo(goal=5000)
    s.set("current_limit", 500)
    s.stalled = True
    s.step(0.5 / 1.5 + 1.0 + 0.2)  # one step longer than the climb to the cap and the overload time
    assert s.pos == 0.0
    assert s.hw_error & ct.HW_OVERLOAD and not s.torque


def test_exact_integration_heats_like_the_substeps() -> None:
    fine, coarse = _servo(goal=0), _servo(goal=0)
    fine.load_a = coarse.load_a = 0.6
    for _ in range(round(60.0 / SUBSTEP_S)):
        fine.step(SUBSTEP_S)
    coarse.step(60.0)
    rise = coarse.temp_c - 25.0
    assert rise == pytest.approx(fine.temp_c - 25.0, rel=1e-3)
    assert rise == pytest.approx(45.0 * 0.36 * (1 - math.exp(-60.0 / 90.0)), rel=1e-3)
