# A tip target on the emulated bench, corrected with the (emulated) motion capture.
mission: bench_tip_closed_loop
flies: false
manipulate_on_ground: true
bench:
  throttle_method: operator_rc
steps:
  - do: preflight
  - do: tip_target
    point_u_mm: [178.8, 29.3, -396.7]   # the shipped arm's tip at tilt 30, ext 50 mm, kappa 5, phi 115 deg
    tilt_deg: 30
    closed_loop: true
  - do: stow
