# Quality preset: more steps and finer grids; expect a long CPU run (a GPU helps).
stage1:
  steps: 3000
  resolution: 64
  grid_res: 48
  checkpoint_every: 250
stage2:
  steps: 1500
  tet_res: 64
  checkpoint_every: 250
stage3:
  max_error: 0.003
