# expect: unknown step kind 'fly'
mission: t
steps:
  - do: preflight
  - do: fly  # <-- error
    north_m: 3
