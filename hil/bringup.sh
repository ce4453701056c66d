#!/usr/bin/env bash
# Servo bring-up checks in order (hil/README.md, steps 1-3), stopping at the first failure:
# scan (five XL330-M288-T, model 1200), check (errors, latency timer, loop rate), setup --dry-run
# (what setup would change). Nothing is written to the servos.
#   hil/bringup.sh /dev/ttyUSB0 [--profile my_arm.yaml] [--baud 57600]
set -euo pipefail
port="${1:?usage: hil/bringup.sh PORT [--profile FILE] [--baud B]}"
shift
tm="${TILTX_MISSION:-tiltx-mission}"
echo "== servo scan (ids 1-5)"
$tm servo scan --port "$port" --ids 1,2,3,4,5 "$@"
echo "== servo check"
$tm servo check --port "$port" "$@"
echo "== servo setup --dry-run"
$tm servo setup --port "$port" --dry-run "$@"
echo "bring-up checks passed. If setup listed writes: tiltx-mission servo setup --port $port $*"
