# A closed-loop tip target, then an insertion from where the corrections left the arm (not where
# the plan's line starts: the line is planned at run time). With a calibrated profile whose model
# is not quite the emulated bench's arm, the tip needs a correction.
mission: bench_tip_then_insert
flies: false
manipulate_on_ground: true
bench:
  throttle_method: operator_rc
steps:
  - do: preflight
  - do: tip_target
    point_u_mm: [256.5, -1.0, -344.3]   # the model's tip at tilt 45, ext 30 mm, kappa 4, phi 30 deg
    tilt_deg: 45
    closed_loop: true
    timeout_s: 120   # (a correction can overshoot before it converges: the test is not about that)
  - do: insert
    distance_mm: 20
  - do: retract
  - do: stow
