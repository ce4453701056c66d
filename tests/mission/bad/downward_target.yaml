# expect: nearly horizontal
mission: t
targets:
  hole:  # <-- error
    point_ned_m: [1, 0, -1]
    direction_ned: [0, 0, 1]
steps:
  - do: preflight
