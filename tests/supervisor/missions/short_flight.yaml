# A short flight for the supervisor tests: take off, hold, deploy the arm, dwell, stow, land.
mission: short_flight
flies: true
vehicle:
  takeoff_altitude_m: 1.5
  hold_tolerance_m: 0.3
  hold_max_speed_m_s: 0.3
  hold_stable_s: 1
  min_battery_percent: 30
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
    duration_s: 15
  - do: stow
  - do: land
