# expect: in piloted flight must follow a 'confirm' after the 'pilot_hold'
mission: piloted_no_confirm
vehicle:
  control: pilot
steps:
  - do: preflight
  - do: await_pilot
  - do: pilot_hold
  - do: tilt  # <-- error
    tilt_deg: 45
  - do: stow
  - do: await_landing
