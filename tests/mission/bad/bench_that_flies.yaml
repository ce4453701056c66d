# expect: a bench mission must set flies: false
mission: t
bench: {throttle_method: operator_rc}
flies: true  # <-- error
steps:
  - do: preflight
