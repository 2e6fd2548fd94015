# Loadwatch design spec: the paper's arm moving in a vertical plane, with the
# link masses 5 % low in the controller and observer as well -- a harder and
# more realistic case than the paper's.  Everything not set here comes from
# paper-2dof.
schema_version: 1
extends: paper-2dof
name: paper-2dof-vertical-mass
description: >
  The paper-2dof experiment with gravity in the plane of motion and 5 % mass
  error on top of the paper's inertia and friction errors.  The uncompensated
  gravity (5 % of up to 98 Nm at joint 1) reads as a load bias of about
  0.05 g_i(q) / F_L,i whose sign flips with the direction of motion; the
  detector uses the state-dependent threshold derived from the mismatch bounds.

robot:
  gravity: {plane: vertical, g_m_s2: 9.81}

controller:
  mismatch: {inertia: -0.05, mass: -0.05, friction: -0.05, load_friction: -0.05}

detector:
  # tau_Lmax,i(q, q', q''_d) = base_i / (1 - 0.05) + (filtered model-error bias
  # bound); base = nominal load + 25 % (noise and unmodelled transients).
  threshold:
    kind: envelope
    base_Nm: [75.0, 25.0]
    bounds: {inertia: 0.05, mass: 0.05, friction: 0.05, load_friction: 0.05}

simulation:
  trajectory:
    # The paper-2dof velocity phases from a different start pose (q = 0 points
    # along +x, link 1 hangs at q1 = -pi/2).  Started here, both links are
    # within ~25 deg of vertical at the fault onsets (2, 6, 10 s), where a
    # 5 % gravity error is smallest; in between the arm sweeps through the
    # horizontal, where the envelope threshold rises to cover the bias.
    joints:
      - q0_rad: -2.19
        phases:
          - {duration_s: 0.5, to_rad_s: 0.0}
          - {duration_s: 1.0, to_rad_s: 1.0}
          - {duration_s: 3.0, to_rad_s: 1.0}
          - {duration_s: 2.0, to_rad_s: -1.0}
          - {duration_s: 2.5, to_rad_s: -1.0}
          - {duration_s: 0.8, to_rad_s: -0.6}
          - {duration_s: 2.7, to_rad_s: -0.6}
          - {duration_s: 1.0, to_rad_s: 0.0}
          - {duration_s: 1.5, to_rad_s: 0.0}
      - q0_rad: 0.9
        phases:
          - {duration_s: 1.0, to_rad_s: -0.8}
          - {duration_s: 2.5, to_rad_s: -0.8}
          - {duration_s: 1.5, to_rad_s: 1.0}
          - {duration_s: 3.5, to_rad_s: 1.0}
          - {duration_s: 1.0, to_rad_s: 0.5}
          - {duration_s: 3.0, to_rad_s: 0.5}
          - {duration_s: 1.5, to_rad_s: -0.5}
          - {duration_s: 1.0, to_rad_s: -0.5}
  loads:
    # In a vertical plane the joints carry the arm's weight (gravity torques up
    # to 98 Nm at joint 1 and 25 Nm at joint 2), so the nominal joint loads
    # that load the gear friction are larger than in the horizontal case.
    nominal_Nm: [60.0, 20.0]
    noise_std_Nm: [3.0, 1.0]
