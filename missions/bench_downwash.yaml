# Bench experiments 2-4 of the Tilt-X paper: end-effector accuracy under propeller downwash.
#
# Slice 1 of the sample grid only (bend-plane angles every 30 deg), each point held 10 s, 3 repeats,
# first with the propellers off (the reference: its mean pose per point) and then at full throttle:
#   exp2 free air   tilt 0, 30, 90 deg x extension 0 and 75 mm
#   exp3 near a wall   (board in front, ~16 cm from the propeller tips)  tilt 90, 75 mm
#   exp4 near the ground (board below the tip, 65 cm from the UAV base)  tilt 0 and 30, 75 mm
#
# Throttle on a locked bench: this mission declares `bench:` and `flies: false`, so the vehicle is
# never flown; the propellers are spun by the OPERATOR'S RC (throttle_method: operator_rc): every
# throttle step asks the operator to set the throttle and confirm, with a confirmation before
# spinning up and after stopping. (px4_motor_test, PX4's actuator test MAV_CMD_ACTUATOR_TEST, disarmed with COM_MOT_TEST_EN = 1, is the other method.)
mission: bench_downwash
description: Paper experiments 2-4 - slice 1 under full-throttle downwash, free air, wall and ground
profile: default
flies: false
manipulate_on_ground: true
bench:
  throttle_method: operator_rc

steps:
  - do: preflight
  # ---------------- exp2: free
  - do: confirm
    prompt: "exp2 free air: vehicle locked on the bench, nothing near the arm, propellers fitted. Ready?"
  - do: repeat
    times: 3
    steps:
      - do: sample_grid
        experiment: exp2
        condition: propellers_off
        tilt_deg: 0
        extension_mm: 0
        slices: [1]
        hold_point_s: 10
        throttle: 0.0
      - do: sample_grid
        experiment: exp2
        condition: propellers_off
        tilt_deg: 30
        extension_mm: 0
        slices: [1]
        hold_point_s: 10
        throttle: 0.0
      - do: sample_grid
        experiment: exp2
        condition: propellers_off
        tilt_deg: 90
        extension_mm: 0
        slices: [1]
        hold_point_s: 10
        throttle: 0.0
      - do: sample_grid
        experiment: exp2
        condition: propellers_off
        tilt_deg: 0
        extension_mm: 75
        slices: [1]
        hold_point_s: 10
        throttle: 0.0
      - do: sample_grid
        experiment: exp2
        condition: propellers_off
        tilt_deg: 30
        extension_mm: 75
        slices: [1]
        hold_point_s: 10
        throttle: 0.0
      - do: sample_grid
        experiment: exp2
        condition: propellers_off
        tilt_deg: 90
        extension_mm: 75
        slices: [1]
        hold_point_s: 10
        throttle: 0.0
  - do: confirm
    prompt: "exp2: propellers-off reference done. Area clear, spin up to FULL throttle?"
  - do: throttle
    throttle: 1.0
  - do: repeat
    times: 3
    steps:
      - do: sample_grid
        experiment: exp2
        condition: free
        tilt_deg: 0
        extension_mm: 0
        slices: [1]
        hold_point_s: 10
        throttle: 1.0
      - do: sample_grid
        experiment: exp2
        condition: free
        tilt_deg: 30
        extension_mm: 0
        slices: [1]
        hold_point_s: 10
        throttle: 1.0
      - do: sample_grid
        experiment: exp2
        condition: free
        tilt_deg: 90
        extension_mm: 0
        slices: [1]
        hold_point_s: 10
        throttle: 1.0
      - do: sample_grid
        experiment: exp2
        condition: free
        tilt_deg: 0
        extension_mm: 75
        slices: [1]
        hold_point_s: 10
        throttle: 1.0
      - do: sample_grid
        experiment: exp2
        condition: free
        tilt_deg: 30
        extension_mm: 75
        slices: [1]
        hold_point_s: 10
        throttle: 1.0
      - do: sample_grid
        experiment: exp2
        condition: free
        tilt_deg: 90
        extension_mm: 75
        slices: [1]
        hold_point_s: 10
        throttle: 1.0
  - do: throttle
    throttle: 0
  - do: confirm
    prompt: "exp2: propellers stopped and disarmed?"
  # ---------------- exp3: wall
  - do: confirm
    prompt: "exp3 wall: place the board in front of the vehicle, parallel to the propellers, ~16 cm from the propeller tips, nearly touching the tip at tilt 90 / 75 mm. Ready?"
  - do: repeat
    times: 3
    steps:
      - do: sample_grid
        experiment: exp3
        condition: propellers_off
        tilt_deg: 90
        extension_mm: 75
        slices: [1]
        hold_point_s: 10
        throttle: 0.0
  - do: confirm
    prompt: "exp3: propellers-off reference done. Area clear, spin up to FULL throttle?"
  - do: throttle
    throttle: 1.0
  - do: repeat
    times: 3
    steps:
      - do: sample_grid
        experiment: exp3
        condition: wall
        tilt_deg: 90
        extension_mm: 75
        slices: [1]
        hold_point_s: 10
        throttle: 1.0
  - do: throttle
    throttle: 0
  - do: confirm
    prompt: "exp3: propellers stopped and disarmed?"
  # ---------------- exp4: ground
  - do: confirm
    prompt: "exp4 ground: place the board under the tip, 65 cm below the UAV base. Ready?"
  - do: repeat
    times: 3
    steps:
      - do: sample_grid
        experiment: exp4
        condition: propellers_off
        tilt_deg: 0
        extension_mm: 75
        slices: [1]
        hold_point_s: 10
        throttle: 0.0
      - do: sample_grid
        experiment: exp4
        condition: propellers_off
        tilt_deg: 30
        extension_mm: 75
        slices: [1]
        hold_point_s: 10
        throttle: 0.0
  - do: confirm
    prompt: "exp4: propellers-off reference done. Area clear, spin up to FULL throttle?"
  - do: throttle
    throttle: 1.0
  - do: repeat
    times: 3
    steps:
      - do: sample_grid
        experiment: exp4
        condition: ground
        tilt_deg: 0
        extension_mm: 75
        slices: [1]
        hold_point_s: 10
        throttle: 1.0
      - do: sample_grid
        experiment: exp4
        condition: ground
        tilt_deg: 30
        extension_mm: 75
        slices: [1]
        hold_point_s: 10
        throttle: 1.0
  - do: throttle
    throttle: 0
  - do: confirm
    prompt: "exp4: propellers stopped and disarmed?"
  - do: stow
