# Fast preset: about a minute for all three stages on a laptop CPU (make demo uses it).
stage1:
  steps: 150
  checkpoint_every: 50
stage2:
  steps: 60
  tet_res: 24
  checkpoint_every: 30
