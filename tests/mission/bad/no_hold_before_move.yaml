# expect: must follow a 'hold' step
mission: t
steps:
  - do: preflight
  - do: arm
  - do: takeoff
  - do: tilt  # <-- error
    tilt_deg: 30
  - do: stow
  - do: land
