# Flight test 1 of the Tilt-X paper: in hover, tilt the arm to 90 deg with no extension and
# cycle the continuum section through the slice-1 points of the sample grid (bend-plane angles
# every 30 deg). Each held point is logged as a sample with its labels.
mission: slice_cycle_flight
description: Paper flight test 1 - slice-1 bending cycle at tilt 90, no extension, in hover
profile: default
flies: true

vehicle:
  positioning: mocap-vision     # indoors with motion capture (the paper); a GPS vehicle holds only ~0.5 m
  takeoff_altitude_m: 2.5
  hold_tolerance_m: 0.3
  hold_max_speed_m_s: 0.25
  hold_stable_s: 3
  min_battery_percent: 35

steps:
  - do: preflight
  - do: arm
  - do: takeoff
  - do: hold
  - do: confirm
    prompt: Hovering. Start the slice-1 bending cycle at tilt 90 deg?
  - do: tilt
    tilt_deg: 90
  - do: sample_grid
    experiment: flight1
    condition: free
    tilt_deg: 90
    extension_mm: 0
    slices: [1]
    hold_point_s: 3
  - do: stow
  - do: land
