# expect: extension
mission: t
steps:
  - do: preflight
  - do: arm
  - do: takeoff
  - do: hold
  - do: extend
    extension_mm: 100  # <-- error
  - do: stow
  - do: land
