# expect: nested more than 32 levels deep
mission: deep
flies: false
steps:
  - do: dwell
    duration_s: [[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[1]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]  # <-- error
