# expect: wrong unit: the key is extension_mm
mission: t
steps:
  - do: preflight
  - do: arm
  - do: takeoff
  - do: hold
  - do: extend
    extension_m: 0.04  # <-- error
  - do: land
