# PX4 SITL copy of missions/wall_inspection.yaml for a GPS vehicle (SIH): the same flight with
# the hold and drift tolerances of its positioning source (PX4 holds a GPS vehicle within about
# 0.3-0.5 m; see tiltx_mission/vehicle/hold.py HOLD_ACCURACY_M). Only the vehicle and failsafe
# tolerances differ from the original.
# Flight test 2 of the Tilt-X paper: wall inspection through a conduit.
#
# Take off, fly to the hover point computed so that the arm at tilt 90 deg reaches the mouth of a
# conduit in a wall, hold, tilt to 90 deg, extend to the conduit mouth, insert the tip through it,
# dwell, retract, stow, fly back and land. Positions are PX4 local NED relative to home, metres
# (down is negative above the ground). Validate with `tiltx-mission validate` before flying.
mission: wall_inspection
description: Paper flight test 2 - deploy the tip through a conduit in a wall
profile: default
flies: true

vehicle:
  positioning: gps              # PX4 SITL's SIH quadrotor
  takeoff_altitude_m: 2.0
  hold_tolerance_m: 0.5         # stable hold: within 50 cm of the target (GPS) ...
  hold_max_speed_m_s: 0.4       # ... slower than 40 cm/s (the GPS estimate wanders) ...
  hold_stable_s: 3              # ... for 3 s before the arm moves
  min_battery_percent: 35

failsafe:
  drift_tolerance_m: 1.5        # during manipulation: retract, then hold, beyond 1.5 m (GPS: up to 1.1 m seen)

targets:
  conduit:
    point_ned_m: [4.0, 0.0, -2.0]  # the conduit mouth on the wall: 4 m north of home, 2 m up
    direction_ned: [1, 0, 0]       # the conduit runs north, into the wall
    standoff_mm: 20                # the straight arm at tilt 90 stops 20 mm short of the mouth
    depth_mm: 45                   # then the tip goes 45 mm into the conduit

steps:
  - do: preflight
  - do: arm
  - do: takeoff
  - do: hold
    label: settle after takeoff
  - do: approach
    target: conduit
    label: fly to the hover point facing the conduit
  - do: hold
    label: hold at the hover point
  - do: confirm
    prompt: Hovering in front of the conduit. Deploy the arm?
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
  - do: goto
    north_m: 0
    east_m: 0
    down_m: -2.0
    label: return above home
  - do: land
