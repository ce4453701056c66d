"""Servo loop benchmark: achieved cycle rate (goal sync write + state sync read of five servos)
against the bus limit from the notes' formula for the same settings.

The emulator runs in a separate process (its own GIL) with the wire model on: 1 Mbaud, USB
latency timer 1 ms, Return Delay Time 0 and 500 µs. The driver is the real DynamixelBus (owner
thread, select() wait). Rows:

* ``asyncio``: one ``await bus.write_and_read(goals)`` per tick, free-running — what a controller
  on the event loop gets;
* ``thread``: the same cycle looped inside the owner thread — the driver without the hop to the
  event loop and back;
* ``stock``: the ``asyncio`` loop with dynamixel-sdk's own PortHandler, which busy-waits;
* ``paced``: one cycle per 10 ms deadline (100 Hz) on the event loop — its jitter is against the
  10 ms period;
* ``thread100``: one cycle per 10 ms deadline inside the owner thread, each read waited for;
* ``stream``: the controller's way, batches of five cycles at 100 Hz as owner-thread jobs
  (``start_stream``): the state reads are pipelined (each reply taken at the next cycle). Its
  CPU per cycle is printed against ``thread100``'s, measured in the same run.

Columns: the limit (``timing.CycleTiming`` for the bytes actually sent: 4-byte goals, the 25-byte
state block, plain or fast sync read), the achieved rate and its ratio to the limit, p50/p99 of
|period − mean period| (jitter), the share of periods on the limit's latency tick, CPU time of
this process per tick. The machine may be shared with other work: the figures are noisy; each
ratio is against a limit for the same settings.

    /work/venv/bin/python benchmarks/bench_servo_loop.py [--seconds 3] [--latency-ms 1] [--no-stock]
"""

from __future__ import annotations

import argparse
import asyncio
import itertools
import statistics
import threading
import time
from typing import Any

import dynamixel_sdk as sdk

from tiltx_mission.profile import default_profile
from tiltx_mission.servo import control_table as ct
from tiltx_mission.servo import timing
from tiltx_mission.servo.dynamixel import DynamixelBus
from tiltx_mission.servo.emulator import EmulatorProcess
from tiltx_mission.servo.port import SelectPortHandler

PACED_HZ = 100.0
PACED = ("paced", "thread100", "stream")  # rows paced at PACED_HZ


async def run_case(rdt_us: int, latency_ms: float, seconds: float, read_mode: str, via: str) -> dict[str, Any]:
    prof = default_profile()
    servos = prof.servos.model_copy(update={"return_delay_us": rdt_us})
    argv = ["--ids", ",".join(map(str, servos.ids)), "--baud", "1000000", "--latency-ms", str(latency_ms)]
    port_class = sdk.PortHandler if via == "stock" else SelectPortHandler
    with EmulatorProcess(argv) as ep:
        bus = DynamixelBus(ep.port, servos, latency_timer_ms=16, read_mode=read_mode, port_class=port_class)  # type: ignore[arg-type]
        async with bus:
            await bus.configure()
            await bus.set_torque(True)
            goals = {i: 0.0 for i in servos.ids}
            for _ in range(20):  # warm up
                await bus.write_and_read(goals)
            stamps: list[float] = []
            c0 = time.process_time()
            t_end = time.perf_counter() + seconds
            if via == "paced":  # the controller's way: one cycle per 10 ms deadline on the event loop
                ev_loop = asyncio.get_running_loop()
                period = 1.0 / PACED_HZ
                t_next = ev_loop.time()
                while time.perf_counter() < t_end:
                    t_next += period
                    await bus.write_and_read(goals)
                    stamps.append(time.perf_counter())
                    await asyncio.sleep(max(0.0, t_next - ev_loop.time()))
            elif via == "stream":  # the controller's way: five-cycle batches at 100 Hz, pipelined reads
                period = 1.0 / PACED_HZ
                stop = threading.Event()
                t_next, k = time.monotonic() + period, 0
                while time.perf_counter() < t_end:
                    cycles = [{i: 0.2 * ((k + j) % 200) / 200.0 for i in goals} for j in range(5)]
                    due = [t_next + period * j for j in range(5)]
                    out = await bus.start_stream(cycles, due, stop)
                    stamps.extend(float(w) for w, _ in out if w is not None)  # monotonic: one clock per row
                    t_next, k = due[-1] + period, k + 5
            elif via == "thread100":

                def paced_loop() -> None:
                    period = 1.0 / PACED_HZ
                    t, k = time.monotonic(), 0
                    while time.perf_counter() < t_end:
                        t, k = t + period, k + 1
                        d = t - time.monotonic()
                        if d > 0:
                            time.sleep(d)
                        tick = round(0.2 * (k % 200) / 200.0 / ct.RAD_PER_TICK)
                        bus.goals.write({i: tick for i in goals})  # one cycle, as write_and_read's job
                        bus.reader.read()
                        stamps.append(time.perf_counter())

                bus.call_sync(paced_loop, timeout=seconds + 30)
            elif via in ("asyncio", "stock"):
                k = 0
                while time.perf_counter() < t_end:
                    k += 1
                    for i in goals:
                        goals[i] = 0.2 * (k % 200) / 200.0
                    await bus.write_and_read(goals)
                    stamps.append(time.perf_counter())
            else:

                def loop() -> None:
                    k = 0
                    while time.perf_counter() < t_end:
                        k += 1
                        tick = round(0.2 * (k % 200) / 200.0 / ct.RAD_PER_TICK)
                        bus.goals.write({i: tick for i in goals})  # one cycle, as write_and_read's job
                        bus.reader.read()
                        stamps.append(time.perf_counter())

                bus.call_sync(loop, timeout=seconds + 30)
            cpu = time.process_time() - c0
            retries = bus.stats["retries"]
    periods = [b - a for a, b in itertools.pairwise(stamps)]
    mean = statistics.fmean(periods)
    if via in PACED:
        mean = 1.0 / PACED_HZ  # jitter against the nominal period
    dev = sorted(abs(p - mean) for p in periods)
    cycle = timing.CycleTiming(
        1_000_000, rdt_us * 1e-6, latency_ms / 1000.0, 5, 4, ct.STATE_BLOCK_SIZE, fast_read=read_mode == "fast"
    )
    on_tick = sum(1 for p in periods if p < cycle.period_s + 0.5 * max(latency_ms / 1000.0, 1e-4)) / len(periods)
    return {
        "rdt_us": rdt_us,
        "mode": read_mode,
        "via": via,
        "limit_hz": cycle.rate_hz,
        "rate_hz": (len(periods) / (stamps[-1] - stamps[0])),
        "ratio": (len(periods) / (stamps[-1] - stamps[0])) / cycle.rate_hz,
        "p50_ms": dev[len(dev) // 2] * 1e3,
        "p99_ms": dev[min(len(dev) - 1, int(0.99 * len(dev)))] * 1e3,
        "period_ms": cycle.period_s * 1e3,
        "slack_ms": (cycle.period_s - cycle.wire_s) * 1e3,
        "on_tick": on_tick,
        "cpu_us": cpu / len(stamps) * 1e6,
        "ticks": len(stamps),
        "retries": retries,
    }


async def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--latency-ms", type=float, default=1.0)
    ap.add_argument("--no-stock", action="store_true", help="skip the stock PortHandler comparison")
    a = ap.parse_args()
    cases = [(rdt, mode, "asyncio") for mode in ("sync", "fast") for rdt in (0, 500)]
    cases += [(rdt, mode, "thread") for mode in ("sync", "fast") for rdt in (0, 500)]
    cases += [(0, "sync", "paced")]
    cases += [(0, mode, via) for mode in ("fast", "sync") for via in ("thread100", "stream")]
    if not a.no_stock:
        cases += [(rdt, "sync", "stock") for rdt in (0, 500)]
    rows = [await run_case(rdt, a.latency_ms, a.seconds, mode, via) for rdt, mode, via in cases]
    print(
        f"1 Mbaud, latency timer {a.latency_ms:g} ms, 5 servos, goal (4 B) + state block ({ct.STATE_BLOCK_SIZE} B), "
        f"{a.seconds:g} s per row, emulator in its own process, wire model on"
    )
    head = (
        f"{'RDT':>6} {'read':>5} {'loop':>8} {'limit':>6} {'slack':>6} {'achieved':>9} {'ratio':>6} {'on tick':>7} "
        f"{'p50 jit':>8} {'p99 jit':>8} {'CPU/tick':>9} {'ticks':>6} {'retry':>5}"
    )
    print(head)
    print("-" * len(head))
    for r in rows:
        if r["via"] in PACED:  # not a limit test: jitter against the 10 ms period
            print(
                f"{r['rdt_us']:>4}us {r['mode']:>5} {r['via']:>8} {'-':>6} {'-':>6} {r['rate_hz']:>7.1f}Hz {'-':>6} "
                f"{'-':>7} {r['p50_ms']:>6.3f}ms {r['p99_ms']:>6.3f}ms {r['cpu_us']:>7.0f}us {r['ticks']:>6} "
                f"{r['retries']:>5}  paced at {PACED_HZ:g} Hz"
            )
            continue
        ok = "ok" if r["ratio"] >= 0.9 and r["p99_ms"] < r["period_ms"] else "MISS"
        print(
            f"{r['rdt_us']:>4}us {r['mode']:>5} {r['via']:>8} {r['limit_hz']:>4.0f}Hz {r['slack_ms']:>4.2f}ms "
            f"{r['rate_hz']:>7.1f}Hz {r['ratio']:>6.0%} {r['on_tick']:>7.0%} {r['p50_ms']:>6.3f}ms "
            f"{r['p99_ms']:>6.3f}ms {r['cpu_us']:>7.0f}us {r['ticks']:>6} {r['retries']:>5}  {ok}"
        )
    for mode in ("fast", "sync"):
        base = next(r for r in rows if r["via"] == "thread100" and r["mode"] == mode)
        piped = next(r for r in rows if r["via"] == "stream" and r["mode"] == mode)
        print(
            f"pipelined stream ({mode} read) at {PACED_HZ:g} Hz: {piped['cpu_us']:.0f} us of CPU per cycle = "
            f"{piped['cpu_us'] / base['cpu_us']:.2f} x the cycle that waits for its reply ({base['cpu_us']:.0f} us)"
        )
    print(
        "slack = limit period - wire time: the host's turnaround must fit in it, or the cycle slips to the next "
        "latency tick. Targets: achieved >= 90 % of the limit and p99 jitter < one period."
    )


if __name__ == "__main__":
    asyncio.run(main())
