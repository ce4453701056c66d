"""The table of ``benchmarks/ab_compare.sh``'s output: each figure before and after, one value per
round in each cell (docs/architecture.md, "Before and after").

    python benchmarks/ab_summary.py ab.out
"""

from __future__ import annotations

import argparse
import collections
import re
from pathlib import Path

PATTERNS: list[tuple[str, str]] = [
    (r"^\s+(\d+)us\s+(sync|fast)\s+(asyncio|thread)\s+\S+\s+\S+\s+\S+\s+(\d+)%", "bus limit ratio RDT {0} {1} {2} (%)"),
    (r"pipelined stream \((\w+) read\).*?= ([\d.]+) x", "stream CPU/cycle vs waiting cycle, {0} read (x)"),
    (r"period p50 [\d.]+ ms \([\d.]+ × nominal\), p99 [\d.]+ ms \(([\d.]+) ×\)", "controller period p99 (x nominal)"),
    (r"overruns (\d+)", "controller overruns"),
    (r"event-loop thread: p50 ([\d.]+) ms", "controller loop CPU/tick p50 (ms)"),
    (
        r"during (a tilt move|an insertion): call → first retract goal on the bus p50 [\d.]+ ms \(([\d.]+) periods\)",
        "emergency_retract during {0}, p50 (periods)",
    ),
    (r"^\s+(\S+)\s+[\d.]+ ms = ([\d.]+) ticks", "failsafe reaction {0} (ticks)"),
    (r"first step to the end: .*?= ([\d.]+) % of a core", "supervisor CPU, mission (% core)"),
    (r"while the arm moves.*?: ([\d.]+) %", "supervisor CPU while the arm moves (% core)"),
]


def table(text: str) -> str:
    parts = re.split(r"^== round (\d+) (before|after) (\w+) ", text, flags=re.MULTILINE)
    rows: dict[str, dict[str, list[float]]] = collections.defaultdict(lambda: collections.defaultdict(list))
    commits = {"before": "", "after": ""}
    for i in range(1, len(parts) - 3, 4):
        side, commit, block = parts[i + 1], parts[i + 2], parts[i + 3]
        commits[side] = commit
        for pattern, name in PATTERNS:
            for m in re.finditer(pattern, block, flags=re.MULTILINE):
                *labels, value = m.groups()
                rows[name.format(*labels)][side].append(float(value))
    out = [f"| figure | before ({commits['before']}) | after ({commits['after']}) |", "|---|---|---|"]
    for name, sides in rows.items():
        cells = [" / ".join(f"{x:g}" for x in sides[s]) for s in ("before", "after")]
        out.append(f"| {name} | {cells[0]} | {cells[1]} |")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("output", type=Path, help="what benchmarks/ab_compare.sh printed")
    print(table(ap.parse_args().output.read_text()))


if __name__ == "__main__":
    main()
