# Quality preset: default's stage 1, then a longer stage 2 with 8 cameras per step on a finer tet
# grid and a tighter stage-3 bound; several minutes on a CPU. Grid: on the 9 bench prompts 24³ /
# 32³ / 40³ gave a mean Chamfer-L1 of 0.0200 / 0.0195 / 0.0212, stage 2 taking 37 / 50 / 93 s
# (docs/bench_tetgrid.md). Stage 1 used 8 cameras per step until the twelfth session; with the
# frame-fill cap that gained nothing over default's 4 (9 bench prompts: 0.0340 against 0.0302, the
# orange pyramid 0.058 with holes) at twice the time, so quality 1+2+3 fell off the Pareto front
# (docs/bench_presets.md, "Twelfth session").
stage2:
  steps: 200
  views_per_step: 8
  tet_res: 32
  checkpoint_every: 40
stage3:
  max_error: 0.003
