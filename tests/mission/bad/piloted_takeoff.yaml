# expect: 'takeoff' commands the vehicle, but this mission is piloted
mission: piloted_takeoff
vehicle:
  control: pilot
steps:
  - do: preflight
  - do: takeoff  # <-- error
  - do: await_landing
