#!/usr/bin/env bash
# Show / set the U2D2's USB latency timer (FTDI default 16 ms; the servo loop needs 1 ms).
#   hil/latency_timer.sh                 show it for every USB serial port
#   hil/latency_timer.sh --set ttyUSB0   set it to 1 ms now (until unplugged; needs sudo)
#   hil/latency_timer.sh --install       install hil/99-u2d2-latency.rules so it sticks (needs sudo)
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
sysfs=/sys/bus/usb-serial/devices
case "${1:-}" in
  "")
    found=0
    for d in "$sysfs"/*; do
      [ -e "$d/latency_timer" ] || continue
      found=1
      echo "$(basename "$d"): latency_timer $(cat "$d/latency_timer") ms"
    done
    [ "$found" = 1 ] || echo "no USB serial port with a latency timer (is the U2D2 plugged in?)"
    ;;
  --set)
    tty="${2:?--set needs a port name, e.g. ttyUSB0}"
    tty="$(basename "$tty")"
    [ -e "$sysfs/$tty/latency_timer" ] || { echo "no $sysfs/$tty/latency_timer: not an FTDI USB serial port" >&2; exit 2; }
    echo 1 | sudo tee "$sysfs/$tty/latency_timer" >/dev/null
    echo "$tty: latency_timer $(cat "$sysfs/$tty/latency_timer") ms"
    ;;
  --install)
    sudo cp "$here/99-u2d2-latency.rules" /etc/udev/rules.d/99-u2d2-latency.rules
    sudo udevadm control --reload-rules
    sudo udevadm trigger --subsystem-match=usb-serial --action=add
    echo "installed /etc/udev/rules.d/99-u2d2-latency.rules; unplug and replug the U2D2, then run $0"
    ;;
  *)
    sed -n '2,6p' "$0" >&2
    exit 2
    ;;
esac
