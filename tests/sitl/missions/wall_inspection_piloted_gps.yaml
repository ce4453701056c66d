# PX4 SITL copy of missions/wall_inspection_piloted.yaml for a GPS vehicle (SIH): the same piloted
# flight with the hold and drift tolerances of its positioning source (PX4 holds a GPS vehicle
# within about 0.3-0.5 m, in POSCTL as in its own hold; tiltx_mission/vehicle/hold.py). Only the
# vehicle and failsafe tolerances differ from the original, and the arm steps' timeouts: each arm
# move waits for the pilot's stable hover again, which on GPS can take a minute.
# Flight test 2 of the Tilt-X paper as the paper flew it: a pilot flies, the mission runs the arm.
#
# "The CAAMS was flown in position-control mode toward the conduit and hovered in close proximity
# based on precomputed positions." The pilot arms, takes off and flies in POSCTL; the mission sends
# no vehicle command at all. It waits for the pilot's vehicle (armed, in the air, POSCTL), guides
# the pilot to the precomputed hover point in front of the conduit (forward/right/down in the
# vehicle's own frame and the yaw error, HOLD HERE within tolerance: on the dashboard and in the
# link messages), and once the hover is stable and the operator confirms, tilts, extends and
# inserts the tip. Any failsafe retracts the arm and tells the pilot to land (docs/piloted.md).
mission: wall_inspection_piloted_gps
description: Paper flight test 2, piloted - deploy the tip through a conduit while the pilot holds the hover
profile: default
flies: true

vehicle:
  control: pilot                # the pilot flies (RC, position mode); we move only the arm
  pilot_modes: [POSCTL]
  positioning: gps              # PX4 SITL's SIH quadrotor
  takeoff_altitude_m: 2.0       # the pilot hovers at about this altitude before the guidance
  hold_tolerance_m: 0.5         # stable hover: within 50 cm of the hover point (GPS) ...
  hold_max_speed_m_s: 0.4       # ... slower than 40 cm/s (the GPS estimate wanders) ...
  hold_stable_s: 3              # ... for 3 s before the arm may move
  min_battery_percent: 35

failsafe:
  drift_tolerance_m: 1.5        # the arm retracts beyond 1.5 m (GPS); on SITL the pilot held within 0.7 m of it with the arm out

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
    timeout_s: 150
    tilt_deg: 90
  - do: extend
    timeout_s: 150
    extension_mm: 20
    label: extend to the conduit mouth
  - do: insert
    timeout_s: 150
    distance_mm: 45
    label: insert the tip through the conduit
  - do: dwell
    duration_s: 5
    label: inspect
  - do: retract
    timeout_s: 150
    label: pull the tip out of the conduit
  - do: stow
    timeout_s: 150
  - do: await_landing
    label: wait for the pilot to land
