# expect: YAML syntax error
mission: t
steps:
  - do: preflight
  - do: [dwell
    duration_s: 3  # <-- error
