# expect: the telescope stops at 75 mm
mission: t
targets:
  conduit:  # <-- error
    point_ned_m: [4, 0, -2]
    direction_ned: [1, 0, 0]
    standoff_mm: 20
    depth_mm: 90
steps:
  - do: preflight
