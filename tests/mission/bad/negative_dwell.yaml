# expect: greater than or equal to 0
mission: t
flies: false
steps:
  - do: dwell
    duration_s: -3  # <-- error
