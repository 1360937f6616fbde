"""Benchmark of the diffusers priors: time and peak memory of one SDS step (encode, UNet with CFG, backward).

    python bench/bench_diffusers_prior.py                          # tiny random pipelines (what the tests use)
    python bench/bench_diffusers_prior.py --arch sd21-base         # SD 2.1-base-shaped random weights, no download
    python bench/bench_diffusers_prior.py --folder DIR --kind sd   # your downloaded weights
    python bench/bench_diffusers_prior.py --folder DIR --kind if --device cuda --dtype fp16 --views 4 --perp-neg

``--arch sd21-base`` builds the UNet, VAE and OpenCLIP-H text encoder of stable-diffusion-2-1-base from their
published configs with random weights: the same FLOPs and memory as the real model, so the time per step is
the real one. Peak memory: CUDA max_memory_allocated on a GPU, process peak RSS (ru_maxrss) on the CPU.
No targets are asserted here; docs/priors.md quotes the numbers.
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "tests"))


def sd21_base_models(dtype: torch.dtype):
    """stable-diffusion-2-1-base's architecture (configs as published) with random weights."""
    from diffusers import AutoencoderKL, DDIMScheduler, UNet2DConditionModel
    from transformers import CLIPTextConfig, CLIPTextModel

    from meshfusion.priors.diffusers_prior import _Models
    from tiny_pipelines import _clip_tokenizer

    unet = UNet2DConditionModel(
        sample_size=64, in_channels=4, out_channels=4, layers_per_block=2, block_out_channels=(320, 640, 1280, 1280),
        down_block_types=("CrossAttnDownBlock2D",) * 3 + ("DownBlock2D",), up_block_types=("UpBlock2D",) + ("CrossAttnUpBlock2D",) * 3,
        cross_attention_dim=1024, attention_head_dim=(5, 10, 20, 20), use_linear_projection=True,
    ).to(dtype)
    vae = AutoencoderKL(
        in_channels=3, out_channels=3, latent_channels=4, block_out_channels=(128, 256, 512, 512), layers_per_block=2,
        down_block_types=("DownEncoderBlock2D",) * 4, up_block_types=("UpDecoderBlock2D",) * 4, sample_size=768,
    ).to(dtype)
    tokenizer, _ = _clip_tokenizer(max_length=77)
    text = CLIPTextModel(CLIPTextConfig(vocab_size=49408, hidden_size=1024, intermediate_size=4096, num_hidden_layers=23,
                                        num_attention_heads=16, max_position_embeddings=77, hidden_act="gelu",
                                        projection_dim=1024)).to(dtype)
    sched = DDIMScheduler(beta_start=0.00085, beta_end=0.012, beta_schedule="scaled_linear", num_train_timesteps=1000)
    return _Models(tokenizer, text, unet, vae, sched.alphas_cumprod.float())


def peak_memory_gb(device: torch.device) -> float:
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 2**30
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # KiB -> GiB (Linux)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kind", choices=["sd", "if"], default="sd")
    ap.add_argument("--folder", help="a downloaded diffusers folder (default: build a random one)")
    ap.add_argument("--arch", choices=["tiny", "sd21-base"], default="tiny")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--dtype", default=None, help="fp32, fp16, bf16 (default: fp32 on CPU, fp16 on CUDA)")
    ap.add_argument("--views", type=int, default=1, help="renders per SDS step")
    ap.add_argument("--render", type=int, default=64, help="render resolution handed to SDS")
    ap.add_argument("--steps", type=int, default=3, help="timed SDS steps (after one warm-up)")
    ap.add_argument("--perp-neg", action="store_true")
    ap.add_argument("--attention-slicing", action="store_true")
    ap.add_argument("--cpu-offload", action="store_true")
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads (2 threads on a loaded 2-core machine is ~100x slower)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    from meshfusion.cameras import Cameras
    from meshfusion.priors.diffusers_prior import DiffusersPrior, _resolve_dtype, load_diffusers_prior

    device = torch.device(args.device)
    t0 = time.perf_counter()
    if args.folder is None and args.arch == "sd21-base":
        if args.kind != "sd":
            raise SystemExit("--arch sd21-base is a Stable Diffusion architecture: use --kind sd")
        dtype = _resolve_dtype(device, args.dtype)
        prior = DiffusersPrior("sd", "<random sd21-base>", sd21_base_models(dtype), device, dtype,
                               attention_slicing=args.attention_slicing, cpu_offload=args.cpu_offload, perp_neg=args.perp_neg)
        folder_label = "random weights, stable-diffusion-2-1-base architecture"
    else:
        folder = args.folder
        if folder is None:
            from tiny_pipelines import build_tiny_if, build_tiny_sd

            folder = str((build_tiny_sd if args.kind == "sd" else build_tiny_if)(Path(tempfile.mkdtemp()) / args.kind))
        prior = load_diffusers_prior(args.kind, folder, device=args.device, dtype=args.dtype, attention_slicing=args.attention_slicing,
                                     cpu_offload=args.cpu_offload, perp_neg=args.perp_neg)
        folder_label = folder if args.folder else f"tiny random {args.kind}"
    load_s = time.perf_counter() - t0
    n_params = sum(p.numel() for m in (prior.unet, prior.vae, prior.text_encoder) if m is not None for p in m.parameters())

    az = torch.linspace(0, 360, args.views + 1)[:-1]
    cams = Cameras(az, torch.full_like(az, 15.0), torch.full_like(az, 2.3))
    gen = torch.Generator().manual_seed(0)
    times = []
    for i in range(args.steps + 1):
        images = torch.rand(args.views, 3, args.render, args.render, generator=gen, device="cpu").to(device).requires_grad_(True)
        if device.type == "cuda":
            torch.cuda.synchronize()
        t = time.perf_counter()
        cond = prior.condition("a DSLR photo of a wooden chair", cams)
        out = prior.sds(images, cond, t_range=(0.02, 0.98), guidance_scale=100.0, generator=gen)
        out.loss.backward()
        if device.type == "cuda":
            torch.cuda.synchronize()
        if i > 0:  # the first step encodes the prompts and warms the kernels
            times.append(time.perf_counter() - t)
    ms = 1000 * sum(times) / len(times)
    print(f"prior {args.kind} ({folder_label}), {n_params / 1e6:.1f} M parameters, device {args.device}, dtype {prior.dtype}, "
          f"threads {args.threads}{', perp-neg' if args.perp_neg else ''}{', attention slicing' if args.attention_slicing else ''}"
          f"{', cpu offload' if args.cpu_offload else ''}")
    print(f"  load/build {load_s:.1f} s; renders {args.views}×{args.render}² -> prior resolution {prior.resolution}")
    print(f"  SDS step (encode + UNet with CFG + backward): {ms:.0f} ms mean over {len(times)} steps "
          f"({ms / args.views:.0f} ms per view); peak memory {peak_memory_gb(device):.2f} GiB")


if __name__ == "__main__":
    main()
