# expect: unknown target 'pipe'
mission: t
targets:
  conduit:
    point_ned_m: [4, 0, -2]
    direction_ned: [1, 0, 0]
steps:
  - do: preflight
  - do: arm
  - do: takeoff
  - do: approach
    target: pipe  # <-- error
  - do: land
