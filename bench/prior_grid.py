"""The README's grid of prior samples: 8 samples (one row) for each of 8 prompts.

    python bench/prior_grid.py [--weights PATH] [--out docs/prior_samples.png]

Seed 0, guidance 7.5, 50 DDIM steps, shown 3× enlarged. The last two rows are the
held-out "a purple torus" and a marked cube.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from meshfusion.priors.sampling import cameras_for_prompts, ddim_sample, save_grid
from meshfusion.priors.toy import load_toy_model
from meshfusion.prompt import parse_toy_prompt

PROMPTS = ["a red cube", "a blue sphere", "a green cylinder", "a yellow cone", "an orange torus", "a white pyramid",
           "a purple torus", "a white cube with a red front"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--weights", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=Path("docs/prior_samples.png"))
    args = ap.parse_args()
    torch.set_num_threads(2)
    model = load_toy_model(args.weights)
    g = torch.Generator().manual_seed(0)
    rows = []
    for prompt in PROMPTS:
        ps, cams = cameras_for_prompts([parse_toy_prompt(prompt)] * 8, g)
        rows.append(ddim_sample(model, ps, cams, guidance=7.5, steps=50, generator=g))
    images = torch.cat(rows)  # [64, 3, 32, 32], row by row
    save_grid(images.clamp(0, 1), args.out, cols=8, scale=3)
    print(args.out)


if __name__ == "__main__":
    main()
