# Quality preset: more steps, more samples per ray and a finer tet grid; several minutes on a CPU.
stage1:
  steps: 1500
  n_samples: 64
  checkpoint_every: 250
stage2:
  steps: 600
  tet_res: 40
  checkpoint_every: 200
stage3:
  max_error: 0.003
