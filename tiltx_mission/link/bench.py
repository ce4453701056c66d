"""Link benchmark: ``python -m tiltx_mission.link.bench``.

Prints, measured in the same run (so they are ratios, robust to a busy machine):

* the cost of one :meth:`LinkServer.publish` of a full state with 0, 1 and 4 connected clients,
  as a ratio to serializing that state once (``model_dump_json``, the floor for any fan-out);
* event latency publish → received by a client over loopback (median and 95th percentile);
* a flood of states to one client: how many arrive (the rest coalesced) and that the newest does.
"""

from __future__ import annotations

import asyncio
import math
import statistics
import time
from collections.abc import AsyncIterator, Callable
from typing import TypeVar

from tiltx_mission.link.client import LinkClient
from tiltx_mission.link.server import LinkServer
from tiltx_mission.messages import (
    ArmConfig,
    Event,
    EventMsg,
    HelloMsg,
    ManipulatorState,
    MissionProgress,
    RunState,
    ServoState,
    StateMsg,
    StepInfo,
    VehicleState,
)
from tiltx_mission.profile import SERVO_ROLES

T = TypeVar("T")


def full_state(t: float) -> StateMsg:
    cfg = ArmConfig(tilt_rad=1.2, extension_m=0.05, kappa_per_m=2.0, phi_rad=0.3)
    servos = [
        ServoState(role=r, id=i + 1, position_rad=0.1 * i, current_a=0.1, temperature_c=40, voltage_v=5.0)
        for i, r in enumerate(SERVO_ROLES)
    ]
    return StateMsg(
        vehicle=VehicleState(t_s=t, connected=True, armed=True, position_ned_m=(1.0, 2.0, -3.0), battery_remaining=0.7),
        manipulator=ManipulatorState(
            t_s=t, measured=cfg, commanded=cfg, tip_position_u_m=(0.3, 0.0, -0.2), servos=servos
        ),
        mission=MissionProgress(
            t_s=t,
            mission="bench",
            state=RunState.running,
            steps=[StepInfo(index=i, kind="k", label=f"step {i}") for i in range(12)],
            current=3,
        ),
    )


def _per_call_s(fn: Callable[[], object], n: int) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n


async def _next(it: AsyncIterator[object], kind: type[T]) -> T:
    while True:
        item = await anext(it)
        if isinstance(item, kind):
            return item


async def main() -> None:
    state = full_state(1.0)
    n = 2000
    base = _per_call_s(state.model_dump_json, n)
    print(f"state JSON size {len(state.model_dump_json())} bytes; model_dump_json {base * 1e6:.1f} µs (baseline)")
    server = LinkServer(max_queue=100_000)
    await server.start()
    clients: list[LinkClient] = []
    try:
        for k in (0, 1, 4):
            while len(clients) < k:
                c = LinkClient(server.url)
                await _next(aiter(c), HelloMsg)
                clients.append(c)
            cost = _per_call_s(lambda: server.publish(state), n)
            print(f"publish(full state), {k} client(s): {cost * 1e6:.1f} µs = {cost / base:.2f}× baseline")
            await asyncio.sleep(0.2)  # let the senders drain before the next round
        # latency of events to the first client
        it = aiter(clients[0])
        lat = []
        for i in range(300):
            t0 = time.perf_counter()
            server.publish(Event(t_s=float(i), source="bench", kind="ping", message=str(i)))
            while True:
                item = await _next(it, EventMsg)
                if item.event.kind == "ping" and item.event.message == str(i):
                    break
            lat.append(time.perf_counter() - t0)
        lat.sort()
        p95 = lat[math.ceil(0.95 * len(lat)) - 1]
        print(
            f"event publish → client, loopback, 4 clients: median {statistics.median(lat) * 1e3:.2f} ms, p95 {p95 * 1e3:.2f} ms"
        )
        # flood
        for c in clients[1:]:
            await c.close()
        sent = 20_000
        for i in range(sent):
            server.publish(StateMsg(vehicle=VehicleState(t_s=float(i))))
            if i % 1000 == 0:
                await asyncio.sleep(0)
        got = 0
        while True:
            s = await _next(it, StateMsg)
            got += 1
            if s.vehicle is not None and s.vehicle.t_s == sent - 1:
                break
        print(f"flood of {sent} states to a slow reader: {got} delivered ({got / sent:.1%}), newest one included")
    finally:
        for c in clients:
            await c.close()
        await server.stop()


if __name__ == "__main__":
    asyncio.run(main())
