# Loadwatch design spec: a Franka Emika Panda (7 joints) from its URDF.
#
# The rigid body comes from the Panda URDF of `example-robot-data` (install the
# extra: pip install 'loadwatch[robots]'); joint friction from the published
# identification of Gaz et al. (IEEE RA-L 2019); everything else carries its
# reason here, as in `paper-2dof`.
schema_version: 1
name: panda
description: >
  Franka Emika Panda, 7 revolute joints (fingers locked), gravity along -z,
  computed-torque PD control at 1 kHz, joint friction after Gaz et al. 2019
  with load-dependent Coulomb and static levels, one PI-observer gain
  certified over the whole workspace, +100 % overloads on each joint in turn
  and a push on the hand; controller and observer model 5 % low in inertia
  and friction.

robot:
  kind: urdf
  urdf: example-robot-data:panda
  joints: [panda_joint1, panda_joint2, panda_joint3, panda_joint4, panda_joint5,
           panda_joint6, panda_joint7]
  # The fingers are prismatic: locked half open (they are not actuated here).
  locked_joints:
    - {joint: panda_finger_joint1, position: 0.02}
    - {joint: panda_finger_joint2, position: 0.02}
  gravity_m_s2: [0.0, 0.0, -9.81]
  tool_frame: panda_hand_tcp
  # Reflected rotor inertia, not in the URDF and not published by Franka:
  # 0.1 kg m^2 per joint, the value of the MuJoCo Menagerie Panda model.  It
  # matters: without it the wrist's smallest inertia is 0.004 kg m^2 and
  # H^-1 H' reaches 100 1/s at 1 rad/s (17 1/s with it).
  armature_kg_m2: [0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1]

friction:
  # Gaz et al. 2019 (RA-L, "Dynamic identification of the Franka Emika Panda
  # robot with retrieval of feasible parameters using penalty-based
  # optimization"), per joint: tau_f = phi1 / (1 + exp(-phi2 (q' + phi3)))
  # - phi1 / (1 + exp(-phi2 phi3)), with
  #   phi1 = 0.54615 0.87224 0.64068 1.2794 0.83904 0.30301 0.56489 Nm,
  #   phi2 = 5.1181 9.0657 10.136 5.5903 8.3469 17.133 10.336 s/rad.
  # The sigmoid swings by phi1 from full reverse to full forward speed, so the
  # Coulomb level of eq 4 is phi1 / 2; it has no viscous slope (Fv 0) and no
  # breakaway peak it could resolve (its 1/phi2 = 0.06-0.2 rad/s transition
  # smooths what the bristles model): Fs is 1.1 x Fc and the Stribeck
  # velocity 0.02 rad/s, as for the geared joints of `paper-2dof`.  The
  # offsets phi3 (0.4-4.6 % asymmetry) have no place in eq 4 and are dropped.
  # - sigma0 1e4 Nm/rad: presliding displacement Fs/sigma0 of 15-70 urad.
  # - sigma1 30 Nm s/rad: about sqrt(sigma0 x 0.1 kg m^2), near critical for
  #   the armature.
  # - F_CL 0.15, F_SCL 0.05: load-dependent levels (eq 7, Bittencourt et al.
  #   2010) of a harmonic drive of about 85 % efficiency, as in `paper-2dof`:
  #   Gaz et al. identified the unloaded robot, so the load terms are chosen.
  joints:
    - {sigma0_Nm_rad: 1.0e4, sigma1_Nms_rad: 30.0, Fv_Nms_rad: 0.0, Fc_Nm: 0.27308,
       Fs_Nm: 0.30038, qs_rad_s: 0.02, F_CL: 0.15, F_SCL: 0.05}
    - {sigma0_Nm_rad: 1.0e4, sigma1_Nms_rad: 30.0, Fv_Nms_rad: 0.0, Fc_Nm: 0.43612,
       Fs_Nm: 0.47973, qs_rad_s: 0.02, F_CL: 0.15, F_SCL: 0.05}
    - {sigma0_Nm_rad: 1.0e4, sigma1_Nms_rad: 30.0, Fv_Nms_rad: 0.0, Fc_Nm: 0.32034,
       Fs_Nm: 0.35237, qs_rad_s: 0.02, F_CL: 0.15, F_SCL: 0.05}
    - {sigma0_Nm_rad: 1.0e4, sigma1_Nms_rad: 30.0, Fv_Nms_rad: 0.0, Fc_Nm: 0.6397,
       Fs_Nm: 0.70367, qs_rad_s: 0.02, F_CL: 0.15, F_SCL: 0.05}
    - {sigma0_Nm_rad: 1.0e4, sigma1_Nms_rad: 30.0, Fv_Nms_rad: 0.0, Fc_Nm: 0.41952,
       Fs_Nm: 0.46147, qs_rad_s: 0.02, F_CL: 0.15, F_SCL: 0.05}
    - {sigma0_Nm_rad: 1.0e4, sigma1_Nms_rad: 30.0, Fv_Nms_rad: 0.0, Fc_Nm: 0.151505,
       Fs_Nm: 0.16666, qs_rad_s: 0.02, F_CL: 0.15, F_SCL: 0.05}
    - {sigma0_Nm_rad: 1.0e4, sigma1_Nms_rad: 30.0, Fv_Nms_rad: 0.0, Fc_Nm: 0.282445,
       Fs_Nm: 0.31069, qs_rad_s: 0.02, F_CL: 0.15, F_SCL: 0.05}

controller:
  law: computed_torque
  sample_time_s: 0.001        # 1 kHz, the Panda's torque-control rate
  gains:
    # Error poles at a double -50 rad/s, as in `paper-2dof`.
    pd: {kp_1_s2: [2500.0, 2500.0, 2500.0, 2500.0, 2500.0, 2500.0, 2500.0],
         kd_1_s: [100.0, 100.0, 100.0, 100.0, 100.0, 100.0, 100.0]}
  # The paper's robustness test: model 5 % low in inertia and friction.
  mismatch: {inertia: -0.05, mass: 0.0, friction: -0.05, load_friction: -0.05}

observers:
  dob:
    kd_rad_s: [25.0, 25.0, 25.0, 25.0, 25.0, 25.0, 25.0]   # the paper's k_d
  band:
    enter_rad_s: [0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05]
    exit_rad_s: [0.10, 0.10, 0.10, 0.10, 0.10, 0.10, 0.10]
    exit_dwell_s: 0.02

detector:
  # 1.6 x the nominal joint loads below: the campaign's 10 % load range plus
  # five standard deviations of the PI estimate's noise at 1.5 x the nominal
  # encoder noise (measured: 0.6-1.2 Nm on the large joints; at 1.5 x nominal
  # loads the PI observer raised false alarms in 11 % of healthy campaign runs
  # at twice the encoder noise).
  threshold: {kind: constant, tau_Lmax_Nm: [16.0, 32.0, 16.0, 24.0, 4.8, 4.8, 1.6]}
  release_ratio: 0.9
  persistence_s: 0.003
  collision_window_s: 0.02

scheduling:
  # One gain for every configuration and every speed up to 0.6 rad/s (the
  # references reach 0.3 rad/s): the bounds are taken over the URDF's joint
  # ranges (design.synthesis.workspace).
  structure: workspace
  configuration: []
  speed:
    - {joint: 1, breakpoints_rad_s: [0.05, 0.6]}
    - {joint: 2, breakpoints_rad_s: [0.05, 0.6]}
    - {joint: 3, breakpoints_rad_s: [0.05, 0.6]}
    - {joint: 4, breakpoints_rad_s: [0.05, 0.6]}
    - {joint: 5, breakpoints_rad_s: [0.05, 0.6]}
    - {joint: 6, breakpoints_rad_s: [0.05, 0.6]}
    - {joint: 7, breakpoints_rad_s: [0.05, 0.6]}
  max_acceleration_rad_s2: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
  hysteresis: 0.02

lmi:
  # The options of `paper-2dof`.
  formulation: mean_square
  decay_rate_rad_s: 40.0
  pole_disk_radius_rad_s: 100.0
  lyapunov: per_cell
  margin: 1.0e-6
  model_error_bounds: {inertia: 0.05, mass: 0.05, friction: 0.05, load_friction: 0.05}
  process_noise_weight: 0.02
  solver: CLARABEL
  workers: 0

simulation:
  duration_s: 15.0
  # Two plant steps per controller sample: against ten, the overload run's
  # positions differ by 3e-6 rad, the PI estimates by 0.009 Nm, no alarm
  # changes, and the compiled loop runs 4x faster (the 7-joint rigid body
  # costs about 3 us per evaluation).
  plant_step_s: 5.0e-4
  seed: 2019
  trajectory:
    # Every joint swings at 0.3 rad/s from the ready pose, reversing every
    # 5 s; joint k's reversals fall outside its fault window (1 + 2 (k - 1) s,
    # 1 s long), so each overload meets a moving joint.  Swings of 1.5 rad
    # stay inside the URDF's joint ranges.
    joints:
      - q0_rad: 0.0
        phases: &reverse_at_3
          - {duration_s: 0.5, to_rad_s: 0.3}
          - {duration_s: 2.5, to_rad_s: 0.3}
          - {duration_s: 1.0, to_rad_s: -0.3}
          - {duration_s: 4.0, to_rad_s: -0.3}
          - {duration_s: 1.0, to_rad_s: 0.3}
          - {duration_s: 4.0, to_rad_s: 0.3}
          - {duration_s: 1.0, to_rad_s: -0.3}
          - {duration_s: 1.0, to_rad_s: -0.3}
      - q0_rad: 0.0
        phases: &reverse_at_1_5
          - {duration_s: 0.5, to_rad_s: 0.3}
          - {duration_s: 1.0, to_rad_s: 0.3}
          - {duration_s: 1.0, to_rad_s: -0.3}
          - {duration_s: 4.0, to_rad_s: -0.3}
          - {duration_s: 1.0, to_rad_s: 0.3}
          - {duration_s: 4.0, to_rad_s: 0.3}
          - {duration_s: 1.0, to_rad_s: -0.3}
          - {duration_s: 2.5, to_rad_s: -0.3}
      - q0_rad: 0.0
        phases: &reverse_at_2
          - {duration_s: 0.5, to_rad_s: 0.3}
          - {duration_s: 1.5, to_rad_s: 0.3}
          - {duration_s: 1.0, to_rad_s: -0.3}
          - {duration_s: 4.0, to_rad_s: -0.3}
          - {duration_s: 1.0, to_rad_s: 0.3}
          - {duration_s: 4.0, to_rad_s: 0.3}
          - {duration_s: 1.0, to_rad_s: -0.3}
          - {duration_s: 2.0, to_rad_s: -0.3}
      - {q0_rad: -1.5708, phases: *reverse_at_3}
      - {q0_rad: 0.0, phases: *reverse_at_2}
      - {q0_rad: 1.5708, phases: *reverse_at_3}
      - {q0_rad: 0.7854, phases: *reverse_at_2}
  loads:
    # Joint loads of a Panda holding a few kilograms: largest at the shoulder
    # and elbow (joints 2 and 4), small at the wrist; noise 5 % of nominal.
    nominal_Nm: [10.0, 20.0, 10.0, 15.0, 3.0, 3.0, 1.0]
    noise_std_Nm: [0.5, 1.0, 0.5, 0.75, 0.15, 0.15, 0.05]
  measurement_noise:
    # As `paper-2dof`: a 20-bit encoder and its velocity by differencing.
    position_std_rad: 2.0e-6
    velocity_std_rad_s: 2.0e-3
  scenarios:
    - name: overload-each-joint
      description: +100 % on joint k from 1 + 2 (k - 1) s for 1 s, joints 1 to 7 in turn
      faults:
        - {kind: step, joint: 1, start_s: 1.0, end_s: 2.0, magnitude: 1.0}
        - {kind: step, joint: 2, start_s: 3.0, end_s: 4.0, magnitude: 1.0}
        - {kind: step, joint: 3, start_s: 5.0, end_s: 6.0, magnitude: 1.0}
        - {kind: step, joint: 4, start_s: 7.0, end_s: 8.0, magnitude: 1.0}
        - {kind: step, joint: 5, start_s: 9.0, end_s: 10.0, magnitude: 1.0}
        - {kind: step, joint: 6, start_s: 11.0, end_s: 12.0, magnitude: 1.0}
        - {kind: step, joint: 7, start_s: 13.0, end_s: 14.0, magnitude: 1.0}
    - name: healthy
      description: the same run without faults -- no alarm may rise
      faults: []
    - name: collision
      description: a 40 N push on the hand (x and y of the base frame) for 0.3 s at 6.5 s
      faults:
        - {kind: collision, start_s: 6.5, end_s: 6.8, force_N: [28.3, 28.3, 0.0]}
    - name: collision-link4
      # Link 4 (the elbow) carries joints 1-4 before it: a push 8 cm off the
      # joint-4 axis loads all four.
      description: a 60 N push on link 4, 8 cm from its joint axis, for 0.3 s at 6.5 s
      faults:
        - {kind: collision, start_s: 6.5, end_s: 6.8, force_N: [0.0, 42.4, 42.4],
           link: panda_link4, point_m: [0.08, 0.0, 0.0]}

campaign:
  runs: 200
  seed: 7
  controller: pd
  healthy_fraction: 0.3
  # The robot around its identified model: inertias, friction and load
  # coefficients within 5 %, masses within 2 % (gravity is what an
  # identification pins best, and a 5 % mass error on a 30 Nm gravity torque
  # reads as a 10 Nm load: the load acts through F_CL = 0.15), loads within
  # 10 % of nominal (the range the thresholds are set for), encoder noise
  # within 50 %.
  plant_error_bounds: {inertia: 0.05, mass: 0.02, friction: 0.05, load_friction: 0.05}
  load_scale: {lo: 0.9, hi: 1.1}
  load_noise_scale: {lo: 0.5, hi: 1.5}
  measurement_noise_scale: {lo: 0.5, hi: 1.5}
  faults:
    kinds: {step: 0.5, ramp: 0.25, collision: 0.25}
    magnitude: {lo: 0.1, hi: 2.0}
    onset_s: {lo: 0.2, hi: 12.0}
    duration_s: {lo: 1.0, hi: 3.0}
    ramp_rise_s: {lo: 0.5, hi: 2.0}
    collision_force_N: {lo: 20.0, hi: 80.0}
  false_alarm_target: 0.01
  threshold_scales: {min: 0.5, max: 3.0, count: 51}

checks:
  max_detection_delay_s: 0.05  # the issue's target: 50 ms from the first observable sample
  delay_measured_from: observable
  max_false_alarms: 0
  require_isolation: true
  recovery_s: 0.5
