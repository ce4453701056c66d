# expect: needs a 'do:' key
mission: t
steps:
  - do: preflight
  - tilt_deg: 30  # <-- error
