# A short piloted flight for the piloted failsafe drills: the (simulated) pilot takes off and
# hovers in POSCTL, the arm deploys after the stable hover and the confirm, dwells, stows; the
# pilot lands. The mission sends no vehicle command.
mission: short_piloted
flies: true
vehicle:
  control: pilot
  takeoff_altitude_m: 1.5
  hold_tolerance_m: 0.3
  hold_max_speed_m_s: 0.3
  hold_stable_s: 1
  min_battery_percent: 30
steps:
  - do: preflight
  - do: await_pilot
  - do: pilot_hold
  - do: confirm
    prompt: The pilot holds. Deploy the arm?
  - do: tilt
    tilt_deg: 45
  - do: extend
    extension_mm: 30
  - do: dwell
    duration_s: 15
  - do: stow
  - do: await_landing
