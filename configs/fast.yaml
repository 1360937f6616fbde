# Fast preset: about 40 s for all three stages on a laptop CPU (make demo uses it).
stage1:
  views_per_step: 4
stage2:
  tet_res: 24
