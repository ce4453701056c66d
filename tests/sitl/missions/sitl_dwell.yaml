# For the PX4 SITL failsafe tests: take off, hold, deploy the arm and dwell long enough for a
# test to cut the link or take over as the pilot during the dwell; then stow and land.
mission: sitl_dwell
flies: true
vehicle:
  positioning: gps          # PX4 SITL's SIH quadrotor: holds within about 0.5 m
  takeoff_altitude_m: 2.5
  hold_tolerance_m: 0.5
  hold_max_speed_m_s: 0.4
  hold_stable_s: 2
  min_battery_percent: 30
failsafe:
  drift_tolerance_m: 1.5    # a GPS vehicle wanders up to 1.1 m on SIH (the default, the hold tolerance, fires)
steps:
  - do: preflight
  - do: arm
  - do: takeoff
  - do: hold
  - do: tilt
    tilt_deg: 45
  - do: extend
    extension_mm: 30
  - do: dwell
    duration_s: 60
  - do: stow
  - do: land
