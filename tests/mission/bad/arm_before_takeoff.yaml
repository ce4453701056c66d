# expect: on the ground, but this mission flies
mission: t
steps:
  - do: preflight
  - do: tilt  # <-- error
    tilt_deg: 90
  - do: stow
  - do: arm
  - do: takeoff
  - do: land
