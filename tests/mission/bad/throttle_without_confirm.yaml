# expect: must follow a 'confirm' step
mission: t
flies: false
bench: {throttle_method: operator_rc}
steps:
  - do: throttle  # <-- error
    throttle: 1.0
  - do: throttle
    throttle: 0
  - do: confirm
    prompt: stopped?
