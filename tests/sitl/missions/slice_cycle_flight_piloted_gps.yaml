# PX4 SITL copy of missions/slice_cycle_flight_piloted.yaml for a GPS vehicle (SIH): the same
# piloted flight with the hold and drift tolerances of its positioning source. Only the vehicle and
# failsafe tolerances differ from the original, and the arm steps' timeouts: each arm move waits
# for the pilot's stable hover again, which on GPS can take a minute.
# Flight test 1 of the Tilt-X paper as the paper flew it: "The CAAMS was flown in
# position-control mode, where the operator remotely initiated take-off and maintained hover
# without intervention." The pilot flies in POSCTL; the mission sends no vehicle command, waits
# for the pilot's stable hover and the operator's confirm, then tilts the arm to 90 deg and cycles
# the continuum section through the slice-1 points. Any failsafe retracts the arm and tells the
# pilot to land (docs/piloted.md).
mission: slice_cycle_flight_piloted_gps
description: Paper flight test 1, piloted - slice-1 bending cycle at tilt 90, no extension, while the pilot hovers
profile: default
flies: true

vehicle:
  control: pilot
  pilot_modes: [POSCTL]
  positioning: gps              # PX4 SITL's SIH quadrotor
  takeoff_altitude_m: 2.5       # the pilot hovers at about this altitude
  hold_tolerance_m: 0.5         # GPS
  hold_max_speed_m_s: 0.4
  hold_stable_s: 3
  min_battery_percent: 35

failsafe:
  drift_tolerance_m: 1.5        # the arm retracts beyond 1.5 m (GPS); on SITL the pilot held within 0.7 m of it with the arm out

steps:
  - do: preflight
  - do: await_pilot
    label: wait for the pilot (armed, in the air, POSCTL)
  - do: pilot_hold
    label: the pilot's hover, held where it is
  - do: confirm
    prompt: The pilot holds the hover. Start the slice-1 bending cycle at tilt 90 deg?
  - do: tilt
    timeout_s: 150
    tilt_deg: 90
  - do: sample_grid
    timeout_s: 600
    experiment: flight1
    condition: free
    tilt_deg: 90
    extension_mm: 0
    slices: [1]
    hold_point_s: 3
  - do: stow
    timeout_s: 150
  - do: await_landing
    label: wait for the pilot to land
