# expect: recursive YAML alias *loop
mission: loop
flies: false
steps: &loop
  - do: dwell
    duration_s: 1
  - *loop  # <-- error
