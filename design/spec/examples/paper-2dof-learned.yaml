# Loadwatch design spec: the paper's experiment with thresholds learned per
# cell from healthy runs, scored on a campaign of 1000 healthy and 1000 faulty
# runs from another seed.  Everything not set here comes from paper-2dof.
schema_version: 1
extends: paper-2dof
name: paper-2dof-learned
description: >
  The paper-2dof experiment with eq 10's threshold learned from data: 1000
  healthy training runs, drawn as the campaign draws its healthy runs from a
  seed of their own, set one scale per joint, cell of the schedule and sign
  of the joint's velocity on the spec's constant thresholds, for a
  false-alarm target of 0.05 % per run and joint.  The campaign's 2000 runs
  (half of them healthy) score them beside one constant scale per joint set
  by the same fit, and beside the spec's constants at the campaign's
  designed scales.

campaign:
  # 2000 runs, half healthy: 1000 healthy runs to count false alarms at a
  # 0.05 % target, and about 250 step overloads over +10 to +200 %.
  runs: 2000
  seed: 20261224
  healthy_fraction: 0.5
  false_alarm_target: 0.0005
  learned_thresholds:
    training_runs: 1000
    seed: 20261225   # not the campaign's: the runs that score the thresholds never trained them
    confidence: 0.9
