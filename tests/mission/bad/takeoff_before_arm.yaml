# expect: 'takeoff' before 'arm'
mission: t
steps:
  - do: preflight
  - do: takeoff  # <-- error
  - do: land
