# The default run. Every key is optional: a missing key keeps the dataclass default in
# meshfusion/config.py, where each option is documented. Presets (fast.yaml, quality.yaml)
# are short overrides applied on top of this file.
# Stage 1 averages the SDS gradient over 8 cameras per step: with the shipped prior, more views per
# step beat more steps (600 steps of 4 views drifted further from the true shape than 150 did).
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
