# Tilt-X hardware profile: the build described in Uthayasooriyan et al., "Tilt-X: Enabling
# Compliant Aerial Manipulation through a Tiltable-Extensible Continuum Manipulator".
#
# Every value marked PLACEHOLDER is NOT given by the paper: it is a plausible value for the build
# so that the software runs. Measure it on your arm and keep your own copy of this file
# (`tiltx-mission ... --profile my_arm.yaml`). Units are in the key names.
name: tiltx-paper
description: Tilt-X on a Holybro X500 V2, five XL330-M288-T on a U2D2 (paper build)

geometry:
  telescope_fixed_length_mm: 131        # s (paper)
  extension_min_mm: 0                   # beta range (paper: 0-75 mm)
  extension_max_mm: 75
  tilt_min_deg: 0                       # alpha range (paper: 0 = down, 90 = forward)
  tilt_max_deg: 90
  # stow_tilt_deg: unset = straight down (tilt_min_deg) when the tip then clears the ground on the
  #   landing gear (airframe.gear_height_mm), else the smallest tilt that does; `validate` says which
  section_length_mm: 200                # L  PLACEHOLDER (with hinge_offset.x_mm = 60 it matches the
                                        #    paper's ~16 cm wall clearance at tilt 90, beta 75)
  section_diameter_mm: 20               # paper
  cable_offset_mm: 7                    # d  PLACEHOLDER (inside the 20 mm section)
  cable_angles_deg: [0, 120, 240]       # three cables at 120 deg, cable 1 on section-base x (paper)
  tilt_pulley:                          # cable-1 path through pulley 2 (eq TiltPulley_CableLength)
    pulley1_x_mm: -12                   # c1 = (x1, y1)  PLACEHOLDER
    pulley1_y_mm: 18                    #                PLACEHOLDER
    pulley2_radius_mm: 10               # r              PLACEHOLDER
  hinge_offset:                         # {U} -> {H}: T_x(Hx) T_y(Hy) T_z(-Hz)
    x_mm: 60                            # PLACEHOLDER
    y_mm: 0                             # PLACEHOLDER
    z_mm: 40                            # PLACEHOLDER (hinge below the hub)

drives:
  worm_ratio: 35                        # N_w, single-start worm 35:1 (paper)
  spur_ratio: 1.0                       # N_t leadscrew turns per motor turn  PLACEHOLDER
  leadscrew_pitch_mm: 8                 # P  PLACEHOLDER (T8 lead 8 mm)
  spool_radius_mm: [6, 6, 6]            # r_c-motor_i  PLACEHOLDER
  tilt_sign: 1                          # PLACEHOLDER (check on the bench: +q4 raises the arm)
  telescope_sign: 1                     # PLACEHOLDER (check on the bench: +q5 extends)

# Profile acceleration 0 = unlimited on a Dynamixel: the host streams shaped trajectories
# (velocity- and acceleration-limited, 100 Hz) and each servo follows its goal within its profile
# velocity; a servo-side acceleration profile would add a lag of v^2/2A to every streamed goal.
servos:                                 # XL330-M288-T, Protocol 2.0
  model_number: 1200
  baud: 1000000
  return_delay_us: 0
  bus_watchdog_ms: 100                  # servos stop if the host is silent this long
  read_mode: auto                       # fast sync read if the servos answer it at configure, else sync
  tendon1:   {id: 1, mode: extended_position, zero_offset_ticks: 0, direction: 1, current_limit_ma: 900,
              profile_velocity_rev_min: 80, profile_acceleration_rev_min2: 0}
  tendon2:   {id: 2, mode: extended_position, zero_offset_ticks: 0, direction: 1, current_limit_ma: 900,
              profile_velocity_rev_min: 80, profile_acceleration_rev_min2: 0}
  tendon3:   {id: 3, mode: extended_position, zero_offset_ticks: 0, direction: 1, current_limit_ma: 900,
              profile_velocity_rev_min: 80, profile_acceleration_rev_min2: 0}
  # Tilt worm: 90 deg of tilt is 8.75 motor turns, so a single-turn mode cannot cover it;
  # current-based position keeps multi-turn range and caps the motor current, so a jam at an end
  # stop cannot strip the 3D-printed worm. The worm is self-locking: holding needs no current.
  tilt:      {id: 4, mode: current_based_position, zero_offset_ticks: 0, direction: 1, current_limit_ma: 600,
              profile_velocity_rev_min: 80, profile_acceleration_rev_min2: 0}
  telescope: {id: 5, mode: extended_position, zero_offset_ticks: 0, direction: 1, current_limit_ma: 700,
              profile_velocity_rev_min: 80, profile_acceleration_rev_min2: 0}

limits:
  max_curvature_per_m: 7.5              # bend angle kappa*L up to ~86 deg  PLACEHOLDER
  max_tendon_travel_mm: 110             # PLACEHOLDER
  tilt_speed_deg_s: 10                  # XL330 ~103 rev/min no-load through 35:1 is ~17 deg/s
  tilt_accel_deg_s2: 20
  extension_speed_mm_s: 10              # ~103 rev/min x 8 mm lead is ~13 mm/s
  extension_accel_mm_s2: 20
  curvature_rate_per_m_s: 4
  curvature_accel_per_m_s2: 10
  phi_rate_deg_s: 60
  phi_accel_deg_s2: 120
  tracking_error_deg: 25                # motor-shaft angle, commanded vs measured
  retract_speed_factor: 1.5             # failsafe retract runs this much faster than normal moves

airframe:
  name: Holybro X500 V2
  wheelbase_radius_mm: 250              # paper
  propeller_radius_mm: 127              # 1045 propeller (paper)
  motor_arm_angle_deg: 45               # X frame
  min_wall_clearance_mm: 100            # propeller tips to a wall, at the least
  gear_height_mm: 450                   # hub above the ground on the landing gear  PLACEHOLDER: measure it.
                                        #   The stowed arm (tilt 0, straight down) reaches hinge 40 + s 131 +
                                        #   L 200 = 371 mm below the hub, so the gear must be taller than that
                                        #   (the stock X500 V2 gear is not): `validate` checks every pose.
  min_ground_clearance_mm: 50           # the tip above the ground, at the least

# The build's tolerances: how far the real arm may be from the nominal values above (± true minus
# nominal; stiffnesses a ratio either way of sim_arm's). `tiltx-mission calibrate` keeps every
# identified value within them and reports a value that ends on one as "at bound".
tolerances:                             # PLACEHOLDER: state your build's
  section_length_mm: 10                 # ± L
  cable_offset_mm: 3                    # ± d
  spool_radius_mm: 1                    # ± each spool radius, with the cable's winding
  cable_length_mm: 5                    # ± each cable's length at the zero (slack or preload)
  tilt_offset_deg: 3                    # ± the tilt at the servo's zero
  telescope_offset_mm: 5                # ± s
  hinge_offset_mm: 5                    # ± each of x, y, z
  backbone_ei_ratio: 5                  # E*I within [EI/5, EI*5] of sim_arm's
  tendon_ea_ratio: 5                    # E*A likewise
  friction_coefficient_max: 1.0         # friction within [0, 1]

# Simulator only: the physical arm that the emulated bench measures (statics of the section with
# backbone stiffness, self-weight, tendon stiffness and friction; tiltx_mission.kinematics.physical).
# Tolerances are true minus nominal. These values make the constant-curvature model miss the
# simulated tip by the paper's order: mean over the Exp 1 cases ~90 mm in slice 1, 104-134 mm in
# slices 2-4 (docs/kinematics.md). A profile from `tiltx-mission calibrate` has the identified
# mechanics here and zero tolerances (folded into the geometry and servo zero offsets above).
sim_arm:
  links: 10                             # segments of the reduced model
  backbone_ei_n_mm2: 2000               # E*I (nitinol rod ~0.9 mm)
  section_mass_g: 40                    # discs + backbone, spread along the section
  tip_mass_g: 15                        # tip disc + marker tree
  payload_g: 0
  friction_coefficient: 0.15            # tendon on eyelets (capstan)
  tendon_ea_n: 300                      # tendon with its routing, spool and discs, lumped
  tendon_route_length_mm: 250           # spool to section base at zero extension
  gravity_u_m_s2: [0, 0, -9.81]         # vehicle level on the bench
  section_length_error_mm: 5
  cable_offset_error_mm: -2
  spool_radius_error_mm: [0.5, -0.3, 0.2]
  cable_length_error_mm: [1.5, 1.0, 1.2]  # + = slack at the zero
  tilt_offset_deg: 1
  telescope_offset_mm: 2
  hinge_offset_error_mm: [2, -1, 3]
  mocap_noise_mm: 0.2                   # emulated motion capture, 1 sigma per axis
