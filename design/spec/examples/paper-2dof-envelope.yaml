# Loadwatch design spec: the paper's experiment with the state-dependent
# threshold of eq 10 in place of the paper's constant one, and a campaign of
# 1000 runs: the comparison docs/method.md reports ("What the envelope buys").
# Everything not set here comes from paper-2dof.
schema_version: 1
extends: paper-2dof
name: paper-2dof-envelope
description: >
  The paper-2dof experiment with the model-error envelope threshold: base
  levels 1.25 times the nominal loads, raised where the controller's 5 %
  inertia, mass and friction errors bias the estimate (commanded
  accelerations, Coriolis torques), so that the threshold can sit lower in
  between.  Its 1000-run campaign draws the same plants, loads and faults as
  paper-2dof's would with this seed.

detector:
  threshold:
    # tau_Lmax,i(q, q', q''_d) = base_i / (1 - 0.05) + (filtered model-error
    # bias bound).  base = nominal load (20, 10 Nm) + 25 %: the noise and the
    # transients the bound leaves out; the campaign scales it for its
    # false-alarm target.  The bounds are the controller's errors (paper-2dof:
    # inertia, friction and load friction 5 % low; 0 % mass, bounded at 5 %).
    kind: envelope
    base_Nm: [25.0, 12.5]
    bounds: {inertia: 0.05, mass: 0.05, friction: 0.05, load_friction: 0.05}

campaign:
  # 1000 runs (about 300 healthy): enough healthy runs for a 1 % false-alarm
  # target to be read out of sample, and 40 to 100 steps per magnitude band.
  runs: 1000
  seed: 20261224
