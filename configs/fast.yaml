# Fast preset: a few minutes on a laptop CPU (make demo uses it).
stage1:
  steps: 300
  checkpoint_every: 50
stage2:
  steps: 150
  checkpoint_every: 50
