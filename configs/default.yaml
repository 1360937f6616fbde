# The default run. Every key is optional: a missing key keeps the dataclass default in
# meshfusion/config.py, where each option is documented. Presets (fast.yaml, quality.yaml)
# are short overrides applied on top of this file.
# Stage 1: 1000 SDS steps of 4 cameras from a light blob (2), which lets a torus's hole open; the
# first 30% of the steps have dark backgrounds, so that white objects stand out while their
# shape forms (docs/stage1_experiments.md). With the second toy prior 1000 steps beat 600 and 1500.
# Its guidance scale anneals from 10 to 2 over the run (the dataclass default since the
# thirty-sixth session, 20 -> 7.5 before: guidance biases the shape, bench/bench_sds_bias.py; fast
# keeps a constant 20).
seed: 0
device: cpu
prior: toy
stage1:
  steps: 1000
  views_per_step: 4
  blob_density: 2.0
  dark_background_fraction: 0.3
  checkpoint_every: 100
# Stage 2: 200 steps of 8 cameras on a 32³ grid (since the fortieth session; it was quality's stage
# 2): over the 42 plain prompts the mean Chamfer-L1 after stage 3 fell from 0.0142 (120 steps of 4 on
# 24³) to 0.0111, and the stage-2 target is met on 19 instead of 10; about 55 s on one core
# (docs/stage2_experiments.md). Its time range, t 0.4 annealed to 0.2 (the dataclass default since
# the thirty-second session), keeps stage 2 closer to stage 1's shape.
stage2:
  steps: 200
  views_per_step: 8
  tet_res: 32
  checkpoint_every: 40
stage3:
  max_error: 0.01
