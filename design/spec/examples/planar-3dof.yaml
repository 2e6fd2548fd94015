# Loadwatch design spec: a three-link planar arm (9 observer states).
#
# The paper's method on one more link: H(q) now depends on cos q2, cos q3 and
# cos(q2 + q3), the scheduling space is (q2, q3, q'1, q'2, q'3), and the
# observer estimates three loads.  Links 1 and 2 and their friction are the
# paper-2dof arm's; link 3 is a lighter wrist-like link.  Values not from the
# paper carry their reason here, as in paper-2dof.
schema_version: 1
name: planar-3dof
description: >
  Three-link planar arm in a horizontal plane, LuGre joint friction whose
  Coulomb and static levels grow with the joint load, computed-torque control
  (PD and PID), disturbance observer with k_d = 25, +100 % overloads on joint 1
  at 2 s, joint 2 at 6 s and joints 1 and 3 together at 10 s; controller and
  observer model 5 % low in inertia and friction.

robot:
  links:
    # Links 1-2: the paper's (l = 1 m, lc = 0.5 m, m = 5 kg, Izz = 1 kg m^2).
    # Link 3: 0.5 m, 2 kg, Izz = 0.2 kg m^2 (a slender link with a small tool).
    - {length_m: 1.0, com_m: 0.5, mass_kg: 5.0, inertia_kg_m2: 1.0}
    - {length_m: 1.0, com_m: 0.5, mass_kg: 5.0, inertia_kg_m2: 1.0}
    - {length_m: 0.5, com_m: 0.25, mass_kg: 2.0, inertia_kg_m2: 0.2}
  gravity: {plane: horizontal, g_m_s2: 9.81}

friction:
  # Joints 1-2 as in paper-2dof.  Joint 3: a smaller gear train, half the
  # Coulomb, static and viscous levels of joint 2; sigma1 = 200 Nm s/rad is
  # about sqrt(sigma0 * 0.33 kg m^2), near-critical bristle damping for the
  # link's inertia about its joint.  Same load coefficients (85 % efficient
  # gearing).
  joints:
    - {sigma0_Nm_rad: 1.0e5, sigma1_Nms_rad: 300.0, Fv_Nms_rad: 1.5, Fc_Nm: 3.0,
       Fs_Nm: 4.0, qs_rad_s: 0.02, F_CL: 0.15, F_SCL: 0.05}
    - {sigma0_Nm_rad: 1.0e5, sigma1_Nms_rad: 300.0, Fv_Nms_rad: 1.0, Fc_Nm: 2.0,
       Fs_Nm: 2.7, qs_rad_s: 0.02, F_CL: 0.15, F_SCL: 0.05}
    - {sigma0_Nm_rad: 1.0e5, sigma1_Nms_rad: 200.0, Fv_Nms_rad: 0.5, Fc_Nm: 1.0,
       Fs_Nm: 1.35, qs_rad_s: 0.02, F_CL: 0.15, F_SCL: 0.05}

controller:
  law: computed_torque
  sample_time_s: 0.001
  gains:
    # As in paper-2dof: PD double pole at -50 rad/s, PID triple pole at -30 rad/s.
    pd:  {kp_1_s2: [2500.0, 2500.0, 2500.0], kd_1_s: [100.0, 100.0, 100.0]}
    pid: {kp_1_s2: [2700.0, 2700.0, 2700.0], kd_1_s: [90.0, 90.0, 90.0],
          ki_1_s3: [27000.0, 27000.0, 27000.0]}
  mismatch: {inertia: -0.05, mass: 0.0, friction: -0.05, load_friction: -0.05}

observers:
  dob:
    kd_rad_s: [25.0, 25.0, 25.0]
  band:
    enter_rad_s: [0.05, 0.05, 0.05]
    exit_rad_s: [0.10, 0.10, 0.10]
    exit_dwell_s: 0.02

detector:
  # 1.5 x nominal, as in paper-2dof.  At 13.25 s joint 2 reverses while
  # joints 1 and 3 come to rest: for a while every joint is in the band.
  # The PI observer then runs the gain of the empty pattern, which estimates
  # the band joints' disturbances (their presliding friction) alone, so they
  # are current when joint 2 leaves the band.  Measured on the validation
  # runs: joint 2's estimate peaks at 0.79-0.80 of its threshold there
  # (DOB 0.81-0.83).  When those disturbances were held instead, it peaked at
  # 1.00-1.07 and raised false alarms in two of the eight runs.  The
  # remaining failed check is the incipient ramp's: every observer alarms
  # when joint 3's true load is at 0.89-0.90 of its threshold, which the
  # scoring counts as a false alarm.
  threshold: {kind: constant, tau_Lmax_Nm: [30.0, 15.0, 7.5]}
  release_ratio: 0.9
  persistence_s: 0.003
  collision_window_s: 0.02

scheduling:
  # H depends on q2 and q3 (through cos q2, cos q3, cos(q2 + q3)): four 90 deg
  # intervals each, 16 configuration cells.  Two speed ranges per joint and
  # sign, as in paper-2dof.
  configuration:
    - {joint: 2, breakpoints_rad: [-3.14159265359, -1.57079632679, 0.0, 1.57079632679, 3.14159265359]}
    - {joint: 3, breakpoints_rad: [-3.14159265359, -1.57079632679, 0.0, 1.57079632679, 3.14159265359]}
  speed:
    - {joint: 1, breakpoints_rad_s: [0.05, 0.5, 1.5]}
    - {joint: 2, breakpoints_rad_s: [0.05, 0.5, 1.5]}
    - {joint: 3, breakpoints_rad_s: [0.05, 0.5, 1.5]}
  max_acceleration_rad_s2: [2.0, 2.0, 2.0]
  hysteresis: 0.02

lmi:
  # The paper-2dof design (mean-square, decay 40 rad/s, disk |s + 100| < 100).
  formulation: mean_square
  decay_rate_rad_s: 40.0
  pole_disk_radius_rad_s: 100.0
  lyapunov: per_cell
  margin: 1.0e-6
  model_error_bounds: {inertia: 0.05, mass: 0.05, friction: 0.05, load_friction: 0.05}
  # A quarter of paper-2dof's 0.02.  The light third link makes the model
  # error's acceleration ||H^-1 diag(nu)|| about 3.5 x larger than on two
  # links; at 0.02 the design buys bandwidth against it and the PI estimate
  # came out noisier than the DOB's (1.9 vs 1.2 Nm on joint 1, measured);
  # at 0.005 it is 0.73 vs 1.17 Nm, detection 18 vs 23 ms.
  process_noise_weight: 0.005
  solver: CLARABEL
  workers: 0

simulation:
  duration_s: 15.0
  plant_step_s: 1.0e-4
  seed: 2011
  trajectory:
    # Joints 1 and 2 follow the paper-2dof profiles; joint 3 moves at every
    # fault onset (2, 6, 10 s) and reverses while healthy.
    joints:
      - q0_rad: 0.0
        phases:
          - {duration_s: 0.5, to_rad_s: 0.0}
          - {duration_s: 1.0, to_rad_s: 1.0}
          - {duration_s: 3.0, to_rad_s: 1.0}     # fault 2-4 s
          - {duration_s: 2.0, to_rad_s: -1.0}
          - {duration_s: 2.5, to_rad_s: -1.0}
          - {duration_s: 0.8, to_rad_s: -0.6}
          - {duration_s: 2.7, to_rad_s: -0.6}    # fault 10-12 s
          - {duration_s: 1.0, to_rad_s: 0.0}
          - {duration_s: 1.5, to_rad_s: 0.0}
      - q0_rad: 0.5
        phases:
          - {duration_s: 1.0, to_rad_s: -0.8}
          - {duration_s: 2.5, to_rad_s: -0.8}
          - {duration_s: 1.5, to_rad_s: 1.0}
          - {duration_s: 3.5, to_rad_s: 1.0}     # fault 6-8 s
          - {duration_s: 1.0, to_rad_s: 0.5}
          - {duration_s: 3.0, to_rad_s: 0.5}
          - {duration_s: 1.5, to_rad_s: -0.5}
          - {duration_s: 1.0, to_rad_s: -0.5}
      - q0_rad: -0.8
        phases:
          - {duration_s: 1.0, to_rad_s: 1.0}
          - {duration_s: 2.0, to_rad_s: 1.0}
          - {duration_s: 2.0, to_rad_s: -1.0}    # reverses at 4 s
          - {duration_s: 3.0, to_rad_s: -1.0}
          - {duration_s: 1.5, to_rad_s: 0.8}     # reverses at ~8.8 s
          - {duration_s: 3.0, to_rad_s: 0.8}     # fault 10-12 s
          - {duration_s: 1.0, to_rad_s: 0.0}
          - {duration_s: 1.5, to_rad_s: 0.0}
  loads:
    # 20 / 10 / 5 Nm: payload-scale loads, each joint carrying about half the
    # one before; noise 5 % of nominal per controller sample.
    nominal_Nm: [20.0, 10.0, 5.0]
    noise_std_Nm: [1.0, 0.5, 0.25]
  measurement_noise:
    position_std_rad: 2.0e-6
    velocity_std_rad_s: 2.0e-3
  scenarios:
    - name: overloads
      description: +100 % on joint 1 at 2 s, joint 2 at 6 s, joints 1 and 3 together at 10 s
      faults:
        - {kind: step, joint: 1, start_s: 2.0, end_s: 4.0, magnitude: 1.0}
        - {kind: step, joint: 2, start_s: 6.0, end_s: 8.0, magnitude: 1.0}
        - {kind: step, joint: 1, start_s: 10.0, end_s: 12.0, magnitude: 1.0}
        - {kind: step, joint: 3, start_s: 10.0, end_s: 12.0, magnitude: 1.0}
    - name: healthy
      description: the same run without faults -- no alarm may rise
      faults: []
    - name: incipient-ramp
      description: joint 3 load creeps up to +150 % over 3 s (loss of lubrication)
      faults:
        - {kind: ramp, joint: 3, start_s: 9.5, end_s: 12.5, rise_s: 2.5, magnitude: 1.5}
    - name: collision
      description: a 60 N push at 45 deg on the end effector for 0.3 s at 7 s
      faults:
        - {kind: collision, start_s: 7.0, end_s: 7.3, force_N: [42.4, 42.4]}

campaign:
  runs: 200
  seed: 99
  controller: pd
  healthy_fraction: 0.3
  plant_error_bounds: {inertia: 0.05, mass: 0.05, friction: 0.05, load_friction: 0.05}
  load_scale: {lo: 0.8, hi: 1.2}
  load_noise_scale: {lo: 0.5, hi: 1.5}
  measurement_noise_scale: {lo: 0.5, hi: 2.0}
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
  max_detection_delay_s: 0.1
  max_false_alarms: 0
  require_isolation: true
  recovery_s: 0.5
