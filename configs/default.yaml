# The default run. Every key is optional: a missing key keeps the dataclass default in
# meshfusion/config.py, where each option is documented. Presets (fast.yaml, quality.yaml)
# are short overrides applied on top of this file.
seed: 0
device: cpu
prior: toy
stage1:
  steps: 600
  checkpoint_every: 100
stage2:
  steps: 300
  checkpoint_every: 100
stage3:
  max_error: 0.005
