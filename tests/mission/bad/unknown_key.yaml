# expect: unknown key
mission: t
steps:
  - do: preflight
  - do: arm
  - do: takeoff
  - do: hold
  - do: tilt
    tilt_dg: 90  # <-- error
  - do: land
