# Loadwatch design spec: the paper's 2-DOF experiment (ICINCO 2011, section 4).
#
# Values the paper gives are marked "paper".  Everything else the paper leaves
# open (friction values, loads, gains, noise, fault durations, the plane of
# motion); each such value carries its reason here, and this file is the one
# place they live.  `paper-2dof-vertical-mass` extends this file.
schema_version: 1
name: paper-2dof
description: >
  Two-link planar arm in a horizontal plane, LuGre joint friction whose
  Coulomb and static levels grow with the joint load, computed-torque control
  (PD and PID), disturbance observer with k_d = 25, +100 % overloads on joint 1
  at 2 s, joint 2 at 6 s and both at 10 s; controller and observer model 5 %
  low in inertia and friction.

robot:
  links:                      # paper: l = 1 m, lc = 0.5 m, m = 5 kg, Izz = 1 kg m^2
    - {length_m: 1.0, com_m: 0.5, mass_kg: 5.0, inertia_kg_m2: 1.0}
    - {length_m: 1.0, com_m: 0.5, mass_kg: 5.0, inertia_kg_m2: 1.0}
  # Not in the paper.  Horizontal: gravity does no work, so the load signal is
  # not buried under gravity-model error; the vertical case is its own example.
  gravity: {plane: horizontal, g_m_s2: 9.81}   # paper: g = 9.81 m/s^2

friction:
  # Not in the paper; chosen for geared joints driving 5 kg, 1 m links:
  # - Fc 3 / 2 Nm, Fs 4 / 2.7 Nm: breakaway about 1.35 x Coulomb, a common ratio
  #   for lubricated gear trains.
  # - Fv 1.5 / 1.0 Nm s/rad: viscous loss of 1-1.5 Nm at the 1 rad/s top speed.
  # - qs 0.02 rad/s: Stribeck velocity of a geared joint at the output side.
  # - sigma0 1e5 Nm/rad: presliding displacement Fs/sigma0 of about 40 urad;
  #   the bristle rate sigma0|v|/g is 2e4-5e4 1/s, which is what makes the
  #   plant stiff.
  # - sigma1 300 Nm s/rad: about sqrt(sigma0 * 1 kg m^2), bristle damping near
  #   critical for the link inertia.
  # - F_CL 0.15: a gear train of about 85 % efficiency loses 15 % of the torque
  #   it transmits, i.e. its Coulomb level grows by 0.15 Nm per Nm of load
  #   (Bittencourt et al. 2010: linear growth with load).
  # - F_SCL 0.05: the static excess grows a third as fast.
  joints:
    - {sigma0_Nm_rad: 1.0e5, sigma1_Nms_rad: 300.0, Fv_Nms_rad: 1.5, Fc_Nm: 3.0,
       Fs_Nm: 4.0, qs_rad_s: 0.02, F_CL: 0.15, F_SCL: 0.05}
    - {sigma0_Nm_rad: 1.0e5, sigma1_Nms_rad: 300.0, Fv_Nms_rad: 1.0, Fc_Nm: 2.0,
       Fs_Nm: 2.7, qs_rad_s: 0.02, F_CL: 0.15, F_SCL: 0.05}

controller:
  law: computed_torque        # paper, eq 2
  sample_time_s: 0.001        # 1 kHz, a usual joint-servo rate (not in the paper)
  gains:
    # "High-gain PD" (paper): error poles at a double -50 rad/s (8 Hz, well
    # below the 500 Hz Nyquist rate).  The load-dependent friction is not
    # compensated (eq 2 compensates tau_FSS only): 3-6 Nm on joint 1 through
    # H^-1 leaves PD errors of ~1e-3 rad -- the order the paper reports.
    pd:  {kp_1_s2: [2500.0, 2500.0], kd_1_s: [100.0, 100.0]}
    # PID (paper): triple pole at -30 rad/s, s^3 + 90 s^2 + 2700 s + 27000;
    # the integral removes the load-friction error (paper: order 1e-4 rad).
    pid: {kp_1_s2: [2700.0, 2700.0], kd_1_s: [90.0, 90.0], ki_1_s3: [27000.0, 27000.0]}
  # paper: inertia and friction parameters 5 % below their true values in the
  # controller and the observer.  The load coefficients F_CL, F_SCL are taken
  # 5 % low as well (they are identified like the rest).
  mismatch: {inertia: -0.05, mass: 0.0, friction: -0.05, load_friction: -0.05}

observers:
  dob:
    kd_rad_s: [25.0, 25.0]    # paper: k_d = 25 (a 4 Hz cutoff, not the 10 Hz the paper states)
  band:
    # F_L vanishes at standstill.  Below 0.05 rad/s (2.5 x qs) the bristles
    # are far from steady state and friction is not the static law of eq 8;
    # the estimate is held there.  Leave only above 0.1 rad/s for 20 ms.
    enter_rad_s: [0.05, 0.05]
    exit_rad_s: [0.10, 0.10]
    exit_dwell_s: 0.02

detector:
  # Halfway between the nominal load and a +100 % overload: 1.5 x nominal.
  threshold: {kind: constant, tau_Lmax_Nm: [30.0, 15.0]}
  release_ratio: 0.9          # clear 10 % below the threshold
  persistence_s: 0.003        # 3 samples over the threshold before an alarm
  collision_window_s: 0.02    # alarms within 20 ms form one incident

scheduling:
  # Gain scheduling of the PI observer (section 3.1: partition by H and F_L).
  # H depends on q2 only (through cos q2): eight 45 deg cells.  F_L is nearly
  # constant above the band (qs = 0.02 rad/s) but the model error grows with
  # speed, so two speed ranges per joint and sign.  Cells start at the band's
  # enter speed; 1.5 rad/s leaves room above the 1 rad/s reference.
  configuration:
    - {joint: 2, breakpoints_rad: [-3.14159265359, -2.35619449019, -1.57079632679,
                                   -0.785398163397, 0.0, 0.785398163397,
                                   1.57079632679, 2.35619449019, 3.14159265359]}
  speed:
    - {joint: 1, breakpoints_rad_s: [0.05, 0.5, 1.5]}
    - {joint: 2, breakpoints_rad_s: [0.05, 0.5, 1.5]}
  max_acceleration_rad_s2: [2.0, 2.0]   # the references peak at 1.9 rad/s^2
  hysteresis: 0.02                      # 2 % of a cell's width at its borders

lmi:
  # Mean-square (Ito) design: minimise the load-estimate error variance from
  # white measurement noise and the cell's model-error intensity, with every
  # error pole faster than 40 rad/s (the DOB's is 25 rad/s: earlier
  # detection) and inside the disk |s + 100| < 100 (finite gains, benign at
  # 1 kHz: |s| T <= 0.2).  Measured on this spec: the H-infinity design with
  # the same pole region is 3-4 x noisier for the same speed, since it
  # guards the worst case rather than the variance.
  formulation: mean_square
  decay_rate_rad_s: 40.0
  pole_disk_radius_rad_s: 100.0
  lyapunov: per_cell
  margin: 1.0e-6
  # The observer tolerates 5 % error in every parameter group, mass included.
  model_error_bounds: {inertia: 0.05, mass: 0.05, friction: 0.05, load_friction: 0.05}
  # The model error is mostly a slowly varying bias, which no observer can
  # tell from a load (its steady-state effect is F_L^-1 nu whatever the
  # gains); counted at full weight as white noise it would only buy
  # bandwidth and noise.  A small weight keeps its velocity dependence in the
  # design (the paper's state-dependent noise) without that.
  process_noise_weight: 0.02
  solver: CLARABEL
  workers: 0

simulation:
  duration_s: 15.0            # paper
  plant_step_s: 1.0e-4        # 10 plant steps per controller sample
  seed: 2011
  trajectory:
    # paper: acceleration, deceleration and constant-velocity phases of both
    # signs, |q'_d| <= 1 rad/s, 15 s.  Each joint moves at the fault onsets
    # (2, 6, 10 s) and reverses while healthy.
    joints:
      - q0_rad: 0.0
        phases:
          - {duration_s: 0.5, to_rad_s: 0.0}     # at rest
          - {duration_s: 1.0, to_rad_s: 1.0}     # accelerate
          - {duration_s: 3.0, to_rad_s: 1.0}     # constant +1 rad/s (fault 2-4 s)
          - {duration_s: 2.0, to_rad_s: -1.0}    # decelerate, reverse at 5.5 s
          - {duration_s: 2.5, to_rad_s: -1.0}    # constant -1 rad/s
          - {duration_s: 0.8, to_rad_s: -0.6}    # decelerate
          - {duration_s: 2.7, to_rad_s: -0.6}    # constant (fault 10-12 s)
          - {duration_s: 1.0, to_rad_s: 0.0}     # stop
          - {duration_s: 1.5, to_rad_s: 0.0}     # at rest
      - q0_rad: 0.5
        phases:
          - {duration_s: 1.0, to_rad_s: -0.8}    # accelerate negative
          - {duration_s: 2.5, to_rad_s: -0.8}    # constant
          - {duration_s: 1.5, to_rad_s: 1.0}     # reverse at ~4.2 s
          - {duration_s: 3.5, to_rad_s: 1.0}     # constant (fault 6-8 s)
          - {duration_s: 1.0, to_rad_s: 0.5}     # decelerate
          - {duration_s: 3.0, to_rad_s: 0.5}     # constant (fault 10-12 s)
          - {duration_s: 1.5, to_rad_s: -0.5}    # reverse
          - {duration_s: 1.0, to_rad_s: -0.5}    # constant
  loads:
    # paper: constant loads plus white noise; values not given.  20 / 10 Nm is
    # a payload-scale joint load for this arm; noise 5 % of nominal, drawn
    # each controller sample.
    nominal_Nm: [20.0, 10.0]
    noise_std_Nm: [1.0, 0.5]
  measurement_noise:
    # A 20-bit encoder (6 urad steps) gives ~2 urad rms quantisation noise;
    # its velocity by differencing at 1 kHz ~2e-3 rad/s rms.
    position_std_rad: 2.0e-6
    velocity_std_rad_s: 2.0e-3
  scenarios:
    - name: paper-overloads
      description: paper, section 4 -- +100 % on joint 1 at 2 s, joint 2 at 6 s, both at 10 s
      faults:          # durations not in the paper: 2 s each
        - {kind: step, joint: 1, start_s: 2.0, end_s: 4.0, magnitude: 1.0}
        - {kind: step, joint: 2, start_s: 6.0, end_s: 8.0, magnitude: 1.0}
        - {kind: step, joint: 1, start_s: 10.0, end_s: 12.0, magnitude: 1.0}
        - {kind: step, joint: 2, start_s: 10.0, end_s: 12.0, magnitude: 1.0}
    - name: healthy
      description: the same run without faults -- no alarm may rise
      faults: []
    - name: standstill-onset
      description: joint 1 jams at 0.2 s while it stands still (it starts at 0.5 s)
      faults:
        - {kind: step, joint: 1, start_s: 0.2, end_s: 3.0, magnitude: 1.0}
    - name: incipient-ramp
      description: joint 2 load creeps up to +150 % over 3 s (loss of lubrication)
      faults:
        - {kind: ramp, joint: 2, start_s: 5.5, end_s: 8.5, rise_s: 3.0, magnitude: 1.5}
    - name: collision
      # At 45 deg the push loads both joints in both examples; a force along
      # link 2 would load joint 1 alone and look exactly like its overload.
      # 60 N: in the vertical example a 30 N push stays under joint 1's
      # threshold (it is raised to cover the gravity-model error) and the
      # incident reads as a joint-2 overload.
      description: a 60 N push at 45 deg on the end effector for 0.3 s at 7 s
      faults:
        - {kind: collision, start_s: 7.0, end_s: 7.3, force_N: [42.4, 42.4]}

campaign:
  # Monte Carlo validation: 200 runs of the 15 s trajectory; each draws a true
  # plant within 5 % of the design model per parameter group, loads and noise
  # levels, and in 70 % of the runs one fault.  Onsets from 0.2 s to 12 s fall
  # at standstill, in acceleration and at constant speed.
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
    magnitude: {lo: 0.1, hi: 2.0}       # 10 % to 200 % overload
    onset_s: {lo: 0.2, hi: 12.0}
    duration_s: {lo: 1.0, hi: 3.0}
    ramp_rise_s: {lo: 0.5, hi: 2.0}
    collision_force_N: {lo: 20.0, hi: 80.0}
  false_alarm_target: 0.01              # per healthy run and joint
  threshold_scales: {min: 0.5, max: 3.0, count: 51}

checks:
  max_detection_delay_s: 0.1  # detected within 100 ms of the first observable sample after onset
  delay_measured_from: observable  # a jam at standstill (standstill-onset) is seen once the joint moves
  max_false_alarms: 0
  require_isolation: true
  recovery_s: 0.5             # alarms up to 0.5 s after a fault ends still belong to it
