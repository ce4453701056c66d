# For the PX4 SITL bench test: a locked-bench downwash case with PX4's actuator test spinning the
# propellers (throttle_method px4_motor_test: MAV_CMD_ACTUATOR_TEST, renewed past PX4's 3 s cap).
mission: bench_motor_test
flies: false
manipulate_on_ground: true
bench:
  throttle_method: px4_motor_test
steps:
  - do: preflight
  - do: confirm
    prompt: Vehicle locked on the bench, area clear. Spin up?
  - do: throttle
    throttle: 0.3
    duration_s: 8
  - do: sample_grid
    experiment: exp2
    condition: free
    tilt_deg: 90
    extension_mm: 75
    slices: [1]
    hold_point_s: 0.3
    throttle: 0.3
  - do: throttle
    throttle: 0
  - do: confirm
    prompt: Propellers stopped?
  - do: stow
