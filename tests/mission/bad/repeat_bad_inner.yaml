# expect: above max
mission: t
flies: false
manipulate_on_ground: true
steps:
  - do: repeat
    times: 2
    steps:
      - do: tilt
        tilt_deg: 95  # <-- error
      - do: stow
