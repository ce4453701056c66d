# Bench experiment 1 of the Tilt-X paper: workspace against the kinematic model, propellers OFF.
#
# The vehicle is locked on the test bench and never armed. At each tilt/extension case of the
# paper's table (tilt 0, 30, 90 deg; extension 0 and 75 mm) the continuum section visits the
# sample grid (four slices along the section's -z axis, bend-plane angles every 30 deg), holds
# each point 10 s, and the whole sequence is repeated 3 times. Every held point is logged as a
# BenchSample (experiment, condition, slice, point id, repeat, tilt, extension) for
# `tiltx-mission analyze`. Record the motion capture (frames U, H, B, T, E) alongside.
mission: bench_workspace
description: Paper experiment 1 - sample grid at six tilt/extension cases, propellers off, 3 repeats
profile: default
flies: false
manipulate_on_ground: true
bench:
  throttle_method: operator_rc      # no throttle in this experiment

steps:
  - do: preflight
  - do: confirm
    prompt: Vehicle locked on the bench, propellers OFF, motion capture recording?
  - do: repeat
    times: 3
    steps:
      - do: sample_grid
        experiment: exp1
        condition: propellers_off
        tilt_deg: 0
        extension_mm: 0
        hold_point_s: 10
      - do: sample_grid
        experiment: exp1
        condition: propellers_off
        tilt_deg: 30
        extension_mm: 0
        hold_point_s: 10
      - do: sample_grid
        experiment: exp1
        condition: propellers_off
        tilt_deg: 90
        extension_mm: 0
        hold_point_s: 10
      - do: sample_grid
        experiment: exp1
        condition: propellers_off
        tilt_deg: 0
        extension_mm: 75
        hold_point_s: 10
      - do: sample_grid
        experiment: exp1
        condition: propellers_off
        tilt_deg: 30
        extension_mm: 75
        hold_point_s: 10
      - do: sample_grid
        experiment: exp1
        condition: propellers_off
        tilt_deg: 90
        extension_mm: 75
        hold_point_s: 10
  - do: stow
