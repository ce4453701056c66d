"""Live Foxglove benchmarks (issue 27; figures in docs/foxglove_live.md and the README).

``--part sdk`` — foxglove-sdk for the project's needs, each figure beside ours in the same run:
   import time and memory; CPU per state record of the 3-D scene (the geometry, then the SDK's
   typed messages and protobuf encoding against the JSON encoding of the same content) and the
   records' sizes; the SDK's own WebSocket server against ours, CPU per message with one client
   (in another process) subscribed to everything; the SDK's MCAP writer against ours.

``--part run`` — ``run missions/wall_inspection.yaml --foxglove PORT`` at time scale 1, the
   simulators in their own processes (as on the Pi, bench_supervisor's way), the same run with no
   Foxglove client, with one client (another process) subscribed to every channel for the whole
   run, and with a client that connects, takes one message and leaves every 2 s: the supervisor's
   CPU per second of mission, the controller's tick jitter (how late each tick's goals went out on
   the bus while the arm moves), and what the client received (the frames and the scene: rate per 1 s window,
   longest gap). Runs are interleaved (``--repeats N``).

    .venv/bin/python benchmarks/bench_foxglove_live.py [--part sdk|run|all] [--repeats 2]

Needs the test extra (the ``protobuf`` package, for the JSON comparison).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import itertools
import json
import math
import os
import resource
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
WALL = ROOT / "missions" / "wall_inspection.yaml"
sys.path.insert(0, str(ROOT / "tests"))


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# ---------------------------------------------------------------------------- part sdk


def _sample() -> tuple[Any, Any, Any, dict[str, Any]]:
    from tiltx_mission.flightlog.bench import sample
    from tiltx_mission.messages import VehicleState
    from tiltx_mission.profile import default_profile

    vs = VehicleState(
        t_s=1.0, connected=True, position_ned_m=(3.5, 0.1, -2.0), attitude_q=(0.99, 0.01, 0.02, 0.1), yaw_rad=0.2
    )
    wall = {"target_ned_m": [4.0, 0.0, -2.0], "direction_ned": [1.0, 0.0, 0.0], "hover_ned_m": [3.6, 0.0, -2.04]}
    return default_profile(), vs, sample(), wall


OLD_COMMIT = "4cf4c8a"
"""The last commit whose flight log wrote the Foxglove channels as JSON."""


def _old_json_scene(profile: Any) -> Any:
    """The JSON encoder of :data:`OLD_COMMIT` (``git show``), for a side-by-side figure; None
    without the repository's history."""
    import importlib.util

    try:
        src = subprocess.run(
            ["git", "-C", str(ROOT), "show", f"{OLD_COMMIT}:tiltx_mission/flightlog/foxglove.py"],
            capture_output=True, text=True, check=True,
        ).stdout  # fmt: skip
    except (OSError, subprocess.CalledProcessError):
        return None
    path = Path(tempfile.mkdtemp()) / "foxglove_json_before.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("foxglove_json_before", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.FoxgloveScene(profile)


def _per_call_us(fn: Any, n: int) -> float:
    best = math.inf
    for _ in range(3):
        t = time.thread_time()
        for i in range(n):
            fn(i)
        best = min(best, (time.thread_time() - t) / n * 1e6)
    return best


def bench_sdk(n: int) -> None:
    code = (
        "import time, resource; c = time.process_time(); w = time.perf_counter(); "
        "r0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss; import foxglove, foxglove.messages, "
        "foxglove.channels; print(time.process_time() - c, time.perf_counter() - w, "
        "resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - r0)"
    )
    runs = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True) for _ in range(3)]
    cpu, wall, rss = (min(float(r.stdout.split()[i]) for r in runs) for i in range(3))
    print("1. foxglove-sdk on this machine (x86_64; PyPI also has aarch64 and armv7l wheels, docs/foxglove_live.md)")
    print(
        f"   import foxglove (+messages, channels): {cpu * 1e3:.0f} ms CPU, {wall * 1e3:.0f} ms wall, +{rss / 1024:.1f} MB RSS"
    )

    from foxglove_helpers import decode

    from tiltx_mission.flightlog import foxglove as fx

    prof, vs, ms, wall_ = _sample()
    scene = fx.FoxgloveScene(prof)
    t0 = 1_700_000_000_000_000_000
    scene.force_keyframe()
    frames_m, scene_m = scene.messages([vs], [ms], [t0], [wall_])
    full = (frames_m[0].encode(), scene_m[0].encode())
    # the same content as JSON (what the log wrote before): the protobuf decoded to Foxglove's JSON shape
    as_json = (
        decode("foxglove.FrameTransforms", fx.schema_bytes(fx.FRAMES_TOPIC), full[0]),
        decode("foxglove.SceneUpdate", fx.schema_bytes(fx.SCENE_TOPIC), full[1]),
    )
    dumps = json.JSONEncoder(separators=(",", ":"), allow_nan=False).encode

    def geometry(i: int) -> None:  # the numpy part alone: the arrays the messages are made of
        import numpy as np

        pos = np.array([vs.position_ned_m], dtype=float)
        att = np.array([vs.attitude_q], dtype=float)
        q = fx.quaternion_u_in_ned(pos, att, np.array([vs.yaw_rad]))
        m, c = ms.measured, ms.commanded
        cfg = np.array(
            [
                [m.tilt_rad, m.extension_m, m.kappa_per_m, m.phi_rad],
                [c.tilt_rad, c.extension_m, c.kappa_per_m, c.phi_rad],
            ]
        )
        fx.arm_links(scene.model, cfg[:1])
        scene.model.backbone_points_u(cfg[:, 0], cfg[:, 1], cfg[:, 2], cfg[:, 3], n=fx.BACKBONE_POINTS)
        del q

    def sdk_full(i: int) -> None:
        scene.force_keyframe()
        f, s = scene.messages([vs], [ms], [t0 + i], [wall_])
        f[0].encode(), s[0].encode()

    def sdk_arm(i: int) -> None:
        scene.encode(vs, ms, t0 + i, wall_)

    def sdk_one_full(i: int) -> None:
        scene.force_keyframe()
        scene.encode(vs, ms, t0 + i, wall_)

    old = _old_json_scene(prof)
    geo = _per_call_us(geometry, n)
    full_us = _per_call_us(sdk_full, n)
    one_full_us = _per_call_us(sdk_one_full, n)
    arm_us = _per_call_us(sdk_arm, n)
    js = _per_call_us(lambda i: (dumps(as_json[0]).encode(), dumps(as_json[1]).encode()), n)
    sizes_json = (len(dumps(as_json[0])), len(dumps(as_json[1])))
    print("2. one state record's 3-D scene, CPU of this thread per record (best of 3)")
    print(f"   batched numpy geometry of one record              {geo:7.1f} µs")
    print(
        f"   that + SDK messages + protobuf, full scene        {full_us:7.1f} µs  (the assembly and encoding: {full_us - geo:.0f} µs)"
    )
    print(f"   FoxgloveScene.encode (one-record form), full      {one_full_us:7.1f} µs  (what a run does)")
    print(
        f"   FoxgloveScene.encode (one-record form), arm only  {arm_us:7.1f} µs  (the usual record: vehicle and target once a second)"
    )
    print(f"   JSON encoding of the same full scene alone        {js:7.1f} µs  (+ building its dicts, not counted)")
    if old is not None:

        def old_full(i: int) -> None:
            old._count = 0  # its keyframe: every tenth record
            old.encode(vs, ms, t0 + i, wall_)

        def old_arm(i: int) -> None:
            old._count = 1
            old.encode(vs, ms, t0 + i, wall_)

        print(
            f"   the JSON encoder of commit {OLD_COMMIT[:7]} (before): full scene {_per_call_us(old_full, n):7.1f} µs, "
            f"arm only {_per_call_us(old_arm, n):7.1f} µs"
        )
    print(
        f"   sizes: frames {len(full[0])} B protobuf / {sizes_json[0]} B JSON, full scene {len(full[1])} B / {sizes_json[1]} B"
    )
    _bench_servers(full, n)
    _bench_writers(full, n)


def _client_process(url: str, seconds: float, out: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, __file__, "--client", url, "--client-seconds", str(seconds), "--client-out", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


def _bench_servers(full: tuple[bytes, bytes], n: int) -> None:
    import foxglove
    from foxglove import Schema
    from foxglove.channels import SceneUpdateChannel

    from tiltx_mission.foxglove_live import FoxgloveLiveServer

    print("3. WebSocket server, one client (another process) subscribed: process CPU per scene message sent")
    rate_hz = 200.0  # as fast as a loaded machine keeps up steadily; 20 per state record at 10 Hz
    tmp = Path(tempfile.mkdtemp())
    try:
        # the SDK's server (its Rust threads: the whole process's CPU is counted)
        srv = foxglove.start_server(host="127.0.0.1", port=0)
        ch = SceneUpdateChannel("/foxglove/scene")
        raw = foxglove.Channel(
            "/raw",
            schema=Schema(name="foxglove.SceneUpdate", encoding="protobuf", data=b""),
            message_encoding="protobuf",
        )
        del ch
        c0 = _cpu_s()
        for _ in range(n):  # its baseline: the same loop, nobody to send to
            time.sleep(1 / rate_hz)
        sdk_base = (_cpu_s() - c0) / n * 1e6
        out = tmp / "sdk.json"
        client = _client_process(f"ws://127.0.0.1:{srv.port}", n / rate_hz + 6.0, out)
        time.sleep(5.0)
        c0 = _cpu_s()
        for i in range(n):
            raw.log(full[1], log_time=i)
            time.sleep(1 / rate_hz)
        sdk_cpu = (_cpu_s() - c0) / n * 1e6
        client.wait(30)
        sdk_got = json.loads(out.read_text())["counts"].get("/raw", 0)
        srv.stop()

        async def ours() -> tuple[float, int]:
            async with FoxgloveLiveServer("127.0.0.1", 0) as s:
                cid = s.add_channel(
                    "/raw",
                    encoding="protobuf",
                    schema_name="foxglove.SceneUpdate",
                    schema=b"",
                    schema_encoding="protobuf",
                    latest_only=False,
                )
                out2 = tmp / "ours.json"
                cl = _client_process(s.url, n / rate_hz + 6.0, out2)
                await asyncio.sleep(5.0)
                c0 = _cpu_s()
                for i in range(n):
                    s.publish(cid, i, full[1])
                    await asyncio.sleep(1 / rate_hz)
                cpu = (_cpu_s() - c0) / n * 1e6
                while cl.poll() is None:
                    await asyncio.sleep(0.1)
                return cpu, json.loads(out2.read_text())["counts"].get("/raw", 0)

        # a baseline in the same run: the same loop publishing to nobody
        async def idle() -> float:
            c0 = _cpu_s()
            for _ in range(n):
                await asyncio.sleep(1 / rate_hz)
            return (_cpu_s() - c0) / n * 1e6

        base = asyncio.run(idle())
        our_cpu, our_got = asyncio.run(ours())
        print(f"   foxglove-sdk's server (Rust threads)   {sdk_cpu - sdk_base:6.1f} µs  ({sdk_got} of {n} received; "
              f"its loop alone {sdk_base:.0f} µs, subtracted)")  # fmt: skip
        print(f"   ours (websockets, in the event loop)   {our_cpu - base:6.1f} µs  ({our_got} of {n} received; "
              f"the asyncio loop alone {base:.0f} µs, subtracted)")  # fmt: skip
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _bench_writers(full: tuple[bytes, bytes], n: int) -> None:
    import foxglove
    from foxglove import Schema

    from tiltx_mission.flightlog import foxglove as fx
    from tiltx_mission.flightlog.writer import FlightLogWriter

    print("4. MCAP writers, CPU per record of the scene's two (this thread)")
    with tempfile.TemporaryDirectory() as d:
        w = FlightLogWriter(Path(d) / "ours.mcap")
        ours = _per_call_us(lambda i: w.write_foxglove_encoded(i, full[0], full[1], flush=True), n)
        w.close()
        sdk_w = foxglove.open_mcap(str(Path(d) / "sdk.mcap"), allow_overwrite=True)
        a = foxglove.Channel(
            "/f",
            schema=Schema(name="foxglove.FrameTransforms", encoding="protobuf", data=fx.schema_bytes(fx.FRAMES_TOPIC)),
            message_encoding="protobuf",
        )
        b = foxglove.Channel(
            "/s",
            schema=Schema(name="foxglove.SceneUpdate", encoding="protobuf", data=fx.schema_bytes(fx.SCENE_TOPIC)),
            message_encoding="protobuf",
        )
        sdk = _per_call_us(lambda i: (a.log(full[0], log_time=i), b.log(full[1], log_time=i)), n)
        sdk_flush = _per_call_us(
            lambda i: (a.log(full[0], log_time=i), b.log(full[1], log_time=i), sdk_w.flush()), n // 4
        )
        sdk_w.close()
    print(f"   ours (unchunked, flushed to the OS after the pair)  {ours:6.1f} µs")
    print(f"   foxglove-sdk open_mcap (zstd chunks of 1 MiB)       {sdk:6.1f} µs  (a SIGKILL loses the open chunk)")
    print(f"   foxglove-sdk, flush() after each pair               {sdk_flush:6.1f} µs  (a chunk per pair)")


# ---------------------------------------------------------------------------- part run


async def _client(url: str, seconds: float, out: Path, churn: bool) -> None:
    from tiltx_mission.foxglove_live.client import FoxgloveClient

    times: dict[str, list[float]] = {}
    counts: dict[str, int] = {}
    visits = 0
    t_end = time.monotonic() + seconds
    loop = asyncio.get_running_loop()
    deadline = loop.time() + seconds
    while time.monotonic() < t_end:
        try:
            async with asyncio.timeout_at(deadline), FoxgloveClient(url) as c:
                await c.subscribe()
                async for m in c.messages():
                    counts[m.topic] = counts.get(m.topic, 0) + 1
                    times.setdefault(m.topic, []).append(time.monotonic())
                    if churn:
                        break
            visits += 1
            if churn:
                await asyncio.sleep(2.0)
        except TimeoutError:
            break
        except Exception:  # not up yet, or the run ended
            if visits and not churn:
                break
            await asyncio.sleep(0.2)
    out.write_text(json.dumps({"counts": counts, "times": times, "visits": visits}))


def _jitter(late: list[float]) -> tuple[float, float, float, int]:
    """(median, p99, max in ms, ticks) of how late each moving tick's goals went out on the bus
    after the tick's own time (wall: the runs are at time scale 1)."""
    if not late:
        return math.nan, math.nan, math.nan, 0
    d = sorted(late)
    return d[len(d) // 2] * 1e3, d[int(0.99 * (len(d) - 1))] * 1e3, d[-1] * 1e3, len(d)


class _Account:
    """CPU of the event loop's thread spent on the live clients, call by call (``thread_time``
    around each synchronous part): the scene encodings the flight log did not need, the feed's
    ``state``/``record``, and each ``send`` of the live server (a send that does not suspend,
    as a small message on loopback does not, counts exactly)."""

    def __init__(self) -> None:
        self.cpu = {"scene encodings for the live feed": 0.0, "feed state/record": 0.0, "sends": 0.0}

    def install(self, sup: Any) -> Any:
        from tiltx_mission.foxglove_live import feed, server

        acct = self
        orig_scene = sup._scene_record

        def scene_record(vs: Any, ms: Any, live: Any) -> Any:
            log_due = sup.log is not None and sup.log.foxglove_due()
            t = time.thread_time()
            out = orig_scene(vs, ms, live)
            if not log_due and out[0] is not None:
                acct.cpu["scene encodings for the live feed"] += time.thread_time() - t
            return out

        sup._scene_record = scene_record

        def timed(fn: Any, key: str) -> Any:
            def wrapper(*a: Any, **k: Any) -> Any:
                t = time.thread_time()
                try:
                    return fn(*a, **k)
                finally:
                    acct.cpu[key] += time.thread_time() - t

            return wrapper

        feed.LiveFeed.state = timed(feed.LiveFeed.state, "feed state/record")  # type: ignore[method-assign]
        feed.LiveFeed.record = timed(feed.LiveFeed.record, "feed state/record")  # type: ignore[method-assign]
        orig_loop = server.FoxgloveLiveServer._send_loop

        async def send_loop(self: Any, ws: Any, client: Any) -> None:
            send = ws.send

            async def timed_send(data: Any) -> None:
                t = time.thread_time()
                co = send(data)
                acct.cpu["sends"] += time.thread_time() - t
                t = time.thread_time()
                try:
                    await co
                finally:
                    acct.cpu["sends"] += time.thread_time() - t

            ws.send = timed_send
            await orig_loop(self, ws, client)

        server.FoxgloveLiveServer._send_loop = send_loop  # type: ignore[method-assign]
        return (feed.LiveFeed.state, feed.LiveFeed.record, orig_loop)


def _one_run(mode: str, tmp: Path) -> dict[str, Any]:
    from tiltx_mission.foxglove_live import feed, server
    from tiltx_mission.mission.plan import load_mission
    from tiltx_mission.supervisor.supervisor import RunOptions, Supervisor

    saved = (feed.LiveFeed.state, feed.LiveFeed.record, server.FoxgloveLiveServer._send_loop)

    exe = shutil.which("tiltx-mission") or str(Path(sys.executable).with_name("tiltx-mission"))
    port = _free_port(socket.SOCK_DGRAM)
    link = tmp / f"ttyDXL-{mode}"
    procs = [
        subprocess.Popen([exe, "sim-vehicle", "--mavlink", f"udpout://127.0.0.1:{port}"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL),
        subprocess.Popen([exe, "servo", "emulate", "--link", str(link), "--return-delay-us", "0"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL),
    ]  # fmt: skip
    client = None
    out = tmp / f"client-{mode}-{time.monotonic_ns()}.json"
    try:
        for _ in range(600):  # the emulator's pty link (slow to come on a loaded machine)
            if link.exists():
                break
            time.sleep(0.05)
        else:
            raise RuntimeError(f"the servo emulator made no {link} in 30 s")
        fox_port = _free_port()
        opts = RunOptions(vehicle_url=f"udpin://127.0.0.1:{port}", servo_port=str(link), confirm_real_hardware=True,
                          log_path=tmp / f"{mode}.mcap", link=True, link_port=0, auto_confirm=True, progress=False,
                          foxglove=("127.0.0.1", fox_port))  # fmt: skip
        sup = Supervisor(load_mission(WALL), opts)
        acct = _Account()
        acct.install(sup)
        if mode != "none":
            client = subprocess.Popen(
                [sys.executable, __file__, "--client", f"ws://127.0.0.1:{fox_port}", "--client-seconds", "400",
                 "--client-out", str(out)] + (["--churn"] if mode == "churn" else []),
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            )  # fmt: skip
        late: list[float] = []
        marks: dict[str, tuple[float, float]] = {}
        run_executor = sup._run_executor

        async def timed_executor() -> None:
            def on_tick(tick: Any) -> None:
                if tick.move is not None:
                    late.append(tick.t_s - tick.tick_t_s)

            sup.controller.add_listener(on_tick)
            marks["first_step"] = (_cpu_s(), sup.clock.now())
            try:
                await run_executor()
            finally:
                marks["end"] = (_cpu_s(), sup.clock.now())

        sup._run_executor = timed_executor  # type: ignore[method-assign]
        code = asyncio.run(sup.run())
        (ca, ta), (cb, tb) = marks["first_step"], marks["end"]
        med, p99, worst, n = _jitter(late)
        res: dict[str, Any] = {"mode": mode, "outcome": code.name.lower(), "cpu_pct": 100 * (cb - ca) / (tb - ta),
                               "mission_s": tb - ta, "late_med_ms": med, "late_p99_ms": p99, "late_max_ms": worst,
                               "ticks": n, "overruns": sup.controller.overruns,
                               "accounted": {k: 100 * v / (tb - ta) for k, v in acct.cpu.items()}}  # fmt: skip
    finally:
        feed.LiveFeed.state, feed.LiveFeed.record, server.FoxgloveLiveServer._send_loop = saved  # type: ignore[method-assign]
        if client is not None:
            with contextlib.suppress(subprocess.TimeoutExpired):
                client.wait(timeout=15)
            client.kill()
        for p in procs:
            p.send_signal(signal.SIGINT)
        for p in procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=5)
            p.kill()
    if client is not None and out.exists():
        got = json.loads(out.read_text())
        res["visits"] = got["visits"]
        for topic in ("/foxglove/frames", "/foxglove/scene"):
            t = got["times"].get(topic, [])
            if len(t) < 2:
                res[topic] = "none"
                continue
            windows = [sum(1 for x in t if s <= x < s + 1.0) for s in [t[0] + k for k in range(int(t[-1] - t[0]))]]
            gaps = [b - a for a, b in itertools.pairwise(t)]
            res[topic] = (
                f"{len(t)} msgs, {len(t) / (t[-1] - t[0]):.2f} Hz mean, 1 s windows: min {min(windows)} median "
                f"{statistics.median(windows):g} ({sum(w >= 10 for w in windows)}/{len(windows)} with >= 10), "
                f"longest gap {max(gaps) * 1e3:.0f} ms"
            )
    return res


def bench_run(repeats: int, modes: list[str]) -> None:
    print("5. run wall_inspection --foxglove PORT at time scale 1 (simulators in other processes)")
    results: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as d:
        for rep in range(repeats):
            for mode in modes:
                r = _one_run(mode, Path(d))
                results.append(r)
                print(f"   [{rep + 1}] {mode:<6} {r['outcome']}: supervisor {r['cpu_pct']:.2f} % of a core over "
                      f"{r['mission_s']:.0f} s; goals late on the bus: median {r['late_med_ms']:.2f} ms, p99 "
                      f"{r['late_p99_ms']:.2f} ms, max {r['late_max_ms']:.1f} ms ({r['ticks']} moving ticks, "
                      f"{r['overruns']} overruns)", flush=True)  # fmt: skip
                for topic in ("/foxglove/frames", "/foxglove/scene"):
                    if topic in r:
                        print(f"          {topic}: {r[topic]}", flush=True)
                acc = r["accounted"]
                if mode != "none":
                    print(f"          accounted to the live client: {sum(acc.values()):.3f} % of a core = "
                          + ", ".join(f"{k} {v:.3f} %" for k, v in acc.items()), flush=True)  # fmt: skip
                if "visits" in r and mode == "churn":
                    print(f"          {r['visits']} visits (connect, one message, leave)", flush=True)
    by = {m: [r["cpu_pct"] for r in results if r["mode"] == m] for m in modes}
    base = statistics.median(by["none"])
    for m in modes:
        if m != "none":
            acc = statistics.median(sum(r["accounted"].values()) for r in results if r["mode"] == m)
            print(f"   {m}: {statistics.median(by[m]) - base:+.2f} % of a core against no client (medians of the "
                  f"whole process, noisy), {acc:.3f} % accounted call by call (target <= 0.5 %)")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--part", choices=["sdk", "run", "all"], default="all")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--modes", default="none,one,churn")
    ap.add_argument("-n", type=int, default=2000)
    ap.add_argument("--client", help=argparse.SUPPRESS)
    ap.add_argument("--client-seconds", type=float, default=60.0, help=argparse.SUPPRESS)
    ap.add_argument("--client-out", help=argparse.SUPPRESS)
    ap.add_argument("--churn", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.client:
        asyncio.run(_client(args.client, args.client_seconds, Path(args.client_out), args.churn))
        return
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    if args.part in ("sdk", "all"):
        bench_sdk(args.n)
    if args.part in ("run", "all"):
        bench_run(args.repeats, args.modes.split(","))


if __name__ == "__main__":
    main()
