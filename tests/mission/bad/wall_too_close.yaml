# expect: minimum clearance
mission: t
targets:
  conduit:  # <-- error
    point_ned_m: [4, 0, -2]
    direction_ned: [1, 0, 0]
    standoff_mm: 0
    depth_mm: 30
steps:
  - do: preflight
