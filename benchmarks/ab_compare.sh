#!/usr/bin/env bash
# Before/after benchmarks of two checkouts in one run, interleaved (before, after, before, after …),
# as issue #23's refactor was measured (docs/architecture.md, "Before and after"):
#   benchmarks/ab_compare.sh BEFORE_DIR AFTER_DIR [ROUNDS] > ab.out; python benchmarks/ab_summary.py ab.out
# BEFORE_DIR / AFTER_DIR: checkouts of the two commits (e.g. `git worktree add --detach ../before 4cf4c8a`);
# both run with this checkout's venv (PYTHON, default .venv/bin/python), each on its own PYTHONPATH.
# Each side runs bench_servo_loop (--seconds 3 --no-stock), bench_controller (--seconds 4) and
# bench_supervisor (--only reaction --only cpu): about 4 min per side and round.
set -uo pipefail
if [ $# -lt 2 ]; then sed -n 2,8p "$0"; exit 2; fi
py=$(realpath "${PYTHON:-.venv/bin/python}")
before=$(realpath "$1"); after=$(realpath "$2"); rounds=${3:-2}
for round in $(seq "$rounds"); do
  for side in before after; do
    if [ $side = before ]; then dir=$before; else dir=$after; fi
    echo "== round $round $side $(git -C "$dir" log -1 --format=%h) $(date +%T) load $(cut -d' ' -f1-3 /proc/loadavg)"
    (cd "$dir" && PYTHONPATH=$dir timeout 600 "$py" benchmarks/bench_servo_loop.py --seconds 3 --no-stock)
    (cd "$dir" && PYTHONPATH=$dir timeout 600 "$py" benchmarks/bench_controller.py --seconds 4)
    (cd "$dir" && PYTHONPATH=$dir timeout 900 "$py" benchmarks/bench_supervisor.py --only reaction --only cpu)
  done
done
echo "== done $(date +%T)"
