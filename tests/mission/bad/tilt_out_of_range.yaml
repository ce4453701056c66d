# expect: above max
mission: t
steps:
  - do: preflight
  - do: arm
  - do: takeoff
  - do: hold
  - do: tilt
    tilt_deg: 120  # <-- error
  - do: stow
  - do: land
