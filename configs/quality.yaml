# Quality preset: 8 cameras per stage-1 step and a finer tet grid; several minutes on a CPU.
stage1:
  views_per_step: 8
stage2:
  steps: 200
  views_per_step: 8
  tet_res: 40
  checkpoint_every: 40
stage3:
  max_error: 0.003
