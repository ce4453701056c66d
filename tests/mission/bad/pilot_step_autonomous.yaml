# expect: 'await_pilot' is a step of piloted flight
mission: not_piloted
steps:
  - do: preflight
  - do: await_pilot  # <-- error
