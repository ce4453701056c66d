"""Manipulator controller benchmark: streaming loop rate/jitter and failsafe reaction.

    /work/venv/bin/python benchmarks/bench_controller.py [--seconds 4] [--rate-hz 100] [--rdt-us 0]

Runs the ManipulatorController on the real DynamixelBus against the emulator on a pty, wire model
ON (bytes × 10 / baud, return delay per status packet, 1 ms USB latency timer), time scale 1.

1. Loop: a tilt move streamed at ``--rate-hz``; tick periods (p50/p99, as a ratio of the nominal
   period), achieved rate / target, overruns, CPU per tick of the event-loop thread (sampling,
   limits, maps, FK) and of the whole process (incl. the bus owner thread and the in-process
   emulator thread, so an upper bound), and the bus limit for the same settings
   (tiltx_mission.servo.timing) for comparison.
2. Failsafe reaction: ``emergency_retract()`` called in the middle of a tilt move and in the
   middle of an insertion; the reaction is the time from the call to the first goal write of
   the retract (clock time), also in tick periods; then the time to reach stow.

The servos' Profile Acceleration is set to 0 (unlimited) for the run, as streaming wants it
(see docs/manipulator.md). Figures are noisy on a shared machine: compare ratios, not ms.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import statistics
import sys
import time

import numpy as np

from tiltx_mission.clock import ScaledClock
from tiltx_mission.kinematics import ArmModel
from tiltx_mission.manipulator import GoalRecorder, ManipulatorController, ManipulatorFault, MoveCancelled
from tiltx_mission.profile import SERVO_ROLES, HardwareProfile, default_profile
from tiltx_mission.servo.sim import start_emulated_bus


def streaming_profile(rdt_us: int) -> HardwareProfile:
    base = default_profile()
    servos = base.servos.model_copy(
        update={
            "return_delay_us": rdt_us,
            **{r: base.servos.axis(r).model_copy(update={"profile_acceleration_rev_min2": 0.0}) for r in SERVO_ROLES},
        }
    )
    return base.model_copy(update={"servos": servos})


def pct(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q))


async def make(profile: HardwareProfile, rate_hz: float) -> tuple[ManipulatorController, GoalRecorder]:
    clock = ScaledClock(1.0)
    bus = start_emulated_bus(profile, time_scale=1.0, wire_model=True, configure=False)
    ctl = ManipulatorController(bus, ArmModel(profile), profile, clock=clock, rate_hz=rate_hz)
    rec = GoalRecorder()
    ctl.add_listener(rec)
    await ctl.configure()
    await ctl.activate()
    return ctl, rec


async def loop_bench(profile: HardwareProfile, rate_hz: float, seconds: float) -> None:
    ctl, rec = await make(profile, rate_hz)
    # the event-loop thread's CPU per tick: per batch of ticks (one bus job, the streamer's
    # update), over its ticks
    cpu: list[float] = []
    orig = ctl.streamer.update

    async def timed(t0: float) -> bool:
        c0, n0 = time.thread_time(), ctl.tick_count
        stopped = await orig(t0)
        n = ctl.tick_count - n0
        cpu.extend([(time.thread_time() - c0) / n] * n if n else [])
        return stopped

    ctl.streamer.update = timed  # type: ignore[method-assign]
    await ctl.wait_ticks(10)
    n0 = len(rec.records)
    p0 = time.process_time()
    w0 = time.perf_counter()
    c0 = ctl.clock.now()
    cpu_start = len(cpu)
    task = asyncio.create_task(ctl.tilt(math.radians(80)))
    await asyncio.sleep(seconds)
    w1 = time.perf_counter()
    p1 = time.process_time()
    c1 = ctl.clock.now()
    cpu_window = cpu[cpu_start:]
    ctl.cancel()
    with contextlib.suppress(MoveCancelled):
        await task
    recs = [r for r in rec.records[n0:] if c0 <= r.t_s < c1]
    await ctl.close()
    t = np.array([r.t_s for r in recs])
    periods = np.diff(t)
    period = 1.0 / rate_hz
    ticks = len(recs)
    from tiltx_mission.servo import control_table, timing

    limit = timing.bus_limit_hz(
        profile.servos.baud,
        profile.servos.return_delay_us * 1e-6,
        1e-3,
        read_bytes_per_servo=control_table.STATE_BLOCK_SIZE,
    )
    print(
        f"== streaming loop: {rate_hz:.0f} Hz target, {seconds:.1f} s, RDT {profile.servos.return_delay_us} µs, wire model on"
    )
    print(f"   ticks {ticks}, achieved {ticks / (w1 - w0):.1f} Hz = {ticks / (w1 - w0) / rate_hz:.3f} × target")
    print(
        f"   period p50 {pct(periods, 50) * 1e3:.2f} ms ({pct(periods, 50) / period:.3f} × nominal), "
        f"p99 {pct(periods, 99) * 1e3:.2f} ms ({pct(periods, 99) / period:.3f} ×), max {periods.max() * 1e3:.2f} ms"
    )
    jitter = np.abs(periods - period)
    print(
        f"   jitter |period − nominal| p50 {pct(jitter, 50) * 1e3:.3f} ms, p99 {pct(jitter, 99) * 1e3:.3f} ms "
        f"({pct(jitter, 99) / period:.3f} of a period); overruns {ctl.overruns}"
    )
    c = np.array(cpu_window) if cpu_window else np.zeros(1)
    print(
        f"   CPU per tick, event-loop thread: p50 {pct(c, 50) * 1e3:.3f} ms, p99 {pct(c, 99) * 1e3:.3f} ms "
        f"({pct(c, 50) / period:.3f} of a period)"
    )
    print(f"   CPU per tick, whole process (incl. bus thread + emulator): {(p1 - p0) / max(ticks, 1) * 1e3:.3f} ms")
    if limit:
        print(
            f"   bus limit for these settings (goal sync write + sync read of the {control_table.STATE_BLOCK_SIZE}-byte state block, 5 servos): {limit:.0f} Hz → target is {rate_hz / limit:.2f} of it"
        )


async def one_reaction(
    ctl: ManipulatorController, rec: GoalRecorder, case: str, k: int, reactions: list[float], to_stow: list[float]
) -> None:
    if case == "tilt move":
        await ctl.extend(0.03)
        task = asyncio.create_task(ctl.tilt(math.radians(60)))
        delay = 0.5 + 0.0537 * k  # not a multiple of the period: the calls land at other phases
    else:
        await ctl.move_to((math.radians(90), 0.0, 1.5, 0.0))
        task = asyncio.create_task(ctl.insert(0.04))
        delay = 0.8 + 0.0537 * k
    await asyncio.sleep(delay)
    t_call = ctl.clock.now()
    retract = asyncio.create_task(ctl.emergency_retract())
    await ctl.wait_ticks(1)
    while not any(r.move == "emergency_retract" for r in rec.records[-5:]):
        await ctl.wait_ticks(1)
    first = next(r for r in rec.records if r.move == "emergency_retract")
    reactions.append(first.t_s - t_call)
    with contextlib.suppress(MoveCancelled):
        await task
    await retract
    while not ctl.is_stowed:  # at rest at stow, servos within the tracking limit
        await ctl.wait_ticks(1)
    to_stow.append(ctl.clock.now() - t_call)


async def reaction_bench(profile: HardwareProfile, rate_hz: float, repeats: int) -> None:
    period = 1.0 / rate_hz
    print(f"== failsafe reaction (emergency_retract), {rate_hz:.0f} Hz, {repeats} runs per case")
    for case in ("tilt move", "insertion"):
        reactions: list[float] = []
        to_stow: list[float] = []
        faults: list[str] = []
        for k in range(repeats):
            ctl, rec = await make(profile, rate_hz)
            try:
                await one_reaction(ctl, rec, case, k, reactions, to_stow)
            except ManipulatorFault as e:  # e.g. a host stall longer than the bus watchdog
                faults.append(str(e))
            finally:
                await ctl.close()
        r = np.array(reactions) if reactions else np.array([math.nan])
        label = "a tilt move" if case == "tilt move" else "an insertion"
        print(
            f"   during {label}: call → first retract goal on the bus p50 {pct(r, 50) * 1e3:.2f} ms "
            f"({pct(r, 50) / period:.2f} periods), max {r.max() * 1e3:.2f} ms ({r.max() / period:.2f} periods); "
            f"call → stowed p50 {statistics.median(to_stow) if to_stow else math.nan:.2f} s"
        )
        if faults:
            print(f"   {len(faults)} of {repeats} runs faulted (first: {faults[0]})")


async def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=4.0)
    ap.add_argument("--rate-hz", type=float, default=100.0)
    ap.add_argument("--rdt-us", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    profile = streaming_profile(args.rdt_us)
    await loop_bench(profile, args.rate_hz, args.seconds)
    await reaction_bench(profile, args.rate_hz, args.repeats)
    return 0


if __name__ == "__main__":
    sys.exit(asyncio.run(main()))
