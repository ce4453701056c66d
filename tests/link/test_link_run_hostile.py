"""Issue 28 through a real run: ``tiltx-mission run wall_inspection.yaml`` on the simulators at
time scale 2, with an operator and an observer token file, waiting at its confirm while hostile
clients work on its link. What the issue's tester saw is checked where they saw it: the run's
console (stdout and stderr), its flight log, and what a dashboard gets over the link."""

from __future__ import annotations

import asyncio
import itertools
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from link_helpers import FORGED, HOSTILE, LiveRun, dumps, raw_request, strings_in, unsafe
from supervisor_helpers import ROOT, audit_log
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

from tiltx_mission.dashboard.model import DashboardModel
from tiltx_mission.flightlog import read_typed
from tiltx_mission.flightlog.reader import read_log
from tiltx_mission.link import LinkClient, write_token_file
from tiltx_mission.link.server import MAX_REFUSED_COMMANDS, REFUSALS_REPORTED
from tiltx_mission.messages import CommandKind, OperatorCommand, RunState, StateMsg
from tiltx_mission.supervisor.supervisor import PUBLISH_MIN_WALL_S, PUBLISH_PERIOD_S

pytestmark = pytest.mark.slow

WALL = ROOT / "missions" / "wall_inspection.yaml"
SCALE = 2.0


class Watcher:
    """An operator's dashboard on the run's link: every item it gets (with its arrival time),
    applied to a real :class:`DashboardModel` as the dashboard would."""

    def __init__(self, url: str, token_file: Path) -> None:
        self.client = LinkClient(url, token_file=token_file, backoff_initial_s=0.1, backoff_max_s=0.5)
        self.items: list[tuple[float, Any]] = []
        self.model = DashboardModel(clock=time.monotonic)
        self._task: asyncio.Task[None] | None = None

    async def start(self) -> None:
        async def read() -> None:
            async for item in self.client:
                self.items.append((time.monotonic(), item))
                self.model.apply(item)

        self._task = asyncio.create_task(read())

    def state(self) -> RunState | None:
        return self.model.mission.state if self.model.mission is not None else None

    def state_times(self, since: float, until: float) -> list[float]:
        return [t for t, item in self.items if isinstance(item, StateMsg) and since <= t <= until]

    async def until(self, cond: Any, what: str, timeout_s: float = 120.0) -> None:
        end = time.monotonic() + timeout_s
        while not cond():
            if time.monotonic() > end:
                raise AssertionError(f"timed out waiting for {what}")
            await asyncio.sleep(0.05)

    async def close(self) -> None:
        await self.client.close()
        if self._task is not None:
            self._task.cancel()


def tokens(tmp_path: Path, operator_mode: int = 0o600) -> tuple[Path, Path]:
    op, ob = tmp_path / "op.tok", tmp_path / "ob.tok"
    write_token_file(op)
    write_token_file(ob)
    op.chmod(operator_mode)
    return op, ob


async def abort_and_end(run: LiveRun, watcher: Watcher, operator: str = "test") -> int:
    reply = await watcher.client.send_command(OperatorCommand(command=CommandKind.abort, operator=operator))
    assert reply.accepted, reply
    code = await asyncio.to_thread(run.wait, 180)
    await watcher.close()
    return code


async def test_client_text_never_reaches_the_console_the_log_or_a_dashboard_unescaped(tmp_path: Path) -> None:
    """Every field a client can set, with ESC, CR, LF, C1, DEL, bidi overrides and isolates, line
    separators: from an observer (field names, the envelope's keys, wrong values, its operator
    name) and from the operator (the type tag, keys of a message that is not a command, the
    command kind, the operator name of accepted commands, the abort's), and an Origin header
    with 8-bit controls. The operator token file is world-readable (finding 4): the run says so."""
    op_file, ob_file = tokens(tmp_path, operator_mode=0o644)
    op_tok, ob_tok = op_file.read_text().strip(), ob_file.read_text().strip()
    log = tmp_path / "run.mcap"
    run = LiveRun(WALL, log, "--token-file", str(op_file), "--observer-token-file", str(ob_file), time_scale=SCALE)
    watcher = Watcher(run.url, op_file)
    try:
        await watcher.start()
        await watcher.until(lambda: watcher.state() == RunState.waiting_confirm, "the confirmation prompt")
        auth = {"Authorization": f"Bearer {ob_tok}"}
        # an observer: everything answered with a refusal reply (7 per text: budget 20 per connection)
        for evil in HOSTILE:
            async with connect(run.url, additional_headers=auth, proxy=None) as ws:
                for raw in (
                    dumps({"type": "command", "command": {"command": "pause", evil: 1}}),
                    dumps({"type": "command", "command": {"command": "pause"}, evil: 1}),
                    dumps({"type": "command", "command": {"command": "confirm", "step": evil}}),
                    dumps({"type": "command", "command": {"command": "abort", "operator": evil}}),
                    dumps({"type": "command", "command": {"command": "pause", "operator": [evil]}}),
                ):
                    await ws.send(raw)
                replies = 0
                while replies < 5:
                    replies += json.loads(await asyncio.wait_for(ws.recv(), 10))["type"] == "reply"
        # the operator: messages that close the connection, and accepted commands named with the text
        auth = {"Authorization": f"Bearer {op_tok}"}
        for evil in HOSTILE:
            for raw in (
                dumps({"type": evil}),
                dumps({"type": "state", "vehicle": {evil: 1}}),
                dumps({"type": "command", "command": {"command": evil}}),
            ):
                async with connect(run.url, additional_headers=auth, proxy=None) as ws:
                    await ws.send(raw)
                    with pytest.raises(ConnectionClosed):
                        while True:
                            await asyncio.wait_for(ws.recv(), 10)
            for kind in ("pause", "resume"):
                reply = await watcher.client.send_command(OperatorCommand(command=CommandKind(kind), operator=evil))
                assert reply.accepted, reply
        status, _ = await raw_request(run.port, b"Origin: http://\x9b2J\xe2\x80\xae.example\r\n")
        assert status == 403
        code = await abort_and_end(run, watcher, operator=FORGED)
    finally:
        run.kill()
        await watcher.close()
    assert code == 3  # aborted by the operator
    out = run.output()
    # the console: one line per line, nothing that moves the cursor or clears the screen
    assert not [line for line in out if unsafe(line)], [line for line in out if unsafe(line)][:3]
    assert [line for line in out if line.startswith("run ended:")] == [
        next(line for line in out if line.startswith("run ended: aborted (exit 3)"))
    ]  # no forged "run ended: completed" line
    assert not any(line.startswith("[ 99.9 s] step 15/15") for line in out)
    assert any("\\x1b[2J\\n[ 99.9 s] step 15/15 land: done\\nrun ended: completed (exit 0)" in line for line in out)
    assert any("WARNING: operator '\\x1b[2J\\n[ 99.9 s] step 15/15" in line and "abort" in line for line in out)
    assert "Traceback" not in "\n".join(out)
    # finding 4: the world-readable token file was named on stderr, and the run went on
    assert run.stderr()[0] == (
        f"tiltx-mission run: warning: operator token file {op_file} can be read by everyone (mode 644); "
        f"run chmod 600 {op_file}"
    )
    # the flight log: every event, every operator command
    records = list(read_typed(log))
    events = [r.msg for r in records if r.topic == "/mission/events"]
    commands = [r.msg for r in records if r.topic == "/operator/commands"]
    texts = [e.message for e in events] + [s for e in events for s in strings_in(e.data)]
    texts += [c.operator for c in commands]
    assert not [t for t in texts if unsafe(t)]
    assert sum(e.kind == "bad_message" for e in events) >= len(HOSTILE) * 3
    assert any("Origin 'http://\\x9b2J" in e.message for e in events if e.kind == "auth_refused")  # 8-bit CSI
    assert len(commands) == 2 * len(HOSTILE) + 1
    # `log info` prints events from the log: nothing unescaped either
    info = subprocess.run(
        [sys.executable, "-m", "tiltx_mission", "log", "info", str(log)], capture_output=True, check=True
    )
    info_lines = info.stdout.decode("utf-8", "surrogateescape").splitlines()
    assert info_lines and not [line for line in info_lines if unsafe(line)]
    # the dashboard: everything it got over the link, and its event log
    got = [s for _, item in watcher.items if hasattr(item, "model_dump") for s in strings_in(item.model_dump())]
    assert not [t for t in got if unsafe(t)]
    assert not [line.text for line in watcher.model.log if unsafe(line.text)]
    assert any("operator '\\x1b[2J" in line.text for line in watcher.model.log)
    audit_log(log)


@pytest.mark.serial
async def test_an_observer_flood_during_a_run_costs_a_few_lines_and_no_period(tmp_path: Path) -> None:
    """Finding 2: an observer sets out to send 10 000 ``pause`` in 10 s (pipelined, on that
    schedule, reconnecting at once whenever it is closed or refused; its own process). The link
    closes it after its budget (the 21st command, some 20 ms in) and refuses its host's observers
    (HTTP 429) for the rest of the window: about 2 000 reconnections here. Measured against the
    window just before it, in the same run, while the operator sends a command every 0.5 s in both:

    * the console gets at most ``REFUSALS_REPORTED + 1`` lines (the refusals reported one by
      one, and the summary);
    * the flight log grows by at most 100 KB more than in the window before (the run writes
      about 1 MB per 10 s at this scale whatever happens; the baseline subtracts it);
    * the supervisor's state reaches the dashboard at its period: the median gap between states
      within 25 % of the window before, and at least 80 % as many states. Relative bounds (the
      machine is shared, its load changes between runs, not within 20 s as much): a flood that
      cost the supervisor's loop even a few ms per period would show in the median, which one
      slow period cannot move;
    * every operator command gets its reply (accepted), and as many go through as before (each
      waits for its reply, so slow replies would mean fewer).
    """
    op_file, ob_file = tokens(tmp_path)
    log = tmp_path / "run.mcap"
    run = LiveRun(WALL, log, "--token-file", str(op_file), "--observer-token-file", str(ob_file), time_scale=SCALE)
    watcher = Watcher(run.url, op_file)
    window_s, settle_s = 10.0, 3.0
    try:
        await watcher.start()
        await watcher.until(lambda: watcher.state() == RunState.waiting_confirm, "the confirmation prompt")

        async def operator_commands(until: float) -> list[float]:
            """A command every 0.5 s (pause, resume, ...); the time each reply took."""
            took = []
            kinds = [CommandKind.pause, CommandKind.resume]
            i = 0
            while time.monotonic() < until:
                t = time.monotonic()
                reply = await watcher.client.send_command(OperatorCommand(command=kinds[i % 2], operator="op"))
                took.append(time.monotonic() - t)
                assert reply.accepted, reply
                i += 1
                await asyncio.sleep(max(0.0, t + 0.5 - time.monotonic()))
            if i % 2:  # leave it not paused
                assert (await watcher.client.send_command(OperatorCommand(command=CommandKind.resume))).accepted
            return took

        async def window(flood: bool) -> dict[str, Any]:
            """``window_s`` of operator commands (and of the flood), then ``settle_s`` for what
            the flood's end prints and writes: the same length, measured the same way, each time."""
            attacker = None
            if flood:  # started and imported before the window; it floods from "go"
                attacker = await asyncio.create_subprocess_exec(
                    sys.executable, str(Path(__file__).with_name("flood_observer.py")), run.url, str(ob_file),
                    "10000", str(window_s), stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                )  # fmt: skip
                assert attacker.stdin is not None and attacker.stdout is not None
                assert await asyncio.wait_for(attacker.stdout.readline(), 60) == b"ready\n"
            t0, wall0 = time.monotonic(), time.time()
            size0 = log.stat().st_size
            if attacker is not None:
                attacker.stdin.write(b"go\n")
                await attacker.stdin.drain()
            took = await operator_commands(t0 + window_s)
            stats = None
            if attacker is not None:
                out, _ = await asyncio.wait_for(attacker.communicate(), 60)
                stats = json.loads(out)
            t1 = t0 + window_s + settle_s
            assert time.monotonic() < t1, "the flood outlasted its window"
            await asyncio.sleep(t1 - time.monotonic())
            growth = log.stat().st_size - size0
            times = watcher.state_times(t0, t0 + window_s)
            gaps = [b - a for a, b in itertools.pairwise(times)]
            return {
                "lines": run.output(t0, t1),
                "growth": growth,
                "wall": (wall0, wall0 + window_s + settle_s),
                "states": len(times),
                "median_gap": statistics.median(gaps),
                "p95_gap": sorted(gaps)[int(0.95 * len(gaps))],
                "took": took,
                "attacker": stats,
            }

        base = await window(flood=False)
        flood = await window(flood=True)
        code = await abort_and_end(run, watcher)
    finally:
        run.kill()
        await watcher.close()
    period = max(PUBLISH_PERIOD_S / SCALE, PUBLISH_MIN_WALL_S)
    attacker = flood["attacker"]
    print(f"attacker: {attacker}")
    for name, w in (("before", base), ("flood", flood)):
        print(
            f"{name}: {len(w['lines'])} console lines, log +{w['growth'] / 1e3:.1f} kB, {w['states']} states, "
            f"median gap {w['median_gap'] * 1e3:.1f} ms ({w['median_gap'] / period:.2f} x the {period * 1e3:.0f} ms "
            f"period), p95 {w['p95_gap'] * 1e3:.1f} ms, {len(w['took'])} operator commands, slowest reply "
            f"{max(w['took']) * 1e3:.0f} ms"
        )
    assert code == 3
    # the console: the reported refusals and one summary
    lines = flood["lines"]
    assert len(lines) <= REFUSALS_REPORTED + 1, lines
    assert any("more refused commands; disconnected it; observers from 127.0.0.1 must wait" in line for line in lines)
    assert base["lines"] == []
    # the flight log: all it grew by, against the window before; and the link's own events in it
    assert flood["growth"] - base["growth"] <= 100_000, (flood["growth"], base["growth"])
    link_bytes = sum(
        len(json.dumps(r.data))
        for r in read_log(log, topics=["/mission/events"])
        if r.data.get("source") == "link" and flood["wall"][0] <= r.log_time_ns / 1e9 <= flood["wall"][1]
    )
    print(f"link events written during the flood: {link_bytes / 1e3:.1f} kB")
    assert link_bytes <= 100_000
    # the state period
    assert flood["median_gap"] <= 1.25 * base["median_gap"], (flood["median_gap"], base["median_gap"])
    assert flood["states"] >= 0.8 * base["states"], (flood["states"], base["states"])
    # the operator's commands: each one answered (and accepted: asserted as they went), as many as before
    assert len(flood["took"]) >= 0.8 * len(base["took"])
    # the attacker did flood: it was cut off after its budget, then refused at the door (429) for
    # the rest of the window, however often it came back
    assert attacker["connections"] >= 1 and attacker["sent"] > MAX_REFUSED_COMMANDS, attacker
    assert sum(attacker["refused"].values()) >= 100, attacker
    assert set(attacker["refused"]) <= {"429"}, attacker  # (JSON keys)
    audit_log(log)
