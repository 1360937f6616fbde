# Fast preset: about 30 s for all three stages on a 2-core CPU (make demo uses it).
# Stage 1: 150 steps of 4 cameras from the dense blob (5), which converges in few steps but keeps a
# torus's hole closed; a learning rate of 0.15 (3x default's) lets so few steps get there
# (docs/stage1_experiments.md).
stage1:
  steps: 150
  lr: 0.15
  blob_density: 5.0
  dark_background_fraction: 0.0
  checkpoint_every: 50
  # A constant guidance scale of 20: default anneals 10 -> 2 (since the thirty-sixth session), which
  # was not measured for fast's 150 steps and which its stability baseline does not use.
  guidance_scale: 20.0
  guidance_scale_final: null
  # The alpha-entropy weight of 0.3: default's 0.1 (since the thirty-ninth session) was measured
  # with default's annealed guidance only, and fast's stability baseline uses 0.3.
  lambda_entropy: 0.3
# Stage 2: 60 steps of 4 cameras on a 24³ grid (default: 200 of 8), at half default's learning rate
# with 10 smoothing iterations: at default's 0.08 with 20 the 9 bench prompts came out at 0.0276
# against 0.0299, but stage 2 left small handles (the white cylinder genus 2) that stage 3 cannot
# simplify away (6,688 faces; 1,530 on average against 533) (docs/stage2_experiments.md). Its time
# range keeps the old upper end, t 0.6 annealed to 0.3: default's 0.4 → 0.2 made fast's 9 bench
# prompts worse (0.0198 against 0.0188): its coarser stage 1 needs the larger changes.
stage2:
  steps: 60
  views_per_step: 4
  tet_res: 24
  lr: 0.04
  grad_smoothing: 10
  t_max: 0.6
  t_max_final: 0.3
  # Guidance 7.5: default's 3 (since the thirty-seventh session) was measured on default's stage-1
  # folders only, and fast's stability baseline uses 7.5.
  guidance_scale: 7.5
# Stage 3: a 2% bound, in line with fast's coarser stage 1 (a few hundred faces per object).
stage3:
  max_error: 0.02
