# expect: needs a flying mission
mission: t
bench: {}
flies: false
steps:
  - do: arm  # <-- error
