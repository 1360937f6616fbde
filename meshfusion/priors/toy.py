"""The embedded toy prior: weights shipped in the package, SDS over the toy vocabulary and the camera."""

from __future__ import annotations

import os
from pathlib import Path

import torch
import torch.nn.functional as F

from meshfusion.cameras import Cameras
from meshfusion.errors import UserError
from meshfusion.priors.base import Conditioning, Prior, SDSOutput, check_images, sample_timesteps, sds_gradient
from meshfusion.priors.toy_model import RESOLUTION, ToyDiffusionModel, camera_features, make_scheduler, model_from_architecture, prompt_tokens
from meshfusion.prompt import parse_toy_prompt, view_prompt
from meshfusion.toyworld.world import ToyPrompt

WEIGHTS_DIR = Path(__file__).parent / "weights"
DEFAULT_WEIGHTS = WEIGHTS_DIR / "toy_prior.safetensors"


def toy_weights_path() -> Path:
    """The shipped weights, or MESHFUSION_TOY_PRIOR if set (to try a freshly trained prior)."""
    return Path(os.environ.get("MESHFUSION_TOY_PRIOR", DEFAULT_WEIGHTS))


def load_toy_model(path: Path | None = None) -> ToyDiffusionModel:
    """Load the toy prior's weights; a missing or corrupt file is a UserError saying what to do."""
    from meshfusion.checkpoint import CheckpointError, load_checkpoint, load_state_strict

    path = Path(path) if path is not None else toy_weights_path()
    if not path.exists():
        raise UserError(f"the toy prior's weights are missing ({path}); reinstall meshfusion or train them: meshfusion prior train --out DIR")
    try:
        tensors, meta = load_checkpoint(path)
        model = model_from_architecture(meta)
        load_state_strict(model, tensors, f"toy prior {path}")
    except CheckpointError as e:
        raise UserError(f"the toy prior's weights are corrupt ({e}); reinstall meshfusion or retrain them") from e
    model.eval().requires_grad_(False)
    return model


class ToyPrior(Prior):
    """SDS under the embedded toy prior. ``use_camera`` feeds the continuous camera (MVDream-style)."""

    name = "toy"
    resolution = RESOLUTION

    def __init__(self, device: str = "cpu", weights: Path | None = None, use_camera: bool = True, frozen_graph: bool = True):
        self.device = torch.device(device)
        # channels-last: oneDNN's convolutions skip a layout reorder per call (a frozen batch-2 call at
        # 32², 2 threads, interleaved with the old layout: 12.6 → 11.7 ms, 4–8% in the seventeenth session)
        self.model = load_toy_model(weights).to(self.device).to(memory_format=torch.channels_last)
        self.alphas_cumprod = make_scheduler().alphas_cumprod.float().to(self.device)  # [1000]
        self.uses_camera = use_camera
        # TorchScript-frozen copies of the network, one per input shape (traced on first use): the
        # UNet is small enough that Python overhead is a third of a batch-2 call on a CPU.
        self.frozen_graph = frozen_graph
        self._frozen: dict[tuple, torch.jit.ScriptModule] = {}

    def predict_noise(self, x_t: torch.Tensor, t: torch.Tensor, tokens: torch.Tensor, cam: torch.Tensor) -> torch.Tensor:
        """ε̂ [B, 3, H, W] for x_t [B, 3, H, W], t [B], tokens [B, 4], cam [B, 6], without gradients."""
        x_t = x_t.contiguous(memory_format=torch.channels_last)
        with torch.no_grad():
            if not self.frozen_graph:
                return self.model(x_t, t, tokens, cam).contiguous()
            key = (tuple(x_t.shape), tuple(tokens.shape), x_t.device.type)
            graph = self._frozen.get(key)
            if graph is None:
                import warnings

                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")  # diffusers' shape checks warn while tracing; the trace is per shape
                    graph = torch.jit.freeze(torch.jit.trace(self.model, (x_t, t, tokens, cam), check_trace=False))
                self._frozen[key] = graph
            return graph(x_t, t, tokens, cam).contiguous()

    def validate(self, prompt: str) -> None:
        parse_toy_prompt(prompt)

    def body_prompt(self, prompt: str) -> str:
        p = parse_toy_prompt(prompt)
        return ToyPrompt(p.shape, p.colour, None, p.view).caption()

    def condition(self, prompt: str, cameras: Cameras, view_prompts: bool = True) -> Conditioning:
        base = parse_toy_prompt(prompt).without_view()
        prompts = [
            view_prompt(base, float(a), float(e)) if view_prompts else base
            for a, e in zip(cameras.azimuth_deg, cameras.elevation_deg)
        ]
        tokens = prompt_tokens(prompts).to(self.device)
        if self.uses_camera:
            cam = camera_features(cameras.azimuth_deg, cameras.elevation_deg, cameras.distance).to(self.device)
        else:
            cam = torch.zeros(len(cameras), 6, device=self.device)
        return Conditioning(data=(tokens, cam), prompts=[p.caption() for p in prompts])

    def sds(
        self,
        images: torch.Tensor,
        cond: Conditioning,
        t_range: tuple[float, float] = (0.2, 0.98),
        guidance_scale: float = 20.0,
        weighting: str = "sds",
        grad_clip: float | None = None,
        generator: torch.Generator | None = None,
    ) -> SDSOutput:
        check_images(images)
        b = images.shape[0]
        if images.shape[-1] != self.resolution or images.shape[-2] != self.resolution:
            images = F.interpolate(images, size=(self.resolution,) * 2, mode="bilinear", align_corners=False, antialias=True)
        x = images * 2 - 1  # [B, 3, H, W] model space
        tokens, cam = cond.data
        t = sample_timesteps(b, t_range, self.alphas_cumprod.shape[0], generator).to(self.device)
        noise = torch.randn(x.shape, generator=generator).to(self.device)
        a = self.alphas_cumprod[t].view(-1, 1, 1, 1)
        with torch.no_grad():
            x_t = a.sqrt() * x.detach() + (1 - a).sqrt() * noise
            eps = self.predict_noise(torch.cat([x_t, x_t]), torch.cat([t, t]), torch.cat([tokens, torch.zeros_like(tokens)]), torch.cat([cam, cam]))
            eps_c, eps_u = eps.chunk(2)
            eps_hat = eps_u + guidance_scale * (eps_c - eps_u)
            grad, norms = sds_gradient(eps_hat, noise, a, weighting, grad_clip)  # [B, 3, H, W], [B]
        # d/dx of 0.5 ||x − (x − g)||² is g: the SDS gradient without the UNet Jacobian.
        target = (x - grad).detach()
        loss = 0.5 * F.mse_loss(x, target, reduction="sum") / b
        return SDSOutput(loss=loss, t=t, grad_norm=norms)
