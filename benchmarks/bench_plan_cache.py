"""The plan cache (issue #26): how long the plan of the calibrated wall_inspection takes before a
run starts, compiled and taken from the cache, each without and under the Pi budget, in one run.

Each row is the wall time of ``tiltx-mission validate -q missions/wall_inspection.yaml --profile
CAL`` (the calibrated profile of ``bench_pi_class.py``): the command's start-up (imports), the
mission read and validated, its profile loaded and then the plan compiled (``--no-plan-cache``)
or taken from the cache that a first ``validate`` filled. ``run`` gets its plan the same way
before the supervisor starts. The budget is ``../shared/tools/pi-class --quota Q`` (needs root;
``TILTX_PI_CLASS`` elsewhere). The two cases take turns in each repeat; each cached row is printed
beside the compiled one of the same budget (a ratio).

    nice -n 5 .venv/bin/python benchmarks/bench_plan_cache.py [--repeats 3] [--quota 25]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_pi_class import PI_CLASS, WALL, _exe, _load, calibrated_profile


def timed(cmd: list[str], env: dict[str, str]) -> float:
    t0 = time.monotonic()
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    wall = time.monotonic() - t0
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)}: exit {r.returncode}\n{r.stderr[-2000:]}")
    return wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quota", type=int, default=25, help="the Pi budget, %% of a core (pi-class --quota)")
    ap.add_argument("--no-budget", action="store_true", help="only the rows without the budget")
    args = ap.parse_args()
    budgets: list[int | None] = [None] if args.no_budget or not PI_CLASS.exists() else [None, args.quota]
    if len(budgets) == 1 and not args.no_budget:
        print(f"(no {PI_CLASS}: the rows without the budget only)")
    print(f"{_load()} on {os.cpu_count()} cores; {time.strftime('%Y-%m-%d %H:%M:%S')}", flush=True)
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        cal = calibrated_profile(tmp / "cal.yaml")
        env = dict(os.environ, TILTX_PLAN_CACHE=str(tmp / "plans"))
        base = [_exe(), "validate", "-q", str(WALL), "--profile", str(cal)]
        timed(base, env)  # fills the cache
        walls: dict[tuple[int | None, str], list[float]] = {}
        for i in range(args.repeats):
            for q in budgets:
                pre = [str(PI_CLASS), "--quota", str(q), "--"] if q is not None else []
                for case, extra in (("compiled", ["--no-plan-cache"]), ("from the cache", [])):
                    load = _load()
                    w = timed(pre + base + extra, env)
                    walls.setdefault((q, case), []).append(w)
                    print(
                        f"   {i + 1}/{args.repeats} budget {q or 'none'!s:>4}: {case:<15} {w:6.2f} s ({load})",
                        flush=True,
                    )
        print("summary (medians)")
        for q in budgets:
            c = statistics.median(walls[(q, "compiled")])
            h = statistics.median(walls[(q, "from the cache")])
            print(f"   budget {q or 'none'!s:>4}: compiled {c:6.2f} s, from the cache {h:5.2f} s = {h / c:.3f} of it")


if __name__ == "__main__":
    main()
