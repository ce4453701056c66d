# A closed-loop tip target, then an insertion from where the corrections left the arm (not where
# the plan's line starts: the line is planned at run time). With a calibrated profile whose model
# is not quite the emulated bench's arm (backbone EI 1700 for 2000 N mm^2), the tip needs one
# correction (2.7 mm off, then 0.2-0.7 mm). (A target where the physical IK of a correction misses
# by a few tenths of a millimetre is a bad one here: TipSolver then falls back to constant
# curvature's configuration, which on the arm is 20 mm off, and the correction may never recover.)
mission: bench_tip_then_insert
flies: false
manipulate_on_ground: true
bench:
  throttle_method: operator_rc
steps:
  - do: preflight
  - do: tip_target
    point_u_mm: [197.1, -1.0, -380.4]   # the model's tip at tilt 30, ext 30 mm, kappa 3, phi 0
    tilt_deg: 30
    closed_loop: true
    timeout_s: 120
  - do: insert
    distance_mm: 20
  - do: retract
  - do: stow
