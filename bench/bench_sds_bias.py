"""Benchmark: where score distillation pulls the true shape, by guidance scale.

For each toy shape the ground-truth mesh is rendered as stage 2 renders it (soft rasterizer at 64×64,
its final blur, back faces culled, vertex shading as toyworld.md; the prior resizes to its 32×32),
from cameras, lights and backgrounds drawn as toyworld.md draws them, and the SDS loss's gradient is
taken with respect to three global parameters of the mesh at their true values:

- ``ty``: a translation along y (up);
- ``s``: a uniform scale;
- ``sy``: a scale of the height alone.

Gradient descent moves each parameter against the sign of its gradient, so at the true shape an
unbiased score gives zero in all three: ``dL/ds > 0`` means SDS shrinks the object, ``dL/dty > 0``
moves it down, ``dL/dsy < 0`` makes it taller. Each figure is the mean over ``--batches`` batches of
16 views (per view), with its standard error.

    python bench/bench_sds_bias.py [--shapes cone,sphere] [--guidance 1,3,7.5] [--t-min 0.02 --t-max 0.4] [--batches 16]

Stage 2 draws t from U(0.02, 0.4 → 0.2); stage 1 from U(0.2, 0.98 → 0.6).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

import torch._dynamo  # noqa: F401  (torch before the EGL context: see meshfusion/toyworld/renderer.py)
from meshfusion.cameras import background_greys, light_directions, sample_cameras
from meshfusion.config import Stage2Config
from meshfusion.geometry.surface_losses import vertex_normals
from meshfusion.priors.toy import ToyPrior
from meshfusion.render.soft_rasterizer import SoftRasterSettings, soft_rasterize
from meshfusion.toyworld.shapes import ground_truth_mesh
from meshfusion.toyworld.world import ALBEDO, SHAPES, ToyPrompt

VIEWS = 16


def sds_pull(prior: ToyPrior, prompt: str, colour: str, guidance: float, t_range: tuple[float, float],
             batches: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean and standard error [3] each of (dL/dty, dL/ds, dL/dsy) per view at the true shape of ``prompt``."""
    gt = ground_truth_mesh(prompt)
    v0 = torch.tensor(np.asarray(gt.vertices), dtype=torch.float32)  # [V, 3]
    faces = torch.tensor(np.asarray(gt.faces), dtype=torch.int64)  # [F, 3]
    albedo = torch.tensor(ALBEDO[colour])
    gen = torch.Generator().manual_seed(seed)
    stage2 = Stage2Config()  # stage 2's render at the end of its blur schedule
    settings = SoftRasterSettings(image_size=stage2.resolution, sigma=stage2.sigma_end, gamma=1e-4, cull_backfaces=True,
                                  silhouette=stage2.silhouette)
    rows = []
    for _ in range(batches):
        ty = torch.zeros((), requires_grad=True)
        s = torch.ones((), requires_grad=True)
        sy = torch.ones((), requires_grad=True)
        v = v0 * s
        v = torch.stack([v[:, 0], v[:, 1] * sy + ty, v[:, 2]], dim=1)  # [V, 3]
        cams = sample_cameras(VIEWS, gen)
        lights = light_directions(cams, gen)  # [B, 3]
        background = background_greys(VIEWS, generator=gen)  # [B]
        shade = 0.35 + 0.65 * torch.einsum("vc,bc->bv", vertex_normals(v, faces), lights).clamp_min(0)  # [B, V]
        colours = albedo[None, None] * shade[..., None]  # [B, V, 3]
        out = soft_rasterize(v, faces, colours, cams, settings, background=background[:, None].expand(-1, 3))
        images = out.image.permute(0, 3, 1, 2).clamp(0, 1)  # [B, 3, H, W]
        sds = prior.sds(images, prior.condition(prompt, cams), t_range=t_range, guidance_scale=guidance, generator=gen)
        sds.loss.backward()  # the loss is the batch mean: gradients per view
        rows.append([float(ty.grad), float(s.grad), float(sy.grad)])
    r = np.asarray(rows)
    return r.mean(0), r.std(0) / np.sqrt(len(r))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--shapes", default=",".join(SHAPES))
    ap.add_argument("--colour", default="yellow")
    ap.add_argument("--guidance", default="1,3,7.5,20")
    ap.add_argument("--t-min", type=float, default=0.02)
    ap.add_argument("--t-max", type=float, default=0.4)
    ap.add_argument("--batches", type=int, default=16)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    prior = ToyPrior()
    guidances = [float(g) for g in args.guidance.split(",")]
    print(f"t ~ U({args.t_min}, {args.t_max}), {args.batches} batches of {VIEWS} views, colour {args.colour}, "
          f"torch {torch.__version__}, {args.threads} threads")
    print("| shape | guidance | dL/dty (> 0: down) | dL/ds (> 0: smaller) | dL/dsy (< 0: taller) |")
    print("|---|---|---|---|---|")
    t0 = time.perf_counter()
    for shape in args.shapes.split(","):
        prompt = ToyPrompt(shape, args.colour).caption()
        for g in guidances:
            m, se = sds_pull(prior, prompt, args.colour, g, (args.t_min, args.t_max), args.batches, args.seed)
            print(f"| {shape} | {g:g} | " + " | ".join(f"{a:+.1f} ± {b:.1f}" for a, b in zip(m, se)) + " |", flush=True)
    print(f"wall {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
