"""Sampling the toy prior (DDIM with classifier-free guidance) and sample grids."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from meshfusion.cameras import Cameras, sample_cameras
from meshfusion.priors.toy_model import RESOLUTION, camera_features, make_scheduler, prompt_tokens
from meshfusion.toyworld.world import ToyPrompt, view_word


@torch.no_grad()
def ddim_sample(
    model,
    prompts: list[ToyPrompt],
    cameras: Cameras,
    guidance: float = 3.0,
    steps: int = 50,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Images [B, 3, H, W] in [0, 1] for ``prompts`` seen from ``cameras`` (DDIM, η = 0, CFG)."""
    from diffusers import DDIMScheduler

    sched = DDIMScheduler.from_config(make_scheduler().config)
    sched.set_timesteps(steps)
    b = len(prompts)
    x = torch.randn(b, 3, RESOLUTION, RESOLUTION, generator=generator)
    tokens = torch.cat([prompt_tokens(prompts), prompt_tokens([None] * b)])
    cam = camera_features(cameras.azimuth_deg, cameras.elevation_deg, cameras.distance)
    cam = torch.cat([cam, cam])
    for t in sched.timesteps:
        tt = torch.full((2 * b,), int(t), dtype=torch.long)
        eps = model(torch.cat([x, x]), tt, tokens, cam)
        eps_c, eps_u = eps.chunk(2)
        x = sched.step(eps_u + guidance * (eps_c - eps_u), t, x).prev_sample
    return ((x.clamp(-1, 1) + 1) / 2).float()


def cameras_for_prompts(prompts: list[ToyPrompt], generator: torch.Generator) -> tuple[list[ToyPrompt], Cameras]:
    """Random toy-world cameras; each prompt gets the view word of its camera unless it named one, then a camera of that view."""
    cams = sample_cameras(len(prompts), generator)
    out = []
    for i, p in enumerate(prompts):
        if p.view is not None:
            for _ in range(200):  # redraw until the camera matches the requested view word
                if view_word(float(cams.azimuth_deg[i]), float(cams.elevation_deg[i])) == p.view:
                    break
                c = sample_cameras(1, generator)
                cams.azimuth_deg[i], cams.elevation_deg[i], cams.distance[i] = c.azimuth_deg[0], c.elevation_deg[0], c.distance[0]
            out.append(p)
        else:
            out.append(p.with_view(view_word(float(cams.azimuth_deg[i]), float(cams.elevation_deg[i]))))
    return out, cams


def save_grid(images: torch.Tensor, path: Path, cols: int | None = None, scale: int = 2) -> None:
    """Write images [B, 3, H, W] in [0, 1] as one PNG grid."""
    from PIL import Image

    b, _, h, w = images.shape
    cols = cols or int(np.ceil(np.sqrt(b)))
    rows = int(np.ceil(b / cols))
    grid = np.ones((rows * h, cols * w, 3), dtype=np.float32)
    for k in range(b):
        r, c = divmod(k, cols)
        grid[r * h : (r + 1) * h, c * w : (c + 1) * w] = images[k].permute(1, 2, 0).numpy()
    img = Image.fromarray((grid * 255).round().astype(np.uint8))
    if scale > 1:
        img = img.resize((img.width * scale, img.height * scale), Image.NEAREST)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    img.save(path)


def sample_grid(prompt: str, n: int, out_path: Path, seed: int, guidance: float, device: str = "cpu") -> Path:
    """`meshfusion prior sample`: n samples of a prompt as a PNG grid."""
    from meshfusion.priors.toy import load_toy_model
    from meshfusion.prompt import parse_toy_prompt

    p = parse_toy_prompt(prompt)
    model = load_toy_model()
    g = torch.Generator().manual_seed(seed)
    prompts, cams = cameras_for_prompts([p] * n, g)
    images = ddim_sample(model, prompts, cams, guidance=guidance, generator=g)
    save_grid(images, out_path)
    return Path(out_path)
