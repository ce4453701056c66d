# Bench check of the real arm, propellers OFF (hil/README.md, step 6).
#
# The vehicle is on the bench and is never armed; nothing flies. A short sequence that moves every
# servo a little and comes back to the stow pose: tilt (q4), telescope (q5), a bend in two planes
# (tendons q1..q3), then stow. Watch the arm; keep a hand on the U2D2 power switch.
#   tiltx-mission validate hil/bench_check.yaml
#   tiltx-mission run hil/bench_check.yaml --servos /dev/ttyUSB0 --profile my_arm.yaml
mission: bench_check
description: HIL bench check - every axis a little and back to stow, propellers off
profile: default
flies: false
manipulate_on_ground: true

steps:
  - do: preflight
  - do: confirm
    prompt: Propellers OFF, arm clear of the bench and of people, tendons taut?
  - do: tilt
    tilt_deg: 30
    label: tilt the arm up 30 deg
  - do: extend
    extension_mm: 15
    label: extend the telescope 15 mm
  - do: bend
    kappa_per_m: 2.0
    phi_deg: 0
    label: bend towards cable 1
  - do: bend
    kappa_per_m: 2.0
    phi_deg: 120
    label: bend towards cable 2
  - do: dwell
    duration_s: 1
  - do: stow
    label: back to the stow pose
