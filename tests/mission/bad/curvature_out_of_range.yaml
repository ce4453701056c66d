# expect: curvature
mission: t
steps:
  - do: preflight
  - do: arm
  - do: takeoff
  - do: hold
  - do: bend
    kappa_per_m: 30  # <-- error
    phi_deg: 0
  - do: stow
  - do: land
