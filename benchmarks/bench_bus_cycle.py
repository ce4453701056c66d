"""The servo bus thread's CPU per streamed cycle: the stream's own packets against dynamixel-sdk's
packet code, interleaved in one run (issue #26, docs/pi_budget.md).

Each cycle of a stream (``DynamixelBus.start_stream``, batches of five at 100 Hz, as the
controller streams) writes the goals (a sync write), sends the state read's request (a fast sync
read) and takes the reply of the cycle before. Since the Pi-budget work the first two packets are
built by ``protocol.build_packet`` (the same bytes: tests/servo/test_stream_wire.py) and a whole
reply is taken in one piece; the baseline is the same stream with the SDK's ``syncWriteTxOnly``,
``syncReadTx`` and ``rxPacket``, swapped in for each second of cycles, in turn, so both see the
same machine. The servo emulator runs in its own process (its own GIL), as ``servo emulate``
does beside a run.

Printed: the bus thread's CPU per cycle (thread CPU time around each stream job), for goals that
move every cycle and for an arm at rest (the same goals: only the read), and the ratio
new / SDK. A loaded machine raises both; the ratio is the figure. A last row is the floor: the
same 100 Hz read with nothing but its system calls and the reply's CRC (one prebuilt request
written, the reply read in ``select()``, one CRC over it) — what any Python loop at this rate pays
here, whatever its packet code.

    nice -n 5 .venv/bin/python benchmarks/bench_bus_cycle.py [--seconds 20]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import os
import select
import threading
import time
from collections.abc import AsyncIterator
from typing import Any

import dynamixel_sdk as sdk

from tiltx_mission.profile import default_profile
from tiltx_mission.servo import control_table as ct
from tiltx_mission.servo import dynamixel_transport as dt
from tiltx_mission.servo import protocol as proto
from tiltx_mission.servo.dynamixel import DynamixelBus
from tiltx_mission.servo.emulator import EmulatorProcess


def _sdk_sync_write(self: Any, address: int, size: int, param: Any, what: str) -> float:
    port = self.port_handler
    self._release(port)
    result = self._packets.syncWriteTxOnly(port, address, size, list(param), len(param))
    self.stats["transactions"] += 1
    self._last_tx = time.monotonic()
    if result != sdk.COMM_SUCCESS:
        raise dt.BusError(f"{what} failed")
    return float(self._last_tx)


def _sdk_request(
    self: Any, ids: list[int], fast: bool, addr: int = ct.STATE_BLOCK_ADDRESS, n: int = ct.STATE_BLOCK_SIZE
) -> None:
    port = self.port_handler
    self._release(port)
    if self._packets.syncReadTx(port, addr, n, ids, len(ids), fast) != sdk.COMM_SUCCESS:
        raise dt.BusError("sync read request failed")
    self.stats["transactions"] += 1
    self._last_tx = time.monotonic()


def _sdk_fast_reply(self: Any, port: Any, ids: list[int], n: int) -> Any:
    rx, result = self._packets.rxPacket(port, True)
    self._raise_comm(ids[0], result, "fast sync read")
    return self._fast_segments(bytes(rx), ids, n)


OURS = {k: getattr(dt.Transport, k) for k in ("sync_write", "group_read_request", "_fast_reply")}
SDK = {"sync_write": _sdk_sync_write, "group_read_request": _sdk_request, "_fast_reply": _sdk_fast_reply}


@contextlib.asynccontextmanager
async def _configured_bus() -> AsyncIterator[DynamixelBus]:
    """The real bus against ``servo emulate``'s emulator in its own process, configured."""
    servos = default_profile().servos.model_copy(update={"return_delay_us": 0})
    argv = ["--ids", ",".join(map(str, servos.ids)), "--baud", "1000000", "--latency-ms", "0"]
    with EmulatorProcess(argv) as ep:
        bus = DynamixelBus(ep.port, servos, latency_timer_ms=1, read_mode="fast")
        async with bus:
            await bus.configure()
            yield bus


async def run(seconds: float, moving: bool) -> dict[str, float]:
    async with _configured_bus() as bus:
        servos = bus.servos
        base = {i: r.position_rad for i, r in (await bus.read_states()).items()}
        await bus.set_torque(True)
        acc = {"sdk": [0.0, 0], "ours": [0.0, 0]}
        job_cpu: list[float] = []
        inner = bus._stream_cycles

        def timed(*a: Any) -> Any:
            c = time.thread_time()
            try:
                return inner(*a)
            finally:
                job_cpu.append(time.thread_time() - c)

        bus._stream_cycles = timed  # type: ignore[method-assign]
        k, period = 0, 0.01
        try:
            for r in range(max(2, round(seconds))):
                for mode in ("sdk", "ours") if r % 2 == 0 else ("ours", "sdk"):
                    for name, f in (SDK if mode == "sdk" else OURS).items():
                        setattr(dt.Transport, name, f)
                    nxt = time.monotonic() + 0.02
                    for _ in range(20):  # one second of cycles
                        cycles, due = [], []
                        for _ in range(5):
                            a = 0.2 * math.sin(2 * math.pi * 0.2 * k * period) if moving else 0.0
                            cycles.append({i: base[i] + a for i in servos.ids})
                            due.append(nxt)
                            nxt += period
                            k += 1
                        res = await bus.start_stream(cycles, due, threading.Event(), None, 0.005)
                        acc[mode][0] += job_cpu.pop()
                        acc[mode][1] += len(res)
        finally:
            for name, f in OURS.items():
                setattr(dt.Transport, name, f)
    return {m: 1e3 * c / n for m, (c, n) in acc.items()} | {"cycles": float(acc["ours"][1] + acc["sdk"][1])}


async def floor(seconds: float) -> float:
    """ms of CPU per cycle of the bare read loop (see the module docstring)."""
    async with _configured_bus() as bus:
        servos = bus.servos
        ids = list(servos.ids)
        params = bytes((ct.STATE_BLOCK_ADDRESS & 0xFF, ct.STATE_BLOCK_ADDRESS >> 8, ct.STATE_BLOCK_SIZE, 0))
        request = proto.build_packet(proto.BROADCAST_ID, proto.INST_FAST_SYNC_READ, params + bytes(ids), stuffing=False)
        expect = 8 + len(ids) * (ct.STATE_BLOCK_SIZE + 4)

        def loop() -> float:
            fd = bus.transport.port_handler.ser.fd
            wake = threading.Event()
            n = max(100, round(100 * seconds))
            c0, nxt = time.thread_time(), time.monotonic()
            for _ in range(n):
                nxt += 0.01
                wake.wait(max(0.0, nxt - time.monotonic()))
                os.write(fd, request)
                buf = b""
                while len(buf) < expect and select.select([fd], [], [], 0.05)[0]:
                    buf += os.read(fd, 4096)
                proto.crc16(buf[:-2])
            return 1e3 * (time.thread_time() - c0) / n

        return float(await bus.transport.call(loop))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--seconds", type=float, default=20.0, help="seconds of cycles per case, half each way (default 20)"
    )
    args = ap.parse_args()
    print(f"load {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; servo emulator in its own process, 100 Hz, "
          "batches of 5 cycles")  # fmt: skip
    print("| case | dynamixel-sdk's packets, ms CPU/cycle | the stream's own, ms CPU/cycle | ratio |")
    print("|---|---|---|---|")
    for moving in (True, False):
        r = asyncio.run(run(args.seconds, moving))
        label = "goals moving every cycle" if moving else "arm at rest (the read only)"
        print(f"| {label} | {r['sdk']:.3f} | {r['ours']:.3f} | {r['ours'] / r['sdk']:.2f} |", flush=True)
        if not moving:
            rest = r["ours"]
    f = asyncio.run(floor(args.seconds / 2))
    print(
        f"| floor: the bare 100 Hz read (syscalls + CRC only) | — | {f:.3f} | the stream at rest / floor {rest / f:.2f} |"
    )


if __name__ == "__main__":
    main()
