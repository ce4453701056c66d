# expect: with the arm out
mission: t
steps:
  - do: preflight
  - do: arm
  - do: takeoff
  - do: hold
  - do: tilt
    tilt_deg: 90
  - do: goto  # <-- error
    north_m: 5
    east_m: 0
    down_m: -2
  - do: stow
  - do: land
