"""Hostile inputs benchmark (issue 16, "Bad input"): the time to reject each hostile file against
the time to load a normal mission, measured in the same run, and the parse time of the shipped
YAML files with the bounds (the bounded composer) against ruamel's plain round-trip load.

Each figure is the median of ``--repeats`` runs; the machine may be shared with other work, so
figures are noisy. Nothing here asserts a time (the tests check behaviour); a reject slower than
one second is printed as such.

    .venv/bin/python benchmarks/bench_hostile_inputs.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import io
import statistics
import struct
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from ruamel.yaml import YAML

from tiltx_mission.errors import UserError
from tiltx_mission.flightlog import read_log
from tiltx_mission.link.auth import read_token_file
from tiltx_mission.mission.plan import load_mission
from tiltx_mission.yamlio import MAX_YAML_BYTES, MAX_YAML_DEPTH, MAX_YAML_NODES, parse_yaml

ROOT = Path(__file__).parents[1]
MAGIC = b"\x89MCAP0\r\n"


def timed(fn: Callable[[], object], repeats: int) -> tuple[float, str]:
    times = []
    outcome = "ok"
    for _ in range(repeats):
        t0 = time.perf_counter()
        try:
            result = fn()
            outcome = "read, torn" if getattr(result, "torn", False) else "loaded"
        except UserError as exc:
            outcome = f"{type(exc).__name__}: {str(exc).splitlines()[0][-90:]}"
        times.append(time.perf_counter() - t0)
    return statistics.median(times), outcome


def hostile_files(d: Path) -> dict[str, tuple[Path, Callable[[Path], object]]]:
    out: dict[str, tuple[Path, Callable[[Path], object]]] = {}

    def mission(name: str, text: str | bytes) -> None:
        p = d / f"{name}.yaml"
        p.write_bytes(text if isinstance(text, bytes) else text.encode())
        out[name] = (p, load_mission)

    mission("billion laughs (9x9)", (ROOT / "tests/mission/bad/billion_laughs.yaml").read_text())
    mission("nodes just under the limit", "a: [" + "1, " * (MAX_YAML_NODES - 10) + "1]\n")
    mission("nodes over the limit (60k)", "a: [" + "1, " * 60_000 + "1]\n")
    mission("deep nesting (100k)", "a: " + "[" * 100_000)
    mission("deep nesting (limit+1)", "a: " + "[" * (MAX_YAML_DEPTH + 1) + "]" * (MAX_YAML_DEPTH + 1))
    mission("recursive alias", "a: &a [*a]\n")
    mission("1000 aliases + 1", "x: &x 1\nmany: [" + ", ".join(["*x"] * 1001) + "]\n")
    big = d / "oversize.yaml"
    with big.open("wb") as f:
        f.write(b"mission: x\n")
        f.truncate(2**30)
    out["oversize YAML (1 GiB sparse)"] = (big, load_mission)
    tok = d / "big.token"
    tok.write_bytes(b"x" * 10**7)
    out["token file (10 MB)"] = (tok, read_token_file)
    log = d / "zeros.mcap"
    with log.open("wb") as f:
        f.write(MAGIC)
        f.truncate(2**30)
    out["flight log: 1 GiB of zeros"] = (log, lambda p: read_log(p).drain())
    huge = d / "huge_record.mcap"
    huge.write_bytes(MAGIC + bytes([0x05]) + struct.pack("<Q", 60 * 2**20) + b"\0" * 30)
    out["flight log: 60 MiB record declared"] = (huge, lambda p: read_log(p).drain())
    gig = d / "gigantic.mcap"
    with gig.open("wb") as f:
        f.write(MAGIC)
        f.truncate(5 * 2**30)
    out["flight log: 5 GiB (sparse)"] = (gig, lambda p: read_log(p).drain())
    return out


def _bind(fn: Callable[[Path], object], path: Path) -> Callable[[], object]:
    return lambda: fn(path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    normal = ROOT / "missions" / "wall_inspection.yaml"
    base, _ = timed(lambda: load_mission(normal), args.repeats)
    print(f"baseline: load_mission({normal.name}) {base * 1e3:8.1f} ms")
    print(f"limits: {MAX_YAML_BYTES // 1024} KiB, {MAX_YAML_NODES} nodes expanded, depth {MAX_YAML_DEPTH}")
    with tempfile.TemporaryDirectory() as tmp:
        for name, (path, fn) in hostile_files(Path(tmp)).items():
            t, outcome = timed(_bind(fn, path), args.repeats)
            flag = "  SLOWER THAN 1 s" if t > 1.0 else ""
            print(f"{name:36s} {t * 1e3:8.1f} ms = {t / base:6.2f} x baseline  {outcome}{flag}")
    print("\nparse of the shipped YAML files: bounded (yamlio.parse_yaml) vs plain ruamel round-trip load")
    for path in [*sorted((ROOT / "missions").glob("*.yaml")), ROOT / "tiltx_mission/profiles/tiltx_paper.yaml"]:
        text = path.read_text()
        # interleaved, so drift of the machine's speed hits both alike
        bounded, plain = [], []
        for _ in range(args.repeats * 4):
            t0 = time.perf_counter()
            parse_yaml(text, str(path))
            bounded.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            YAML(typ="rt").load(io.StringIO(text))
            plain.append(time.perf_counter() - t0)
        b, p = statistics.median(bounded), statistics.median(plain)
        print(f"  {path.name:24s} bounded {b * 1e3:6.2f} ms, plain {p * 1e3:6.2f} ms: {b / p:5.2f} x")


if __name__ == "__main__":
    main()
