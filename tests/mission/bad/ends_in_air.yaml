# expect: ends with the vehicle in the air
mission: t
steps:
  - do: preflight
  - do: arm
  - do: takeoff
  - do: hold  # <-- error
