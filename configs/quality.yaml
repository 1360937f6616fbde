# Quality preset: 16 cameras per stage-1 step and a finer tet grid; a few minutes on a CPU.
stage1:
  views_per_step: 16
stage2:
  steps: 120
  views_per_step: 8
  tet_res: 40
  checkpoint_every: 40
stage3:
  max_error: 0.003
