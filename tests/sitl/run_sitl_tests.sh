#!/usr/bin/env bash
# Run the PX4 SITL tests: tests/sitl and the SITL variants of tests/vehicle, against real PX4 SITL
# (SIH quadrotor, headless). Needs a PX4 build (see docs/sitl.md):
#   PX4_SITL_DIR=~/PX4-Autopilot/build/px4_sitl_default tests/sitl/run_sitl_tests.sh [pytest args] [tests]
# Options through the environment:
#   TILTX_SITL_SPEED=2        PX4_SIM_SPEED_FACTOR (default 1)
#   TILTX_SITL_TIMEOUT_S=600  per-test limit in seconds (default 600 / speed)
#   TILTX_SITL_JOBS=1         PX4 instances side by side (pytest-xdist workers; default 2)
#   PYTEST=/work/venv/bin/pytest
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../.." && pwd)"
if [ -z "${PX4_SITL_DIR:-}" ]; then
  echo "PX4_SITL_DIR is not set: point it at a PX4 SITL build folder (with bin/px4 and etc/)," >&2
  echo "e.g. PX4-Autopilot/build/px4_sitl_default after 'make px4_sitl_default' (see docs/sitl.md," >&2
  echo "https://docs.px4.io/main/en/dev_setup/building_px4.html)." >&2
  exit 2
fi
if [ ! -x "$PX4_SITL_DIR/bin/px4" ] || [ ! -d "$PX4_SITL_DIR/etc" ]; then
  echo "PX4_SITL_DIR=$PX4_SITL_DIR: expected bin/px4 and etc/ there (the px4_sitl_default build folder)" >&2
  exit 2
fi
speed="${TILTX_SITL_SPEED:-1}"
timeout_s="${TILTX_SITL_TIMEOUT_S:-$(python3 -c "print(round(600 / float('$speed')))")}"
pytest="${PYTEST:-pytest}"
cd "$root"
export PYTHONPATH="$here${PYTHONPATH:+:$PYTHONPATH}"
# default: every SITL test; test paths or node ids among the arguments replace that
paths=(tests/sitl tests/vehicle)
for a in "$@"; do
  case "$a" in
    -*) ;;
    *) if [ -e "${a%%::*}" ]; then paths=(); fi ;;
  esac
done
jobs="${TILTX_SITL_JOBS:-2}"
case "$jobs" in
  ''|*[!0-9]*|0) echo "TILTX_SITL_JOBS=$jobs: must be a whole number >= 1" >&2; exit 2 ;;
esac
xdist=()
if [ "$jobs" -gt 1 ]; then
  if ! "$pytest" --version -p xdist >/dev/null 2>&1; then
    echo "TILTX_SITL_JOBS=$jobs needs pytest-xdist (pip install -e '.[test]')" >&2
    exit 2
  fi
  # each worker's PX4 takes the first free instance (its lock file); tests are handed out one
  # at a time, longest first being the order of the files
  xdist=(-n "$jobs" --dist load)
fi
exec "$pytest" "${xdist[@]}" -m sitl -p sitl_timeout --sitl-timeout-s "$timeout_s" -ra "${paths[@]}" "$@"
