# The default run. Every key is optional: a missing key keeps the dataclass default in
# meshfusion/config.py, where each option is documented. Presets (fast.yaml, quality.yaml)
# are short overrides applied on top of this file.
# Stage 1: 150 SDS steps averaging 8 cameras each, from the dense blob. 600 steps of 4 cameras did
# better on 6 prompts (docs/stage1_experiments.md) but worse on the white cylinder (0.071 against
# 0.056) and took about 1.5× as long (about 90 s against 58 s), so they are not the default.
seed: 0
device: cpu
prior: toy
stage1:
  steps: 150
  views_per_step: 8
  checkpoint_every: 50
stage2:
  steps: 60
  checkpoint_every: 30
stage3:
  max_error: 0.005
