"""`meshfusion prior train`: train the embedded toy prior on 2D renders of the toy world.

Recipe (calibrated on this 2-core CPU): 32×32 images, ε-prediction with the cosine (squaredcos_cap_v2)
schedule, batch 64, AdamW 4e-4 after a 200-step warm-up, EMA of the weights, 12% text dropout and
10% camera dropout for classifier-free guidance. Training is bounded by wall time (``--minutes``);
checkpoints every 200 steps make it resumable (the same command continues where it stopped).
One torch thread by default: on this 2-core machine with other jobs running, two OpenMP threads
were 2-3× slower per step than one (measured 8 s vs 3 s per batch-64 step under load).
"""

from __future__ import annotations

import copy
import json
import signal
import sys
import time
from pathlib import Path

import torch

from meshfusion.checkpoint import (
    latest_checkpoint,
    optimizer_from_tensors,
    optimizer_to_tensors,
    prune_checkpoints,
    save_checkpoint,
    checkpoint_path,
    split_prefix,
    load_state_strict,
)
from meshfusion.priors.toy_model import (
    RESOLUTION,
    SCHEDULER_CONFIG,
    ToyDiffusionModel,
    camera_features,
    count_parameters,
    make_scheduler,
    model_from_architecture,
    prompt_tokens,
    with_harmonics,
    with_ray_map,
)

BATCH = 64
LR = 4e-4
WARMUP_STEPS = 200
EMA_DECAY = 0.999
TEXT_DROPOUT = 0.12
CAMERA_DROPOUT = 0.10
CHECKPOINT_EVERY = 200
SAMPLE_EVERY = 1000
LOG_EVERY = 50
V_WEIGHT_MAX = 10.0
LOSS_WEIGHTINGS = ("eps", "v")


def loss_weights(alphas_cumprod: torch.Tensor, weighting: str) -> torch.Tensor:
    """Per-timestep weights [T] of the ε-prediction loss, with mean 1 over the schedule.

    "eps": uniform (the plain ε-loss). "v": 1 / ᾱ_t, capped at V_WEIGHT_MAX: in terms of the clean
    image the ε-loss is ᾱ/(1 − ᾱ) ‖x0 − x̂0‖², which vanishes at high t, where x_t is nearly pure
    noise and only the prompt and the camera say what the image holds; the weighted loss is
    1/(1 − ᾱ) ‖x0 − x̂0‖² there, as v-prediction's loss is (Salimans & Ho 2022), capped where ᾱ → 0.
    """
    if weighting == "eps":
        return torch.ones_like(alphas_cumprod)
    if weighting == "v":
        w = (1.0 / alphas_cumprod).clamp(max=V_WEIGHT_MAX)
        return w / w.mean()
    raise ValueError(f"unknown loss weighting {weighting!r}; choose one of {', '.join(LOSS_WEIGHTINGS)}")


def _ema_update(ema: torch.nn.Module, model: torch.nn.Module, step: int) -> None:
    decay = min(EMA_DECAY, (1 + step) / (10 + step))
    with torch.no_grad():
        for pe, pm in zip(ema.parameters(), model.parameters()):
            pe.mul_(decay).add_(pm.detach(), alpha=1 - decay)


def training_step(
    model: torch.nn.Module,
    ema: torch.nn.Module,
    opt: torch.optim.Optimizer,
    x: torch.Tensor,  # [B, 3, H, W] in [-1, 1]
    tokens: torch.Tensor,  # [B, 4] slot indices (0 where the text is dropped)
    cam: torch.Tensor,  # [B, 6] camera_features (0 where the camera is dropped)
    t: torch.Tensor,  # [B] diffusion steps in [0, 1000)
    noise: torch.Tensor,  # [B, 3, H, W]
    alphas_cumprod: torch.Tensor,  # [1000]
    t_weights: torch.Tensor,  # [1000] loss_weights
    loss_weighting: str,
    step: int,
    device: str = "cpu",
) -> torch.Tensor:
    """One optimisation step of the recipe on a drawn batch: noise the images to x_t, predict the
    noise, the (weighted) MSE, backward, gradient clipping at 1, AdamW at the warmed-up learning
    rate, the EMA. Returns the loss (a 0-d tensor)."""
    a = alphas_cumprod[t].view(-1, 1, 1, 1)
    x_t = a.sqrt() * x + (1 - a).sqrt() * noise
    for g in opt.param_groups:
        g["lr"] = LR * min(1.0, (step + 1) / WARMUP_STEPS)
    eps_hat = model(x_t, t, tokens.to(device), cam.to(device))
    if loss_weighting == "eps":
        loss = torch.nn.functional.mse_loss(eps_hat, noise.to(device))
    else:
        loss = (t_weights[t.to(device)] * (eps_hat - noise.to(device)).square().mean(dim=(1, 2, 3))).mean()
    opt.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
    opt.step()
    _ema_update(ema, model, step)
    return loss.detach()


def export_weights(ema: ToyDiffusionModel, path: Path, card: dict) -> None:
    """Write the EMA weights (safetensors, with the architecture) and the card (JSON) beside them."""
    from meshfusion.checkpoint import atomic_write_text

    save_checkpoint(path, dict(ema.state_dict()), {"kind": "meshfusion-toy-prior"} | ema.architecture())
    atomic_write_text(path.with_suffix(".json"), json.dumps(card, indent=2, sort_keys=True) + "\n")


def train_prior(
    out_dir: Path,
    minutes: float | None,
    seed: int = 0,
    device: str = "cpu",
    threads: int = 1,
    init: Path | None = None,
    marked_share: float | None = None,
    ray_map: bool = False,
    loss_weighting: str = "eps",
    harmonics: int = 1,
) -> Path:
    """Train (or continue training) the toy prior in ``out_dir`` for a total of ``minutes`` of wall time.

    ``init``: a prior weights file to start from (a fine-tune: the model and its EMA start from those
    weights, the optimiser and the step count from zero); ignored when ``out_dir`` already has a
    checkpoint, which holds the run's own weights. ``marked_share``: the share of training images
    that show a marked cube or sphere (default: 1/6, as the first recipe draws them). ``ray_map``:
    give the network per-pixel camera rays (``ToyDiffusionModel``); with ``init``, the new input
    weights start at zero, so training starts from exactly the initial prior's predictions.
    ``loss_weighting``: "eps" or "v" (``loss_weights``). ``harmonics``: camera azimuth harmonics up
    to this order (``ToyDiffusionModel``); with ``init``, their weights start at zero.
    """
    from meshfusion.priors.sampling import cameras_for_prompts, ddim_sample, save_grid
    from meshfusion.toyworld.dataset import TrainingBatches
    from meshfusion.toyworld.renderer import ToyRenderer
    from meshfusion.toyworld.world import ToyPrompt

    out_dir = Path(out_dir)
    ckpt_dir = out_dir / "checkpoints"
    out_dir.mkdir(parents=True, exist_ok=True)
    log = open(out_dir / "train_log.txt", "a")
    budget_s = 60.0 * (minutes if minutes is not None else 120.0)
    torch.set_num_threads(threads)
    torch.manual_seed(seed)

    renderer = ToyRenderer(size=RESOLUTION, max_batch=BATCH)
    found = latest_checkpoint(ckpt_dir)
    # a run continues with the network it started with (older runs: the legacy one)
    init_meta = None
    if found is None and init is not None:
        from meshfusion.priors.toy import load_toy_model

        model = load_toy_model(Path(init))  # a clear error when the file is missing or corrupt
        model = with_harmonics(with_ray_map(model) if ray_map else model, harmonics).train().requires_grad_(True).to(device)
        init_meta = json.loads(Path(init).with_suffix(".json").read_text()) if Path(init).with_suffix(".json").is_file() else {}
    else:
        model = (model_from_architecture(found[2]) if found is not None else ToyDiffusionModel(ray_map=ray_map, harmonics=harmonics)).to(device)
    ema = copy.deepcopy(model).requires_grad_(False)
    opt = torch.optim.AdamW(model.parameters(), lr=LR, weight_decay=0.0)
    alphas_cumprod = make_scheduler().alphas_cumprod.to(device)  # [1000]
    t_weights = loss_weights(alphas_cumprod, loss_weighting)  # [1000]
    data = TrainingBatches(renderer, seed=seed + 1, marked_share=marked_share)
    gen = torch.Generator().manual_seed(seed + 2)
    step, elapsed = 0, 0.0

    if found is not None:
        path, tensors, meta = found
        load_state_strict(model, split_prefix(tensors, "model"), "prior model")
        load_state_strict(ema, split_prefix(tensors, "ema"), "prior EMA")
        optimizer_from_tensors(opt, tensors, meta["optimizer"])
        torch.set_rng_state(tensors["rng.torch"])
        gen.set_state(tensors["rng.train"])
        data.set_state(meta["data"], tensors["rng.data"])
        step, elapsed = meta["step"], meta["elapsed_s"]
        print(f"resumed from {path.name}: step {step}, {elapsed / 60:.1f} min trained", file=log, flush=True)

    def save(step: int, elapsed: float) -> None:
        opt_t, opt_meta = optimizer_to_tensors(opt)
        tensors = {f"model.{k}": v for k, v in model.state_dict().items()}
        tensors |= {f"ema.{k}": v for k, v in ema.state_dict().items()}
        tensors |= opt_t | {"rng.torch": torch.get_rng_state(), "rng.train": gen.get_state(), "rng.data": data.gen.get_state()}
        meta = {"step": step, "elapsed_s": elapsed, "optimizer": opt_meta, "data": data.state(), "seed": seed} | model.architecture()
        save_checkpoint(checkpoint_path(ckpt_dir, step), tensors, meta)
        prune_checkpoints(ckpt_dir, keep=2)

    stop = {"signal": None}

    def on_signal(signum, frame):
        stop["signal"] = signum

    old_handlers = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    preview = [ToyPrompt(s, c) for s, c in [("cube", "red"), ("sphere", "blue"), ("cylinder", "green"), ("cone", "yellow"),
               ("torus", "orange"), ("pyramid", "white"), ("torus", "purple"), ("cone", "orange")]]
    preview += [ToyPrompt("cube", "white", "red"), ToyPrompt("sphere", "green", "blue")]

    progress = None
    if sys.stderr.isatty():
        from tqdm import tqdm

        progress = tqdm(total=int(budget_s), initial=int(elapsed), unit="s", desc="prior")
    print(f"training the toy prior: {count_parameters(model) / 1e6:.2f}M parameters, batch {BATCH}, budget {budget_s / 60:.0f} min", file=log, flush=True)
    loss_avg = None
    t_last = time.time()
    while elapsed < budget_s and stop["signal"] is None:
        x, captions, cams = data.next(BATCH)
        x = x.to(device) * 2 - 1  # [B, 3, H, W] in [-1, 1]
        tokens = prompt_tokens(captions)
        drop_text = torch.rand(BATCH, generator=gen) < TEXT_DROPOUT
        tokens[drop_text] = 0
        cam = camera_features(cams.azimuth_deg, cams.elevation_deg, cams.distance)
        cam[torch.rand(BATCH, generator=gen) < CAMERA_DROPOUT] = 0.0
        t = torch.randint(0, 1000, (BATCH,), generator=gen)
        noise = torch.randn(x.shape, generator=gen)
        loss = training_step(model, ema, opt, x, tokens, cam, t, noise, alphas_cumprod, t_weights, loss_weighting, step, device)
        step += 1
        now = time.time()
        elapsed += now - t_last
        t_last = now
        loss_avg = loss.item() if loss_avg is None else 0.98 * loss_avg + 0.02 * loss.item()
        if progress is not None:
            progress.n = int(min(elapsed, budget_s))
            progress.set_postfix(step=step, loss=f"{loss_avg:.4f}")
        if step % LOG_EVERY == 0:
            eta = (budget_s - elapsed) / 60
            print(f"step {step} loss {loss_avg:.4f} elapsed {elapsed / 60:.1f} min eta {eta:.1f} min", file=log, flush=True)
        if step % CHECKPOINT_EVERY == 0:
            save(step, elapsed)
        if step % SAMPLE_EVERY == 0:
            g = torch.Generator().manual_seed(0)
            ps, cs = cameras_for_prompts(preview, g)
            save_grid(ddim_sample(ema, ps, cs, steps=25, generator=g), out_dir / "samples" / f"step_{step:06d}.png", cols=5)
            t_last = time.time()  # sampling time is not training time
    save(step, elapsed)
    if progress is not None:
        progress.close()
    for s, h in old_handlers.items():
        signal.signal(s, h)
    if stop["signal"] is not None:
        print(f"stopped by signal at step {step}; run the same command again to continue", file=log, flush=True)
        print(f"stopped at step {step}; run the same command again to continue", file=sys.stderr)
        return out_dir
    card = {
        "command": f"meshfusion prior train --out {out_dir} --minutes {minutes} --seed {seed}"
        + (f" --init {init}" if init is not None else "")
        + (f" --marked-share {marked_share}" if marked_share is not None else "")
        + (" --ray-map" if ray_map else "")
        + (f" --loss-weighting {loss_weighting}" if loss_weighting != "eps" else "")
        + (f" --harmonics {harmonics}" if harmonics > 1 else "")
        + (f" --threads {threads}" if threads != 1 else ""),
        "harmonics": model.harmonics,
        "loss_weighting": loss_weighting,
        "marked_share": marked_share if marked_share is not None else 1 / 6,
        "steps": step,
        "wall_time_min": round(elapsed / 60, 2),
        "images_seen": step * BATCH,
        "batch": BATCH,
        "lr": LR,
        "ema_decay": EMA_DECAY,
        "resolution": RESOLUTION,
        "parameters": count_parameters(model),
        "unet_config": model.unet_config,
        "patch": model.patch,
        "text_in_time_embedding": model.text_in_time_embedding,
        "ray_map": model.ray_map,
        "scheduler_config": SCHEDULER_CONFIG,
        "world_spec": __import__("meshfusion.toyworld.world", fromlist=["WORLD_SPEC_VERSION"]).WORLD_SPEC_VERSION,
        "threads": threads,
        "seed": seed,
        "machine": "2 CPU cores" if device == "cpu" else device,
    }
    if init_meta is not None:
        card["initialised_from"] = {k: init_meta.get(k) for k in ("command", "steps", "wall_time_min", "images_seen", "seed")}
    export_weights(ema, out_dir / "toy_prior.safetensors", card)
    print(f"done: {step} steps in {elapsed / 60:.1f} min; weights {out_dir / 'toy_prior.safetensors'}", file=log, flush=True)
    return out_dir / "toy_prior.safetensors"




def export_from_checkpoint(train_dir: Path, out_path: Path) -> Path:
    """Write the EMA weights of the newest training checkpoint as a prior weights file (to try a prior mid-training)."""
    from meshfusion.checkpoint import CheckpointError

    found = latest_checkpoint(Path(train_dir) / "checkpoints")
    if found is None:
        raise CheckpointError(f"no valid checkpoint in {train_dir}/checkpoints")
    _, tensors, meta = found
    ema = model_from_architecture(meta)
    load_state_strict(ema, split_prefix(tensors, "ema"), "prior EMA")
    export_weights(ema, Path(out_path), {"from_checkpoint_step": meta["step"], "wall_time_min": round(meta["elapsed_s"] / 60, 2)})
    return Path(out_path)
