"""Vehicle link benchmark: the simulated vehicle flown through MAVSDK 4's in-process core.

Figures, each against a baseline measured in the same run:

* command round trip through ``Vehicle.hold()`` (MAVSDK: DO_SET_MODE → COMMAND_ACK → callback
  → asyncio future) vs the same command from a raw pymavlink client on a second link of the same
  simulator (the floor: sockets + the simulator's handling);
* telemetry: LOCAL_POSITION_NED updates seen through MAVSDK per second vs those the raw client
  receives from the simulator on its link (ratio 1.0 = nothing lost or throttled);
* the simulator's achieved time scale vs the one asked for (its loop keeps up or not);
* connect time (first heartbeat to a usable Vehicle), absolute.

The machine may be shared with other work: figures are noisy.

    /work/venv/bin/python benchmarks/bench_vehicle.py [--n 30] [--seconds 3]
"""

from __future__ import annotations

import argparse
import asyncio
import socket
import statistics
import time

from pymavlink.dialects.v20 import common as mav

from tiltx_mission.vehicle import Vehicle
from tiltx_mission.vehicle.px4_modes import MODE_TO_PX4
from tiltx_mission.vehicle.sim import SimVehicle


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class RawClient:
    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(2.0)
        self.port = self.sock.getsockname()[1]
        self.peer: tuple[str, int] | None = None
        self.mav = mav.MAVLink(self, srcSystem=246, srcComponent=190)
        self.mav.robust_parsing = True

    def write(self, buf: bytes) -> None:
        assert self.peer is not None
        self.sock.sendto(buf, self.peer)

    def recv(self) -> list:
        data, self.peer = self.sock.recvfrom(65536)
        return self.mav.parse_buffer(data) or []

    def wait(self, kind: str, where=lambda m: True):
        while True:
            for m in self.recv():
                if m.get_type() == kind and where(m):
                    return m

    def count(self, kind: str, seconds: float) -> int:
        n, end = 0, time.monotonic() + seconds
        while time.monotonic() < end:
            n += sum(1 for m in self.recv() if m.get_type() == kind)
        return n


def pct(xs: list[float], q: float) -> float:
    return sorted(xs)[min(len(xs) - 1, int(q * len(xs)))]


async def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=30, help="command round trips per case")
    ap.add_argument("--seconds", type=float, default=3.0, help="telemetry / time-scale window")
    args = ap.parse_args()

    port = free_port()
    raw = RawClient()
    sim = SimVehicle(
        [f"udpout://127.0.0.1:{port}", f"udpout://127.0.0.1:{raw.port}"], system_id=42, time_scale=10.0
    ).start()
    t0 = time.monotonic()
    v = await Vehicle.connect(f"udpin://127.0.0.1:{port}", timeout_s=15.0)
    t_connect = time.monotonic() - t0
    await v.wait_ready(timeout_s=20.0)
    raw.wait("HEARTBEAT")

    main_mode, sub_mode = MODE_TO_PX4[v.state.flight_mode]
    mavsdk_ms, raw_ms = [], []
    n_before = len(sim.commands_received(mav.MAV_CMD_DO_SET_MODE))
    for _ in range(args.n):
        t = time.perf_counter()
        await v.hold()
        mavsdk_ms.append((time.perf_counter() - t) * 1e3)
    sent = len(sim.commands_received(mav.MAV_CMD_DO_SET_MODE)) - n_before
    assert sent >= args.n, f"MAVSDK sent {sent} DO_SET_MODE for {args.n} hold() calls"
    for _ in range(args.n):
        t = time.perf_counter()
        raw.mav.send(
            mav.MAVLink_command_long_message(42, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, main_mode, sub_mode, 0, 0, 0, 0)
        )
        raw.wait("COMMAND_ACK", lambda m: m.command == mav.MAV_CMD_DO_SET_MODE and m.target_system == 246)
        raw_ms.append((time.perf_counter() - t) * 1e3)

    # Telemetry: MAVSDK's view and the raw link's, over the same window.
    seen = 0

    async def count_mavsdk() -> None:
        nonlocal seen
        async for _ in v.connection.telemetry.subscribe_position_velocity_ned():
            seen += 1

    task = asyncio.create_task(count_mavsdk())
    await asyncio.sleep(0.2)
    seen = 0
    raw_n = await asyncio.to_thread(raw.count, "LOCAL_POSITION_NED", args.seconds)
    mavsdk_n = seen
    task.cancel()
    await asyncio.gather(task, return_exceptions=True)

    s0, w0 = sim.sim_time_s, time.monotonic()
    await asyncio.sleep(args.seconds)
    achieved = (sim.sim_time_s - s0) / (time.monotonic() - w0)

    await v.close()
    sim.stop()
    med_m, med_r = statistics.median(mavsdk_ms), statistics.median(raw_ms)
    print(f"connect (MAVSDK discovery to Vehicle): {t_connect * 1e3:.0f} ms")
    print(
        f"command round trip, Vehicle.hold() via MAVSDK: median {med_m:.2f} ms, p90 {pct(mavsdk_ms, 0.9):.2f} ms; "
        f"raw pymavlink: median {med_r:.2f} ms; ratio {med_m / med_r:.1f}x"
    )
    print(
        f"telemetry LOCAL_POSITION_NED: {mavsdk_n / args.seconds:.1f}/s through MAVSDK vs {raw_n / args.seconds:.1f}/s on the raw link; "
        f"ratio {mavsdk_n / max(1, raw_n):.2f}"
    )
    print(f"simulator time scale: achieved {achieved:.2f} of 10.00 asked (ratio {achieved / 10:.3f})")
    print("(shared machine: figures are noisy)")


if __name__ == "__main__":
    asyncio.run(main())
