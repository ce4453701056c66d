#!/usr/bin/env bash
# The whole test suite, as CI runs it (.ci/run), in three pytest passes:
#   compute  `-m compute`: CPU work only (no wall clock, real-time loop or socket), 2 workers
#            (pytest-xdist) at idle CPU priority (SCHED_IDLE), beside the two passes below: the
#            kernel runs it only on a core they leave idle, so it cannot delay them;
#   bulk     everything else but `serial`: 2 workers, each test file on one worker (its
#            module fixtures, e.g. a RunPool of mission runs, are not run twice), at normal priority;
#   serial   `-m serial`: the timing-sensitive tests (wall-clock margins of a few ms, runs at a
#            high time scale), alone, after the bulk.
# `pytest` alone still runs every test, one at a time. Extra arguments go to every pass (e.g.
# `-x`, `-k NAME`, `--durations=15`; not `-m`). PYTHON is the interpreter (default
# .venv/bin/python), TILTX_TEST_JOBS the workers per parallel pass (default 2), TILTX_SUITE_XML_DIR
# a folder to keep the passes' JUnit XML in (each test's duration: where the suite's time goes).
set -uo pipefail
cd "$(dirname "$0")/.."
py=${PYTHON:-.venv/bin/python}
jobs=${TILTX_TEST_JOBS:-2}
if [ ! -x "$py" ]; then
    echo "tests/run_suite.sh: no Python at $py: make the venv (README: Install and run the tests) or set PYTHON" >&2
    exit 2
fi
if ! "$py" -c "import xdist" 2>/dev/null; then
    echo "tests/run_suite.sh: pytest-xdist is not installed for $py: pip install -e '.[test]'" >&2
    exit 2
fi
tmp=$(mktemp -d)
compute_pid=
cleanup() {
    if [ -n "${TILTX_SUITE_XML_DIR:-}" ]; then
        mkdir -p "$TILTX_SUITE_XML_DIR" && cp "$tmp"/*.xml "$TILTX_SUITE_XML_DIR"/ 2>/dev/null
    fi
    if [ -n "$compute_pid" ] && kill -0 "$compute_pid" 2>/dev/null; then
        kill -- "$compute_pid" 2>/dev/null
    fi
    rm -rf "$tmp"
}
trap cleanup EXIT
trap 'exit 130' INT TERM

if command -v chrt >/dev/null 2>&1; then
    idle=(chrt --idle 0)
else
    idle=(nice -n 19)
fi
common=(-q -p no:cacheprovider)
started=$(date +%s)

# rc 5 (no test selected, e.g. by -k) is no failure of a pass
pass_rc() { if [ "$1" -eq 5 ]; then echo 0; else echo "$1"; fi; }

"${idle[@]}" "$py" -m pytest "${common[@]}" -m compute -n "$jobs" --junitxml="$tmp/compute.xml" "$@" \
    >"$tmp/compute.log" 2>&1 &
compute_pid=$!

echo "== pytest: bulk (not compute, not serial; $jobs workers), with the compute pass beside it at idle priority"
"$py" -m pytest "${common[@]}" -m "not compute and not serial" -n "$jobs" --dist loadfile \
    --junitxml="$tmp/bulk.xml" "$@"
rc_bulk=$(pass_rc $?)

echo "== pytest: serial (timing-sensitive, alone)"
"$py" -m pytest "${common[@]}" -m serial --junitxml="$tmp/serial.xml" "$@"
rc_serial=$(pass_rc $?)

wait "$compute_pid"
rc_compute=$(pass_rc $?)
compute_pid=
echo "== pytest: compute (CPU work only; $jobs workers at idle priority, run beside the others)"
cat "$tmp/compute.log"

echo "== suite: $(($(date +%s) - started)) s; pass exit codes: bulk $rc_bulk, serial $rc_serial, compute $rc_compute"
"$py" - "$tmp"/bulk.xml "$tmp"/serial.xml "$tmp"/compute.xml <<'EOF'
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

n = {"tests": 0, "failures": 0, "errors": 0, "skipped": 0}
for f in sys.argv[1:]:
    if Path(f).exists():
        for s in ET.parse(f).getroot().iter("testsuite"):
            for k in n:
                n[k] += int(s.get(k, 0))
bad = n["failures"] + n["errors"]
print(f"suite: {n['tests'] - bad - n['skipped']} passed, {bad} failed, {n['skipped']} skipped")
EOF
[ "$rc_bulk" -eq 0 ] && [ "$rc_serial" -eq 0 ] && [ "$rc_compute" -eq 0 ]
