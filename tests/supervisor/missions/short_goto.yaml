# A short flight with a goto for the supervisor tests: take off, fly 3 m north, hold, land.
mission: short_goto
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
  - do: goto
    north_m: 3
    east_m: 0
    down_m: -1.5
  - do: hold
  - do: land
