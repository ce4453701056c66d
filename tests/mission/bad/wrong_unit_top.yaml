# expect: wrong unit: the key is takeoff_altitude_m
mission: t
vehicle:
  takeoff_altitude_ft: 8  # <-- error
steps:
  - do: preflight
