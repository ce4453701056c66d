# PX4 SITL copy of missions/slice_cycle_flight.yaml for a GPS vehicle (SIH): the same flight with
# a GPS vehicle's hold and drift tolerances (tiltx_mission/vehicle/hold.py HOLD_ACCURACY_M). Only
# the vehicle and failsafe tolerances differ from the original.
# Flight test 1 of the Tilt-X paper: in hover, tilt the arm to 90 deg with no extension and
# cycle the continuum section through the slice-1 points of the sample grid (bend-plane angles
# every 30 deg). Each held point is logged as a sample with its labels.
mission: slice_cycle_flight
description: Paper flight test 1 - slice-1 bending cycle at tilt 90, no extension, in hover
profile: default
flies: true

vehicle:
  positioning: gps              # PX4 SITL's SIH quadrotor
  takeoff_altitude_m: 2.5
  hold_tolerance_m: 0.5
  hold_max_speed_m_s: 0.4
  hold_stable_s: 3
  min_battery_percent: 35

failsafe:
  drift_tolerance_m: 1.5        # a GPS vehicle wanders up to 1.1 m over 90 s on SIH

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
