"""Bench missions on the simulators: the vehicle is never armed; the propellers are spun only
between operator confirmations, here with PX4's motor test command."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from supervisor_helpers import RunResult

MISSION = Path(__file__).parent / "missions" / "bench_throttle.yaml"


def test_bench_downwash_case_with_motor_test(run: Callable[..., RunResult]) -> None:
    r = run(MISSION, "--time-scale", "8")
    assert r.code == 0, r.stdout + r.stderr
    events = r.events()
    cmds = [e for e in events if e.kind == "vehicle_command"]
    assert [c.data["command"] for c in cmds] == ["motor_test", "motor_test"]
    assert cmds[0].data["args"][0] == 1.0 and cmds[1].data["args"][0] == 0.0
    assert not any(v.msg.armed for v in r.records("/vehicle/state"))
    kinds = [e.kind for e in events]
    # confirmation before spinning up and after stopping
    first_thr = next(i for i, e in enumerate(events) if e.kind == "vehicle_command")
    assert "confirm_requested" in kinds[:first_thr]
    last_thr = max(i for i, e in enumerate(events) if e.kind == "vehicle_command")
    assert "confirm_requested" in kinds[last_thr:]
    samples = [x.msg for x in r.records("/bench/samples")]
    assert len(samples) == 12
    assert {s.condition for s in samples} == {"free"} and {s.throttle for s in samples} == {1.0}
    assert {s.point_id for s in samples} == {f"P{i}" for i in range(13, 25)}
