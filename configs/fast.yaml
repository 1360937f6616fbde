# Fast preset: about 40 s for all three stages on a laptop CPU (make demo uses it):
# 150 stage-1 steps instead of 600, from the dense blob (in 150 steps the light one leaves a rough
# cube and sphere), and a coarser tet grid in stage 2.
stage1:
  steps: 150
  blob_density: 5.0
  checkpoint_every: 50
stage2:
  tet_res: 24
