# expect: refused unless the mission has a bench
mission: t
flies: false
steps:
  - do: confirm
    prompt: spin up?
  - do: throttle  # <-- error
    throttle: 1.0
  - do: throttle
    throttle: 0
  - do: confirm
    prompt: stopped?
