# Quality preset: 1000 stage-1 steps and a finer, longer stage 2; a few minutes on a CPU.
stage1:
  steps: 1000
  checkpoint_every: 100
stage2:
  steps: 120
  views_per_step: 8
  tet_res: 40
  checkpoint_every: 40
stage3:
  max_error: 0.003
