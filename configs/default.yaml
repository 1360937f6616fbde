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
# Stage 2: 120 steps (60 in fast): from stage 1's surface, with the sharper rasterizer, more steps
# keep helping (docs/stage2_experiments.md). Its grid is 24³ cubes (the dataclass default): 32³
# was slower and no more accurate (docs/bench_tetgrid.md). Its time range, t 0.4 annealed to 0.2
# (the dataclass default since the thirty-second session), keeps stage 2 closer to stage 1's shape.
stage2:
  steps: 120
  checkpoint_every: 40
stage3:
  max_error: 0.01
