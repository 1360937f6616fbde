"""The Prior interface that stages 1 and 2 distil from, and score distillation sampling (DreamFusion §3).

SDS gradient (DreamFusion eq. 3): ∇θ L = E_t,ε [ w(t) (ε̂_φ(x_t; y, t) − ε) ∂x/∂θ ], with classifier-free
guidance ε̂ = ε̂_u + s (ε̂_c − ε̂_u). We return a surrogate loss whose gradient with respect to the
rendered images is exactly that (the UNet Jacobian is skipped, as the paper does).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

import torch

from meshfusion.cameras import Cameras
from meshfusion.errors import UserError


class PriorInputError(ValueError):
    """Images handed to SDS are not finite or not of the expected shape."""


class PriorOutputError(UserError):
    """The prior's own prediction is not finite (a broken or overflowing prior, not a broken render)."""


@dataclass
class Conditioning:
    """Per-image conditioning for a batch of renders: whatever the prior needs (text embeddings, camera)."""

    data: Any
    prompts: list[str]


@dataclass
class SDSOutput:
    loss: torch.Tensor  # scalar surrogate: d loss / d images = w(t) (ε̂ − ε) (chain-ruled to image space)
    t: torch.Tensor  # [B] timesteps used
    grad_norm: torch.Tensor  # [B] norm of the per-image SDS gradient after clipping


def sds_weight(alphas_cumprod_t: torch.Tensor, kind: str) -> torch.Tensor:
    """w(t): 'sds' = 1 − ᾱ_t (DreamFusion), 'uniform' = 1, 'snr' = sqrt(ᾱ (1 − ᾱ)) (as in some threestudio setups)."""
    if kind == "sds":
        return 1 - alphas_cumprod_t
    if kind == "uniform":
        return torch.ones_like(alphas_cumprod_t)
    if kind == "snr":
        return (alphas_cumprod_t * (1 - alphas_cumprod_t)).sqrt()
    raise ValueError(f"unknown SDS weighting {kind!r}; choose sds, uniform or snr")


def sample_timesteps(batch: int, t_range: tuple[float, float], num_train_timesteps: int, generator: torch.Generator | None) -> torch.Tensor:
    """t ~ U(t_range) as integer diffusion steps [B] (t_range in fractions of the schedule)."""
    lo, hi = int(t_range[0] * num_train_timesteps), int(t_range[1] * num_train_timesteps)
    return torch.randint(lo, max(hi, lo + 1), (batch,), generator=generator)


def sds_gradient(
    eps_hat: torch.Tensor, noise: torch.Tensor, alphas_cumprod_t: torch.Tensor, weighting: str, grad_clip: float | None
) -> tuple[torch.Tensor, torch.Tensor]:
    """The SDS gradient w(t) (ε̂ − ε) [B, ...], each image's norm clipped to ``grad_clip``, and those norms [B].

    A non-finite ε̂ from finite images is the prior's fault (bad weights, or fp16 overflow): a clear
    error, never a gradient silently zeroed."""
    if not torch.isfinite(eps_hat).all():
        raise PriorOutputError(
            "the prior predicted NaN or inf noise for finite images: its weights may be corrupt or diverged"
            " (retrain or reinstall them), or fp16 overflowed (try --set prior_dtype=fp32)"
        )
    grad = sds_weight(alphas_cumprod_t, weighting) * (eps_hat - noise)
    norms = grad.flatten(1).norm(dim=1)
    if grad_clip is not None:
        grad = grad * (grad_clip / norms.clamp_min(grad_clip)).view(-1, *([1] * (grad.dim() - 1)))
        norms = norms.clamp_max(grad_clip)
    return grad, norms


def check_images(images: torch.Tensor) -> None:
    if images.dim() != 4 or images.shape[1] != 3:
        raise PriorInputError(f"SDS expects images [B, 3, H, W], got {tuple(images.shape)}")
    if not torch.isfinite(images).all():
        raise PriorInputError("SDS got NaN or inf in the rendered images (check the renderer and the field)")


class Prior(ABC):
    """A frozen text-to-image diffusion prior seen through score distillation."""

    name: str
    resolution: int  # images are resized to resolution × resolution before SDS
    uses_camera: bool = False  # text-only priors (SD, IF) ignore the camera

    @abstractmethod
    def validate(self, prompt: str) -> None:
        """Raise UserError if this prior cannot represent the prompt."""

    def body_prompt(self, prompt: str) -> str:
        """The prompt without what is painted on the object's body (a toy prompt's "with a red front"),
        for stage1.body_first_fraction. Text-only priors keep the prompt as it is."""
        return prompt

    @abstractmethod
    def condition(self, prompt: str, cameras: Cameras, view_prompts: bool = True) -> Conditioning:
        """Conditioning for one render per camera; with ``view_prompts`` each gets its view suffix (DreamFusion §3.2)."""

    @abstractmethod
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
        """SDS surrogate loss for the batch."""
