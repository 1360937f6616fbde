# Quality preset: more steps and finer grids; a long CPU run (a GPU helps).
stage1:
  steps: 1500
  grid_res: 65
  checkpoint_every: 250
stage2:
  steps: 800
  tet_res: 48
  checkpoint_every: 200
stage3:
  max_error: 0.003
