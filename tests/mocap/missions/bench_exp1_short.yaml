# A short Exp 1 for the emulated-bench tests: the sample grid propellers off at two tilts, short
# holds. On the simulators the emulated motion capture measures the physical arm.
mission: bench_exp1_short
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
    tilt_deg: 30
    extension_mm: 0
    slices: [1, 2]
    hold_point_s: 0.5
  - do: stow
