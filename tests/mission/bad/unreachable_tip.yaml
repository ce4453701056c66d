# expect: unreachable
mission: t
steps:
  - do: preflight
  - do: arm
  - do: takeoff
  - do: hold
  - do: tip_target
    point_u_mm: [2000, 0, 0]  # <-- error
  - do: stow
  - do: land
