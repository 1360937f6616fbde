"""Open-vocabulary priors from local diffusers folders: Stable Diffusion (latent SDS) and DeepFloyd IF (pixel SDS).

``--prior sd:DIR`` reads a Stable Diffusion 1.x/2.x folder as diffusers saves it (stable-diffusion-2-1-base:
512 px renders -> 64×64 latents); ``--prior if:DIR`` a DeepFloyd IF stage-I folder (64 px, pixel space, as
DreamFusion distils Imagen's 64 px base model). Nothing is fetched: every component is loaded with
``local_files_only=True`` and ``use_safetensors=True`` (nothing is unpickled).

SDS follows DreamFusion eq. 3 with classifier-free guidance, as stable-dreamfusion and threestudio compute it:
SD encodes the renders with the VAE (with gradient), noises the latents, and the surrogate loss
0.5 ||z − sg(z − g)||² has gradient g = w(t)(ε̂ − ε) w.r.t. the latents z, which autograd carries back
through the VAE encoder to the renders. IF does the same on the 64 px image itself.

Perp-Neg (Armandpour et al. 2023, "Re-imagine the Negative Prompt Algorithm", §4) is an option against the
Janus problem: the view prompt's guidance direction plus the components of the *other* views' directions
perpendicular to it, with negative weights, so "front" is pushed away from "back"/"side" without cancelling
the shared content. The interpolation of view embeddings and the weights follow stable-dreamfusion's
``get_pos_neg_text_embeddings`` (negative weight −2, front decay 2, side decay 10).
"""

from __future__ import annotations

import importlib.util
import json
import math
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F

from meshfusion.cameras import Cameras
from meshfusion.errors import UserError
from meshfusion.priors.base import Conditioning, Prior, SDSOutput, check_images, sample_timesteps, sds_gradient
from meshfusion.prompt import check_prompt_text
from meshfusion.toyworld.world import view_word

INSTALL_HINT = "pip install -e \".[diffusers]\" in the meshfusion checkout"
DOWNLOAD_HINT = {
    "sd": "download the whole folder, e.g. `hf download stabilityai/stable-diffusion-2-1-base --local-dir DIR`",
    "if": "download the whole folder, e.g. `hf download DeepFloyd/IF-I-XL-v1.0 --local-dir DIR` (accept its licence first)",
}
PIPELINE_CLASSES = {"sd": ("StableDiffusionPipeline",), "if": ("IFPipeline",)}
DTYPES = {"fp32": torch.float32, "float32": torch.float32, "fp16": torch.float16, "float16": torch.float16,
          "bf16": torch.bfloat16, "bfloat16": torch.bfloat16}

# Perp-Neg constants (stable-dreamfusion defaults).
PERP_NEG_WEIGHT = -2.0
PERP_NEG_FRONT_DECAY = 2.0
PERP_NEG_SIDE_DECAY = 10.0


# --- folder checks (cheap: file names and small JSON files only) ------------------------------------------------


def _weights_file(folder: Path, component: str, stem: str) -> tuple[str | None, str | None, str]:
    """Find ``component/stem`` weights: (variant or None, missing-file message or None, file found).

    Accepts ``stem.safetensors``, a sharded ``stem.safetensors.index.json`` (every shard must exist) and the
    fp16 variants of both; pickled ``.bin``/``.ckpt`` weights are refused.
    """
    d = folder / component
    for variant, single, index in ((None, f"{stem}.safetensors", f"{stem}.safetensors.index.json"),
                                   ("fp16", f"{stem}.fp16.safetensors", f"{stem}.safetensors.index.fp16.json")):
        if (d / single).is_file():
            return variant, None, single
        if (d / index).is_file():
            try:
                shards = sorted(set(json.loads((d / index).read_text())["weight_map"].values()))
            except (OSError, ValueError, KeyError, AttributeError):
                return variant, f"{component}/{index} is not a valid shard index", index
            for shard in shards:
                if not (d / shard).is_file():
                    return variant, f"missing {component}/{shard} (listed in {component}/{index})", index
            return variant, None, index
    pickled = sorted(p.name for p in d.glob("*.bin")) + sorted(p.name for p in d.glob("*.ckpt")) if d.is_dir() else []
    if pickled:
        return None, (f"{component}/ has only {pickled[0]}: meshfusion loads safetensors weights only (nothing is "
                      f"unpickled); download {component}/{stem}.safetensors"), ""
    return None, f"missing {component}/{stem}.safetensors", ""


def _components(kind: str) -> list[tuple[str, str | None]]:
    """(component, weights stem or None) the prior needs."""
    if kind == "sd":
        return [("unet", "diffusion_pytorch_model"), ("vae", "diffusion_pytorch_model"), ("text_encoder", "model"),
                ("tokenizer", None), ("scheduler", None)]
    return [("unet", "diffusion_pytorch_model"), ("text_encoder", "model"), ("tokenizer", None), ("scheduler", None)]


def _check_tokenizer(kind: str, folder: Path) -> str | None:
    d = folder / "tokenizer"
    if (d / "tokenizer.json").is_file():
        return None
    if kind == "sd":
        for name in ("vocab.json", "merges.txt"):
            if not (d / name).is_file():
                return f"missing tokenizer/{name}"
        return None
    if not (d / "spiece.model").is_file():
        return "missing tokenizer/spiece.model"
    if importlib.util.find_spec("sentencepiece") is None:
        return f"tokenizer/spiece.model needs sentencepiece ({INSTALL_HINT})"
    return None


def _folder_problem(kind: str, folder: Path) -> str | None:
    """The first thing that makes ``folder`` unusable as a ``kind`` prior, or None."""
    if not folder.is_dir():
        return "no such folder"
    index = folder / "model_index.json"
    if not index.is_file():
        return "missing model_index.json (not a diffusers pipeline folder)"
    try:
        cls = json.loads(index.read_text()).get("_class_name", "")
    except (OSError, ValueError, AttributeError):
        return "model_index.json is not valid JSON"
    if cls not in PIPELINE_CLASSES[kind]:
        other = "if" if kind == "sd" else "sd"
        if cls in PIPELINE_CLASSES[other]:
            return f"it holds a {cls}: use --prior {other}:{folder}"
        return f"it holds a {cls or 'pipeline of unknown class'}; {kind}: needs a {' or '.join(PIPELINE_CLASSES[kind])} folder"
    for component, stem in _components(kind):
        config = "scheduler_config.json" if component == "scheduler" else "config.json"
        if component == "tokenizer":
            problem = _check_tokenizer(kind, folder)
        elif not (folder / component / config).is_file():
            problem = f"missing {component}/{config}"
        else:
            problem = _weights_file(folder, component, stem)[1] if stem else None
        if problem:
            return problem
    return None


def validate_folder(kind: str, folder: str) -> None:
    """UserError (one line) if diffusers/transformers are missing or ``folder`` is not a complete ``kind`` folder.

    Cheap: looks at file names and the small JSON files only; nothing is imported or loaded.
    """
    if kind not in PIPELINE_CLASSES:
        raise UserError(f"unknown diffusers prior kind {kind!r}; use sd:DIR or if:DIR")
    missing = [m for m in ("diffusers", "transformers") if importlib.util.find_spec(m) is None]
    if missing:
        raise UserError(f"--prior {kind}:DIR needs {' and '.join(missing)}: {INSTALL_HINT}")
    problem = _folder_problem(kind, Path(folder).expanduser())
    if problem:
        raise UserError(f"--prior {kind}:{folder}: {problem}; {DOWNLOAD_HINT[kind]}")


# --- loading ------------------------------------------------------------------------------------------------------


def _resolve_dtype(device: torch.device, dtype) -> torch.dtype:
    if isinstance(dtype, str):
        if dtype not in DTYPES:
            raise UserError(f"unknown prior dtype {dtype!r}; choose fp32, fp16 or bf16")
        dtype = DTYPES[dtype]
    if device.type == "cpu":
        # Half-precision layer norms fail on CPU (a known stable-dreamfusion report), so CPU is fp32 only.
        if dtype not in (None, torch.float32):
            raise UserError(f"prior dtype {dtype} is for CUDA; on CPU the diffusers prior runs in fp32")
        return torch.float32
    return torch.float16 if dtype is None else dtype


def _import_libraries():
    try:
        import diffusers  # noqa: F401
        import transformers  # noqa: F401
    except ImportError as e:
        raise UserError(f"the diffusers prior needs diffusers and transformers ({e.name} is missing): {INSTALL_HINT}") from None


@dataclass
class _Models:
    tokenizer: object
    text_encoder: torch.nn.Module
    unet: torch.nn.Module
    vae: torch.nn.Module | None  # None for IF (pixel space)
    alphas_cumprod: torch.Tensor  # [T] float32


def _load_models(kind: str, folder: Path, dtype: torch.dtype) -> _Models:
    import diffusers
    import transformers
    from diffusers import AutoencoderKL, DDPMScheduler, UNet2DConditionModel
    from transformers import CLIPTextModel, CLIPTokenizer, T5EncoderModel, T5Tokenizer

    # The stage prints its own progress; per-shard loading bars would interleave with it.
    diffusers.utils.logging.disable_progress_bar()
    transformers.utils.logging.disable_progress_bar()
    common = {"local_files_only": True, "use_safetensors": True}
    hf_dtype_key = "dtype" if _transformers_major() >= 5 else "torch_dtype"

    def variant(component: str, stem: str) -> dict:
        v = _weights_file(folder, component, stem)[0]
        return {"variant": v} if v else {}

    text_cls, tok_cls = (CLIPTextModel, CLIPTokenizer) if kind == "sd" else (T5EncoderModel, T5Tokenizer)
    tokenizer = tok_cls.from_pretrained(folder, subfolder="tokenizer", local_files_only=True)
    text_encoder = text_cls.from_pretrained(folder, subfolder="text_encoder", **common, **{hf_dtype_key: dtype},
                                            **variant("text_encoder", "model"))
    unet = UNet2DConditionModel.from_pretrained(folder, subfolder="unet", torch_dtype=dtype, **common,
                                                **variant("unet", "diffusion_pytorch_model"))
    vae = None
    if kind == "sd":
        vae = AutoencoderKL.from_pretrained(folder, subfolder="vae", torch_dtype=dtype, **common,
                                            **variant("vae", "diffusion_pytorch_model"))
    # Any DDPM-family scheduler config gives the same training noise schedule; SDS needs only ᾱ_t.
    scheduler = DDPMScheduler.from_pretrained(folder, subfolder="scheduler", local_files_only=True)
    if scheduler.config.prediction_type != "epsilon":
        raise UserError(f"--prior {kind}:{folder}: the model predicts {scheduler.config.prediction_type!r}; "
                        "SDS here needs an ε-prediction model (e.g. stable-diffusion-2-1-base, not the 768 v-model)")
    return _Models(tokenizer, text_encoder, unet, vae, scheduler.alphas_cumprod.float())


def _transformers_major() -> int:
    import transformers

    return int(transformers.__version__.split(".")[0])


def load_diffusers_prior(kind: str, folder: str, device: str = "cpu", dtype=None, attention_slicing: bool = False,
                         cpu_offload: bool = False, negative_prompt: str = "", perp_neg: bool = False) -> "DiffusersPrior":
    """Load an ``sd`` or ``if`` prior from a local diffusers folder (local files, safetensors only), frozen.

    ``dtype``: None (fp32 on CPU, fp16 on CUDA), "fp32", "fp16", "bf16" or a torch dtype; CPU is fp32 only.
    ``attention_slicing``: compute attention in slices (less memory, a little slower).
    ``cpu_offload``: keep each model on the CPU until it runs (CUDA only; needs accelerate).
    """
    validate_folder(kind, folder)
    _import_libraries()
    dev = torch.device(device)
    dt = _resolve_dtype(dev, dtype)
    if cpu_offload and dev.type != "cuda":
        raise UserError("prior CPU offload moves models to the GPU when they run: it needs --device cuda")
    models = _load_models(kind, Path(folder).expanduser(), dt)
    return DiffusersPrior(kind, str(folder), models, dev, dt, attention_slicing=attention_slicing, cpu_offload=cpu_offload,
                          negative_prompt=negative_prompt, perp_neg=perp_neg)


# --- the prior ------------------------------------------------------------------------------------------------------


@dataclass
class TextConditioning:
    """Text embeddings for B renders, K conditional prompts each (K = 1, or 3 with Perp-Neg)."""

    embeddings: torch.Tensor  # [B, K, L, D] conditional
    uncond: torch.Tensor  # [B, L, D] negative prompt ("" by default)
    weights: torch.Tensor  # [B, K] Perp-Neg weights: 1 for the positive, ≤ 0 for the negatives


def perp_neg_weights(azimuth_deg: float) -> tuple[str, str, float, tuple[str, str], tuple[float, float]]:
    """Perp-Neg view mixing for one camera (stable-dreamfusion ``get_pos_neg_text_embeddings``).

    Returns (view a, view b, r, negative views, negative weights): the positive embedding is
    r·emb(a) + (1 − r)·emb(b); the negatives are the two views with their (≤ 0) weights.
    """
    az = abs((azimuth_deg + 180.0) % 360.0 - 180.0)  # [0, 180]: 0 front, 90 side, 180 back
    if az < 90.0:
        r = 1.0 - az / 90.0
        front_w = 0.0 if r > 0.8 else math.exp(-r * PERP_NEG_FRONT_DECAY) * PERP_NEG_WEIGHT
        side_w = 0.0 if r < 0.2 else math.exp(-(1.0 - r) * PERP_NEG_SIDE_DECAY) * PERP_NEG_WEIGHT
        return "front", "side", r, ("front", "side"), (front_w, side_w)
    r = 1.0 - (az - 90.0) / 90.0
    side_w = 0.0 if r > 0.8 else math.exp(-r * PERP_NEG_SIDE_DECAY) * PERP_NEG_WEIGHT / 2.0
    return "side", "back", r, ("front", "side"), (PERP_NEG_WEIGHT, side_w)


def perpendicular_component(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """The part of each x[i] perpendicular to y[i] (flattened dot products): x − (x·y / |y|²) y.  [B, ...]"""
    dot = (x * y).flatten(1).sum(1)  # [B]
    norm2 = (y * y).flatten(1).sum(1).clamp_min(1e-12)  # [B]
    return x - (dot / norm2).view(-1, *([1] * (x.dim() - 1))) * y


class DiffusersPrior(Prior):
    """SDS under a frozen diffusers text-to-image model (``sd``: latent space, ``if``: 64 px pixel space)."""

    uses_camera = False

    def __init__(self, kind: str, folder: str, models: _Models, device: torch.device, dtype: torch.dtype,
                 attention_slicing: bool = False, cpu_offload: bool = False, negative_prompt: str = "",
                 perp_neg: bool = False):
        self.kind, self.folder = kind, folder
        self.name = f"{kind}:{folder}"
        self.device, self.dtype = device, dtype
        self.tokenizer = models.tokenizer
        self.text_encoder, self.unet, self.vae = models.text_encoder, models.unet, models.vae
        self.alphas_cumprod = models.alphas_cumprod.to(device)  # [T]
        self.num_train_timesteps = int(self.alphas_cumprod.shape[0])
        self.negative_prompt = negative_prompt
        self.perp_neg = perp_neg
        # SD: VAE downsampling 2^(blocks − 1) (8 for SD) times the UNet's latent size (64 for 2.1-base) = 512.
        self.vae_scale = 2 ** (len(self.vae.config.block_out_channels) - 1) if self.vae is not None else 1
        self.resolution = int(self.unet.config.sample_size) * self.vae_scale
        self.max_length = min(int(self.tokenizer.model_max_length), 77)  # CLIP's 77; IF was trained with 77 T5 tokens
        self._embedding_cache: dict[str, torch.Tensor] = {}  # prompt -> [L, D]
        models_in_use = [m for m in (self.text_encoder, self.unet, self.vae) if m is not None]
        for m in models_in_use:
            m.eval().requires_grad_(False)
        if attention_slicing:
            self.unet.set_attention_slice("auto")
        if cpu_offload:
            from accelerate import cpu_offload_with_hook

            hook = None
            for m in models_in_use:  # each model moves to the GPU when called, the previous one back to the CPU
                _, hook = cpu_offload_with_hook(m, device, prev_module_hook=hook)
            self._offload_hook = hook
        else:
            for m in models_in_use:
                m.to(device)

    # -- text ----------------------------------------------------------------------------------------------------
    def validate(self, prompt: str) -> None:
        check_prompt_text(prompt)  # open vocabulary: any non-empty prompt of sensible length

    @torch.no_grad()
    def text_embeddings(self, prompts: list[str]) -> torch.Tensor:
        """Encoder states for each prompt, cached per distinct prompt.  [N, L, D]"""
        todo = [p for p in dict.fromkeys(prompts) if p not in self._embedding_cache]
        if todo:
            # IF's pipeline lower-cases and strips prompts when it does not clean captions.
            texts = [p.lower().strip() for p in todo] if self.kind == "if" else todo
            tok = self.tokenizer(texts, padding="max_length", max_length=self.max_length, truncation=True, return_tensors="pt")
            ids = tok.input_ids.to(self.device)  # [N, L]
            if self.kind == "if":
                states = self.text_encoder(ids, attention_mask=tok.attention_mask.to(self.device))[0]
            else:
                states = self.text_encoder(ids)[0]  # SD pipelines pass no attention mask to CLIP
            for p, s in zip(todo, states.to(self.dtype)):
                self._embedding_cache[p] = s
        return torch.stack([self._embedding_cache[p] for p in prompts])

    def condition(self, prompt: str, cameras: Cameras, view_prompts: bool = True) -> Conditioning:
        base = check_prompt_text(prompt)
        b = len(cameras)
        uncond = self.text_embeddings([self.negative_prompt]).expand(b, -1, -1)  # [B, L, D]
        az, el = cameras.azimuth_deg.tolist(), cameras.elevation_deg.tolist()
        if self.perp_neg and view_prompts:
            views = {v: f"{base}, {v} view" for v in ("front", "side", "back")}
            emb = dict(zip(views, self.text_embeddings(list(views.values()))))  # view -> [L, D]
            embeddings, weights, prompts = [], [], []
            for a in az:
                va, vb, r, negs, neg_w = perp_neg_weights(a)
                pos = r * emb[va] + (1.0 - r) * emb[vb]
                embeddings.append(torch.stack([pos, emb[negs[0]], emb[negs[1]]]))  # [3, L, D]
                weights.append([1.0, *neg_w])
                prompts.append(f"{base}, {va if r >= 0.5 else vb} view")
            embeddings = torch.stack(embeddings)  # [B, 3, L, D]
        else:
            prompts = [f"{base}, {view_word(a, e)} view" if view_prompts else base for a, e in zip(az, el)]
            embeddings = self.text_embeddings(prompts)[:, None]  # [B, 1, L, D]
            weights = [[1.0]] * b
        w = torch.tensor(weights, dtype=torch.float32, device=self.device)  # [B, K]
        return Conditioning(data=TextConditioning(embeddings, uncond, w), prompts=prompts)

    # -- SDS -----------------------------------------------------------------------------------------------------
    def _to_model_space(self, images: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
        """[B, 3, H, W] in [0, 1] -> what the UNet denoises (with gradient): SD latents [B, 4, h, w] or IF pixels."""
        if images.shape[-2:] != (self.resolution, self.resolution):
            images = F.interpolate(images, size=(self.resolution,) * 2, mode="bilinear", align_corners=False)
        x = (images * 2 - 1).to(self.dtype)  # [B, 3, R, R] in [-1, 1]
        if self.vae is None:
            return x
        dist = self.vae.encode(x).latent_dist
        eps = torch.randn(dist.mean.shape, generator=generator, dtype=torch.float32).to(self.device, self.dtype)
        return (dist.mean + dist.std * eps) * self.vae.config.scaling_factor  # posterior sample, as stable-dreamfusion

    @torch.no_grad()
    def _guided_eps(self, x_t: torch.Tensor, t: torch.Tensor, tc: TextConditioning, guidance_scale: float) -> torch.Tensor:
        """ε̂ with CFG (or Perp-Neg) for x_t [B, C, h, w]; one batched UNet call over K + 1 prompts per image."""
        b, k = tc.weights.shape
        channels = x_t.shape[1]
        inputs = torch.cat([x_t.repeat_interleave(k, 0), x_t])  # [B·K + B, C, h, w]: conditionals, then uncond
        tt = torch.cat([t.repeat_interleave(k), t])
        states = torch.cat([tc.embeddings.flatten(0, 1), tc.uncond])  # [B·K + B, L, D]
        eps = self.unet(inputs, tt, encoder_hidden_states=states).sample[:, :channels].float()  # IF: drop the variance
        eps_c, eps_u = eps[: b * k].view(b, k, *x_t.shape[1:]), eps[b * k:]
        delta = eps_c - eps_u[:, None]  # [B, K, C, h, w]
        direction = delta[:, 0]
        for i in range(1, k):  # Perp-Neg eq. 6: add only what is perpendicular to the positive direction
            direction = direction + tc.weights[:, i].view(-1, 1, 1, 1) * perpendicular_component(delta[:, i], delta[:, 0])
        return eps_u + guidance_scale * direction

    def sds(
        self,
        images: torch.Tensor,  # [B, 3, H, W] in [0, 1]
        cond: Conditioning,
        t_range: tuple[float, float] = (0.02, 0.98),
        guidance_scale: float = 100.0,
        weighting: str = "sds",
        grad_clip: float | None = None,
        generator: torch.Generator | None = None,
    ) -> SDSOutput:
        check_images(images)
        b = images.shape[0]
        tc: TextConditioning = cond.data
        if tc.weights.shape[0] != b:
            raise ValueError(f"conditioning is for {tc.weights.shape[0]} renders, got {b} images")
        x = self._to_model_space(images, generator)  # [B, C, h, w] with gradient
        t = sample_timesteps(b, t_range, self.num_train_timesteps, generator).to(self.device)
        noise = torch.randn(x.shape, generator=generator, dtype=torch.float32).to(self.device)
        a = self.alphas_cumprod[t].view(-1, 1, 1, 1)  # [B, 1, 1, 1]
        with torch.no_grad():
            x_t = (a.sqrt() * x.detach().float() + (1 - a).sqrt() * noise).to(self.dtype)
            eps_hat = self._guided_eps(x_t, t, tc, guidance_scale)
            grad, norms = sds_gradient(eps_hat, noise, a, weighting, grad_clip)  # [B, C, h, w], [B]
        # d/dx of 0.5 ||x − sg(x − g)||² is g: the SDS gradient without the UNet Jacobian (DreamFusion eq. 3).
        x = x.float()
        target = (x - grad).detach()
        loss = 0.5 * F.mse_loss(x, target, reduction="sum") / b
        return SDSOutput(loss=loss, t=t, grad_norm=norms)
