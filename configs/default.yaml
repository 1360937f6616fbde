# The default run. Every key is optional: a missing key keeps the dataclass default in
# meshfusion/config.py, where each option is documented. Presets (fast.yaml, quality.yaml)
# are short overrides applied on top of this file.
# Stage 1: 600 SDS steps of 4 cameras from a light density blob (2). Measured on 6 prompts, seed 0:
# 600 steps beat 150 steps of 8 cameras (mean Chamfer 0.033 against 0.037), most of all on the torus;
# the light blob lets the torus's hole open (genus 1, Chamfer 0.039) where the dense one (5) never does.
seed: 0
device: cpu
prior: toy
stage1:
  steps: 600
  views_per_step: 4
  blob_density: 2.0
  checkpoint_every: 100
stage2:
  steps: 60
  checkpoint_every: 30
stage3:
  max_error: 0.005
