# Quality preset: default's stages 1 and 2, then a tighter stage-3 bound (0.3% instead of 1% of the
# diagonal): finer meshes (about 1,000 faces against 250) for a few seconds more. Until the fortieth
# session quality also had the longer stage 2 that default now has (200 steps of 8 cameras on a 32³
# grid); 300 steps, 12 cameras per step or a 96-pixel raster were no better on the bench's core
# prompts (docs/stage2_experiments.md). Stage 1 used 8 cameras per step until the twelfth session;
# that gained nothing over default's 4 at twice the time (docs/bench_presets.md, "Twelfth session").
stage3:
  max_error: 0.003
