# A short downwash case for the tests: propellers spun with PX4's motor test on a locked bench.
mission: bench_throttle
flies: false
manipulate_on_ground: true
bench:
  throttle_method: px4_motor_test
steps:
  - do: preflight
  - do: confirm
    prompt: Vehicle locked on the bench, area clear. Spin up?
  - do: throttle
    throttle: 1.0
    duration_s: 60
  - do: sample_grid
    experiment: exp2
    condition: free
    tilt_deg: 90
    extension_mm: 75
    slices: [1]
    hold_point_s: 0.3
    throttle: 1.0
  - do: throttle
    throttle: 0
  - do: confirm
    prompt: Propellers stopped?
  - do: stow
