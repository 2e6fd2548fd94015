# Loadwatch design spec: a Universal Robots UR5 (6 joints) from its URDF.
#
# The rigid body comes from the UR5 URDF of `example-robot-data` (install the
# extra: pip install 'loadwatch[robots]'); the rest follows the `panda`
# example, each value with its reason.
schema_version: 1
name: ur5
description: >
  Universal Robots UR5, 6 revolute joints, gravity along -z, computed-torque
  PD control at 1 kHz, LuGre joint friction with load-dependent Coulomb and
  static levels, one PI-observer gain certified over the whole workspace,
  +100 % overloads on each joint in turn and a push on the tool flange;
  controller and observer model 5 % low in inertia and friction.

robot:
  kind: urdf
  urdf: example-robot-data:ur5
  joints: [shoulder_pan_joint, shoulder_lift_joint, elbow_joint, wrist_1_joint, wrist_2_joint,
           wrist_3_joint]
  gravity_m_s2: [0.0, 0.0, -9.81]
  tool_frame: tool0
  # Reflected rotor inertia, not in the URDF: 0.1 kg m^2 per joint, the
  # value of the MuJoCo Menagerie UR5e model.  Without it the wrist's smallest
  # inertia is 0.016 kg m^2 and a viscous-friction compensation of one
  # 1 ms sample overshoots (the closed loop diverges on the wrist).
  armature_kg_m2: [0.1, 0.1, 0.1, 0.1, 0.1, 0.1]

friction:
  # No per-joint identification of the UR5 is published in the form of eq 4
  # that we could cite.  Chosen like the Panda's (Gaz et al. 2019) scaled by
  # the joints' rated torques (the URDF's effort limits, 150 Nm for the three
  # large joints and 28 Nm for the wrist): Coulomb 2 % of rated torque, 3.0 and
  # 0.56 Nm; Fs 1.1 x Fc; Fv 0; qs 0.02 rad/s; sigma0 1e4 Nm/rad; sigma1
  # 30 Nm s/rad.  F_CL 0.15 and F_SCL 0.05 as in `paper-2dof` and `panda`
  # (a gear train of about 85 % efficiency).
  joints:
    - {sigma0_Nm_rad: 1.0e4, sigma1_Nms_rad: 30.0, Fv_Nms_rad: 0.0, Fc_Nm: 3.0,
       Fs_Nm: 3.3, qs_rad_s: 0.02, F_CL: 0.15, F_SCL: 0.05}
    - {sigma0_Nm_rad: 1.0e4, sigma1_Nms_rad: 30.0, Fv_Nms_rad: 0.0, Fc_Nm: 3.0,
       Fs_Nm: 3.3, qs_rad_s: 0.02, F_CL: 0.15, F_SCL: 0.05}
    - {sigma0_Nm_rad: 1.0e4, sigma1_Nms_rad: 30.0, Fv_Nms_rad: 0.0, Fc_Nm: 3.0,
       Fs_Nm: 3.3, qs_rad_s: 0.02, F_CL: 0.15, F_SCL: 0.05}
    - {sigma0_Nm_rad: 1.0e4, sigma1_Nms_rad: 30.0, Fv_Nms_rad: 0.0, Fc_Nm: 0.56,
       Fs_Nm: 0.616, qs_rad_s: 0.02, F_CL: 0.15, F_SCL: 0.05}
    - {sigma0_Nm_rad: 1.0e4, sigma1_Nms_rad: 30.0, Fv_Nms_rad: 0.0, Fc_Nm: 0.56,
       Fs_Nm: 0.616, qs_rad_s: 0.02, F_CL: 0.15, F_SCL: 0.05}
    - {sigma0_Nm_rad: 1.0e4, sigma1_Nms_rad: 30.0, Fv_Nms_rad: 0.0, Fc_Nm: 0.56,
       Fs_Nm: 0.616, qs_rad_s: 0.02, F_CL: 0.15, F_SCL: 0.05}

controller:
  law: computed_torque
  sample_time_s: 0.001        # 1 kHz as the Panda (the UR5 servo itself runs at 125-500 Hz)
  gains:
    # Error poles at a double -50 rad/s, as in `paper-2dof`.
    pd: {kp_1_s2: [2500.0, 2500.0, 2500.0, 2500.0, 2500.0, 2500.0],
         kd_1_s: [100.0, 100.0, 100.0, 100.0, 100.0, 100.0]}
  # The paper's robustness test: model 5 % low in inertia and friction.
  mismatch: {inertia: -0.05, mass: 0.0, friction: -0.05, load_friction: -0.05}

observers:
  dob:
    kd_rad_s: [25.0, 25.0, 25.0, 25.0, 25.0, 25.0]   # the paper's k_d
  band:
    enter_rad_s: [0.05, 0.05, 0.05, 0.05, 0.05, 0.05]
    exit_rad_s: [0.10, 0.10, 0.10, 0.10, 0.10, 0.10]
    exit_dwell_s: 0.02

detector:
  # 1.6 x the nominal joint loads below: the campaign's 10 % load range plus
  # five standard deviations of the PI estimate's noise at 1.5 x the nominal
  # encoder noise (measured: 0.6-1.2 Nm on the large joints; at 1.5 x nominal
  # loads the PI observer raised false alarms in 11 % of healthy campaign runs
  # at twice the encoder noise).
  threshold: {kind: constant, tau_Lmax_Nm: [24.0, 48.0, 24.0, 4.8, 4.8, 1.6]}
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
  max_acceleration_rad_s2: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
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
  seed: 2009
  trajectory:
    # As for the Panda: 0.3 rad/s swings from the usual home pose, joint k's
    # reversals outside its fault window (1 + 2 (k - 1) s, 1 s long).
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
      - q0_rad: -1.5708
        phases: &reverse_at_1_5
          - {duration_s: 0.5, to_rad_s: 0.3}
          - {duration_s: 1.0, to_rad_s: 0.3}
          - {duration_s: 1.0, to_rad_s: -0.3}
          - {duration_s: 4.0, to_rad_s: -0.3}
          - {duration_s: 1.0, to_rad_s: 0.3}
          - {duration_s: 4.0, to_rad_s: 0.3}
          - {duration_s: 1.0, to_rad_s: -0.3}
          - {duration_s: 2.5, to_rad_s: -0.3}
      - q0_rad: 1.5708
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
      - {q0_rad: -1.5708, phases: *reverse_at_2}
      - {q0_rad: 0.0, phases: *reverse_at_3}
  loads:
    # Joint loads of a UR5 holding a few kilograms: largest at the shoulder
    # and elbow, small at the wrist; noise 5 % of nominal.
    nominal_Nm: [15.0, 30.0, 15.0, 3.0, 3.0, 1.0]
    noise_std_Nm: [0.75, 1.5, 0.75, 0.15, 0.15, 0.05]
  measurement_noise:
    # As `paper-2dof`: a 20-bit encoder and its velocity by differencing.
    position_std_rad: 2.0e-6
    velocity_std_rad_s: 2.0e-3
  scenarios:
    - name: overload-each-joint
      description: +100 % on joint k from 1 + 2 (k - 1) s for 1 s, joints 1 to 6 in turn
      faults:
        - {kind: step, joint: 1, start_s: 1.0, end_s: 2.0, magnitude: 1.0}
        - {kind: step, joint: 2, start_s: 3.0, end_s: 4.0, magnitude: 1.0}
        - {kind: step, joint: 3, start_s: 5.0, end_s: 6.0, magnitude: 1.0}
        - {kind: step, joint: 4, start_s: 7.0, end_s: 8.0, magnitude: 1.0}
        - {kind: step, joint: 5, start_s: 9.0, end_s: 10.0, magnitude: 1.0}
        - {kind: step, joint: 6, start_s: 11.0, end_s: 12.0, magnitude: 1.0}
    - name: healthy
      description: the same run without faults -- no alarm may rise
      faults: []
    - name: collision
      description: a 40 N push on the tool flange (x and y of the base frame) for 0.3 s at 6.5 s
      faults:
        - {kind: collision, start_s: 6.5, end_s: 6.8, force_N: [28.3, 28.3, 0.0]}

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
