"""Mocap bridge benchmark: Motive frame → our NatNet client → the vision bridge → MAVSDK's Mocap
plugin → PX4 (issue #24).

The bridge runs in its own process, as it does on the companion computer (the NatNet client's
thread gates, converts and sends every frame through the real MAVSDK core); this process plays
Motive (the generated NatNet 4.1 stream, unicast, on 127.0.0.1) and PX4 (a MAVLink peer that
beats as an autopilot and timestamps every VISION_POSITION_ESTIMATE it receives). Each frame's
pose carries its number (x = number × 0.1 mm), so each estimate PX4 receives is matched to the
moment its frame left Motive.

Figures per offered Motive rate (100, 240, 360 Hz by default), each against a limit or baseline
measured in the same run:

* frame-to-PX4 latency, median and p99 (Motive's send to PX4's receive, both on this machine's
  monotonic clock), against the frame period (the limit: a bridge slower than that falls behind)
  and against the loopback floor (one NatNet-sized datagram, Motive's socket to PX4's, measured
  here);
* the sustained rate: estimates PX4 received per second over the offered rate (1.0: every frame);
* CPU of the bridge's process (its own user + system time over the window: client thread, bridge,
  MAVSDK's threads), as a share of one core, against the budget of 5 % of a core, and the same
  process connected with no frames coming (the baseline: MAVSDK's and the client's idle cost).

``--pi-class [PCT]`` runs the bridge's process under ``../shared/tools/pi-class --quota PCT``
(default 25: one Raspberry Pi 4 core's worth of this machine). The machine may be shared with other
work: figures are noisy; give the load (``uptime``) beside them.

    nice -n 5 .venv/bin/python benchmarks/bench_mocap_bridge.py [--seconds 10] [--rates 100,240,360] [--pi-class 25]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as mav

from tiltx_mission.mocap.natnet_sim import FakeMotiveServer, RigidBodySample, frame_packet

STEP_M = 1e-4
"""Frame k's pose is at x = (k mod CYCLE) × STEP_M (Motive's x = PX4's x for a y-up Motive)."""
CYCLE = 5000
CPU_BUDGET = 0.05
PI_CLASS = next(
    (
        p / "shared" / "tools" / "pi-class"
        for p in Path(__file__).resolve().parents
        if (p / "shared" / "tools" / "pi-class").exists()
    ),
    Path("../shared/tools/pi-class"),
)
"""The project's Pi-class CPU budget tool (``../shared/tools/pi-class`` from the checkout, or above)."""


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# ---------------------------------------------------------------------------- the bridge's process


def run_bridge(natnet_port: int, mavlink_port: int, warmup_s: float, seconds: float, idle: bool = False) -> None:
    """The bridge as the vehicle's part runs it; prints its CPU over the window as JSON."""
    import asyncio

    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

    from tiltx_mission.mocap.bridge import MavsdkVisionSink, VisionBridge
    from tiltx_mission.mocap.config import BodyMap, MocapConfig
    from tiltx_mission.mocap.natnet_client import NatNetClient

    cfg = MocapConfig(
        server_address="127.0.0.1", local_address="127.0.0.1", use_multicast=False, command_port=natnet_port,
        bodies=[BodyMap(frame="U", name="TiltX_UAV", id=1)],
    )  # fmt: skip

    async def go() -> dict[str, float]:
        md = Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))
        await md.add_any_connection(f"udpin://127.0.0.1:{mavlink_port}")
        system = await md.first_autopilot(20.0)
        assert system is not None, "no PX4 peer"
        client = NatNetClient(cfg)
        bridge = VisionBridge(cfg, MavsdkVisionSink(system))
        bridge.attach(client)
        await asyncio.to_thread(client.start, 10.0)
        try:
            while bridge.status().sent == 0 and not idle:
                await asyncio.sleep(0.01)
            await asyncio.sleep(warmup_s)
            t0, c0, s0 = time.monotonic(), os.times(), bridge.status().sent
            await asyncio.sleep(seconds)
            t1, c1, st = time.monotonic(), os.times(), bridge.status()
            return {
                "wall_s": t1 - t0,
                "cpu_s": (c1.user - c0.user) + (c1.system - c0.system),
                "sent": st.sent - s0,
                "refused": sum(st.refused.values()),
                "sink_errors": st.sink_errors,
            }
        finally:
            client.stop()
            md.destroy()

    print(json.dumps(asyncio.run(go())), flush=True)


# ---------------------------------------------------------------------------- Motive and PX4


class Px4Peer:
    """An autopilot on UDP: beats at 1 Hz to MAVSDK's port, stamps each VISION_POSITION_ESTIMATE."""

    def __init__(self, mavsdk_port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.to = ("127.0.0.1", mavsdk_port)
        self.mav = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        self.mav.robust_parsing = True
        self.arrivals: list[tuple[float, float]] = []  # (receive monotonic, x)
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=f, daemon=True) for f in (self._beat, self._receive)]

    def start(self) -> Px4Peer:
        for t in self._threads:
            t.start()
        return self

    def _beat(self) -> None:
        hb = mav.MAVLink_heartbeat_message(
            mav.MAV_TYPE_QUADROTOR,
            mav.MAV_AUTOPILOT_PX4,
            mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            0,
            mav.MAV_STATE_STANDBY,
            3,
        )
        while not self._stop.is_set():
            self.sock.sendto(hb.pack(self.mav), self.to)
            self._stop.wait(1.0)

    def _receive(self) -> None:
        while not self._stop.is_set():
            try:
                data, _ = self.sock.recvfrom(65536)
            except (TimeoutError, OSError):
                continue
            now = time.monotonic()
            for m in self.mav.parse_buffer(data) or []:
                if m.get_type() == "VISION_POSITION_ESTIMATE":
                    self.arrivals.append((now, m.x))

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        self.sock.close()


def loopback_floor_ms(n: int = 2000) -> float:
    """Median one-way time of a NatNet-sized datagram between two sockets here."""
    a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    b.bind(("127.0.0.1", 0))
    pkt = frame_packet(1, [RigidBodySample(1, (0.0, 1.0, 0.0), (1.0, 0.0, 0.0, 0.0), True, "TiltX_UAV")], (4, 1))
    out = []
    try:
        for _ in range(n):
            t = time.monotonic()
            a.sendto(pkt, b.getsockname())
            b.recvfrom(65536)
            out.append(time.monotonic() - t)
    finally:
        a.close()
        b.close()
    return statistics.median(out) * 1e3


def one_rate(rate_hz: float, seconds: float, pi_quota: float | None) -> dict[str, float]:
    warmup = 1.5
    srv = FakeMotiveServer([RigidBodySample(1, (0.0, 1.0, 0.0), (1.0, 0.0, 0.0, 0.0), True, "TiltX_UAV")])
    mav_port = free_port()
    peer = Px4Peer(mav_port)
    sent_at: dict[int, float] = {}
    cmd = [sys.executable, __file__, "--role", "bridge", "--natnet-port", "0", "--mavlink-port", str(mav_port)]
    with srv:
        cmd[cmd.index("--natnet-port") + 1] = str(srv.command_port)
        cmd += ["--warmup", str(warmup), "--seconds", str(seconds), *(["--idle"] if rate_hz == 0 else [])]
        if pi_quota is not None:
            cmd = [str(PI_CLASS), "--quota", f"{pi_quota:g}", "--", *cmd]
        peer.start()
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            t_end = time.monotonic() + 60.0
            while not srv.connected.is_set():
                if time.monotonic() > t_end or proc.poll() is not None:
                    raise SystemExit(f"the bridge did not connect: {proc.stderr.read() if proc.stderr else ''}")
                time.sleep(0.02)
            if rate_hz == 0:  # the baseline: connected, no frames
                proc.wait(timeout=seconds + warmup + 60.0)
            period = 1.0 / rate_hz if rate_hz else 0.0
            k = 0
            nxt = time.monotonic()
            while proc.poll() is None:
                k += 1
                x = (k % CYCLE) * STEP_M
                body = [RigidBodySample(1, (x, 1.0, 0.0), (1.0, 0.0, 0.0, 0.0), True, "TiltX_UAV", 0.0004)]
                sent_at[k % CYCLE] = time.monotonic()
                srv.send_frame(body, timestamp_s=k * period)
                nxt += period
                delay = nxt - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                else:
                    nxt = time.monotonic()  # behind: no burst
            out, err = proc.communicate(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
            peer.close()
    lines = [line for line in out.splitlines() if line.startswith("{")]
    if not lines:
        raise SystemExit(f"the bridge's process printed no figures:\n{err[-2000:]}")
    child = json.loads(lines[-1])
    # the window: the arrivals in the last `seconds` before the bridge stopped (its own window)
    arrivals = peer.arrivals
    if rate_hz == 0:
        return {
            "rate_hz": 0.0,
            "cpu_share": child["cpu_s"] / child["wall_s"],
            "throttle": err.strip().splitlines()[-1] if pi_quota is not None and err.strip() else "",
        }
    t_last = arrivals[-1][0]
    window = [(t, x) for t, x in arrivals if t_last - seconds <= t]
    lat = sorted((t - sent_at[round(x / STEP_M) % CYCLE]) * 1e3 for t, x in window)
    lat = [v for v in lat if v >= 0]
    return {
        "rate_hz": rate_hz,
        "latency_ms_p50": statistics.median(lat),
        "latency_ms_p99": lat[min(len(lat) - 1, int(0.99 * len(lat)))],
        "received_hz": len(window) / seconds,
        "cpu_share": child["cpu_s"] / child["wall_s"],
        "sent_hz": child["sent"] / child["wall_s"],
        "refused": child["refused"],
        "sink_errors": child["sink_errors"],
        "throttle": err.strip().splitlines()[-1] if pi_quota is not None and err.strip() else "",
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--role", choices=("bench", "bridge"), default="bench")
    ap.add_argument("--natnet-port", type=int, default=0)
    ap.add_argument("--mavlink-port", type=int, default=0)
    ap.add_argument("--warmup", type=float, default=1.5)
    ap.add_argument("--idle", action="store_true", help="(the bridge's role) measure with no frames coming")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rates", default="100,240,360", help="offered Motive rates, Hz")
    ap.add_argument("--pi-class", type=float, nargs="?", const=25.0, default=None, metavar="PCT")
    a = ap.parse_args()
    if a.role == "bridge":
        run_bridge(a.natnet_port, a.mavlink_port, a.warmup, a.seconds, a.idle)
        return
    if a.pi_class is not None and not (PI_CLASS.exists() and shutil.which("sh")):
        raise SystemExit(f"--pi-class needs {PI_CLASS}")
    floor = loopback_floor_ms()
    load = os.getloadavg()
    where = f" under pi-class --quota {a.pi_class:g}" if a.pi_class is not None else ""
    print(
        f"mocap bridge{where}: {a.seconds:g} s per rate; load {load[0]:.2f} {load[1]:.2f}; loopback floor {floor:.3f} ms"
    )
    print(
        f"{'Motive':>7} {'PX4 got':>8} {'ratio':>6} {'lat p50':>8} {'p99':>7} {'p99/period':>10} {'p50/floor':>9} {'CPU':>7} {'/5 %':>5}"
    )
    idle = one_rate(0.0, a.seconds, a.pi_class)
    print(f"{'idle':>7} (MAVSDK and NatNet connected, no frames): CPU {100 * idle['cpu_share']:.2f} % of a core")
    for r in (float(x) for x in a.rates.split(",")):
        f = one_rate(r, a.seconds, a.pi_class)
        period_ms = 1e3 / r
        print(
            f"{r:5.0f} Hz {f['received_hz']:6.1f} Hz {f['received_hz'] / r:6.3f} {f['latency_ms_p50']:6.2f} ms "
            f"{f['latency_ms_p99']:5.2f} ms {f['latency_ms_p99'] / period_ms:10.2f} {f['latency_ms_p50'] / floor:9.1f} "
            f"{100 * f['cpu_share']:5.2f} % {f['cpu_share'] / CPU_BUDGET:5.2f}"
            + (f"  refused {f['refused']}" if f["refused"] else "")
            + (f"  sink errors {f['sink_errors']}" if f["sink_errors"] else "")
        )
        if f["throttle"]:
            print(f"        pi-class: {f['throttle']}")


if __name__ == "__main__":
    main()
