"""An observer flooding the link with commands, in a process of its own (so that its work does
not share the event loop of the test that measures the supervisor meanwhile). As a hostile
client would: pipelined ``pause`` commands on the schedule COUNT in SECONDS, reading the replies
but never waiting for them, and reconnecting at once whenever the link closes it or refuses it.

    python flood_observer.py URL TOKEN_FILE COUNT SECONDS

prints ``ready`` once it is set up, starts when it reads a line on stdin, and at the end prints
one JSON object: commands sent, replies read, connections made, refusals by HTTP status,
closes by code and reason."""

from __future__ import annotations

import asyncio
import json
import sys
import time
from collections import Counter
from pathlib import Path

from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed, InvalidStatus

from tiltx_mission.messages import CommandKind, CommandMsg, OperatorCommand


async def flood(url: str, token: str, count: int, seconds: float) -> dict[str, object]:
    payload = CommandMsg(command=OperatorCommand(command=CommandKind.pause, operator="flood")).model_dump_json()
    headers = {"Authorization": f"Bearer {token}"}
    t0 = time.monotonic()
    sent = replies = connections = 0
    refused: Counter[int] = Counter()
    closes: Counter[str] = Counter()
    errors: Counter[str] = Counter()

    def elapsed() -> float:
        return time.monotonic() - t0

    while sent < count and elapsed() < seconds:
        try:
            ws = await connect(url, additional_headers=headers, proxy=None, open_timeout=5)
        except InvalidStatus as exc:
            refused[exc.response.status_code] += 1
            continue
        except (OSError, TimeoutError) as exc:
            errors[type(exc).__name__] += 1
            await asyncio.sleep(0.01)
            continue
        connections += 1

        async def read() -> int:
            with_replies = 0
            try:
                async for raw in ws:  # noqa: B023
                    with_replies += '"type":"reply"' in str(raw)
            except ConnectionClosed:
                pass
            return with_replies

        reader = asyncio.create_task(read())
        try:
            while sent < count and elapsed() < seconds:
                due = min(count, int(count * elapsed() / seconds) + 1)
                while sent < due:
                    await ws.send(payload)
                    sent += 1
                await asyncio.sleep(0.005)
            await ws.close()
        except ConnectionClosed as exc:
            rcvd = exc.rcvd
            closes[f"{rcvd.code} {rcvd.reason}" if rcvd else "no close frame"] += 1
        replies += await reader
    return {
        "sent": sent,
        "replies": replies,
        "connections": connections,
        "refused": dict(refused),
        "closes": dict(closes),
        "errors": dict(errors),
        "seconds": round(elapsed(), 2),
    }


if __name__ == "__main__":
    url, token_file, count, seconds = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
    token = Path(token_file).read_text().strip()
    print("ready", flush=True)  # imported: the flood starts at the line "go" on stdin
    sys.stdin.readline()
    print(json.dumps(asyncio.run(flood(url, token, count, seconds))))
