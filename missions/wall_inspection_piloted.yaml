# Flight test 2 of the Tilt-X paper as the paper flew it: a pilot flies, the mission runs the arm.
#
# "The CAAMS was flown in position-control mode toward the conduit and hovered in close proximity
# based on precomputed positions." The pilot arms, takes off and flies in POSCTL; the mission sends
# no vehicle command at all. It waits for the pilot's vehicle (armed, in the air, POSCTL), guides
# the pilot to the precomputed hover point in front of the conduit (forward/right/down in the
# vehicle's own frame and the yaw error, HOLD HERE within tolerance: on the dashboard and in the
# link messages), and once the hover is stable and the operator confirms, tilts, extends and
# inserts the tip. Any failsafe retracts the arm and tells the pilot to land (docs/piloted.md).
mission: wall_inspection_piloted
description: Paper flight test 2, piloted - deploy the tip through a conduit while the pilot holds the hover
profile: default
flies: true

vehicle:
  control: pilot                # the pilot flies (RC, position mode); we move only the arm
  pilot_modes: [POSCTL]
  positioning: mocap-vision     # indoors with motion capture (the paper)
  takeoff_altitude_m: 2.0       # the pilot hovers at about this altitude before the guidance
  hold_tolerance_m: 0.15        # stable hover: within 15 cm of the hover point ...
  hold_max_speed_m_s: 0.15      # ... slower than 15 cm/s ...
  hold_stable_s: 3              # ... for 3 s before the arm may move
  min_battery_percent: 35

failsafe:
  drift_tolerance_m: 0.25       # during manipulation: the arm retracts beyond 25 cm (the pilot has the vehicle)

targets:
  conduit:
    point_ned_m: [4.0, 0.0, -2.0]  # the conduit mouth on the wall: 4 m north of home, 2 m up
    direction_ned: [1, 0, 0]       # the conduit runs north, into the wall
    standoff_mm: 20
    depth_mm: 45

steps:
  - do: preflight
  - do: await_pilot
    label: wait for the pilot (armed, in the air, POSCTL)
  - do: pilot_hold
    target: conduit
    label: guide the pilot to the hover point facing the conduit
  - do: confirm
    prompt: The pilot holds in front of the conduit. Deploy the arm?
  - do: tilt
    tilt_deg: 90
  - do: extend
    extension_mm: 20
    label: extend to the conduit mouth
  - do: insert
    distance_mm: 45
    label: insert the tip through the conduit
  - do: dwell
    duration_s: 5
    label: inspect
  - do: retract
    label: pull the tip out of the conduit
  - do: stow
  - do: await_landing
    label: wait for the pilot to land
