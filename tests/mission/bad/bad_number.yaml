# expect: valid number
mission: t
flies: false
steps:
  - do: dwell
    duration_s: five  # <-- error
