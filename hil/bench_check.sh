#!/usr/bin/env bash
# Bench run of a short manipulator sequence on the real servos, propellers OFF (hil/README.md, step 6):
# validate hil/bench_check.yaml, then run it with the servos on PORT. The vehicle is not used
# (flies: false); the run asks for the operator's confirmation before the arm moves.
#   hil/bench_check.sh /dev/ttyUSB0 [--profile my_arm.yaml] [--log bench.mcap] [--auto-confirm]
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
port="${1:?usage: hil/bench_check.sh PORT [run options]}"
shift
tm="${TILTX_MISSION:-tiltx-mission}"
$tm validate "$here/bench_check.yaml"
exec $tm run "$here/bench_check.yaml" --servos "$port" --no-link "$@"
