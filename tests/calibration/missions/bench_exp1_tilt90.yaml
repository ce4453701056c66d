# Exp 1 at one case (tilt 90 deg, extension 0), all four slices, short holds: the emulated bench's
# physical arm measured for the end-to-end calibration test.
mission: bench_exp1_tilt90
flies: false
manipulate_on_ground: true
bench:
  throttle_method: operator_rc
steps:
  - do: preflight
  - do: confirm
    prompt: Vehicle locked on the bench, propellers OFF, motion capture recording?
  - do: sample_grid
    experiment: exp1
    condition: propellers_off
    tilt_deg: 90
    extension_mm: 0
    hold_point_s: 0.5
  - do: stow
