"""The embedded toy prior's networks: a slot text encoder over the toy vocabulary and a small diffusers UNet.

The UNet is diffusers' ``UNet2DConditionModel`` (the same code path that serves Stable Diffusion):
text tokens enter through cross-attention; the continuous camera (azimuth and elevation as sin/cos,
distance) enters through the projection class embedding that is added to the time embedding, as
MVDream conditions on cameras (view words alone span ±45° of azimuth, and SDS then makes shapes
that look the same from every yaw). Text-only priors ignore the camera.
"""

from __future__ import annotations


import torch
import torch.nn.functional as F
from torch import nn

from meshfusion.toyworld.world import COLOURS, SHAPES, VIEWS, ToyPrompt

RESOLUTION = 32
TEXT_DIM = 64
CAMERA_DIM = 6
NUM_TOKENS = 4  # slots: shape, colour, mark, view

PATCH = 2  # the UNet sees 2×2 pixel patches (space-to-depth): 16×16×12 instead of 32×32×3

# The architecture of the shipped prior. The first prior (card before 2026-12-13) used
# LEGACY_UNET_CONFIG with patch 1 and the camera alone in the time embedding; both load.
UNET_CONFIG = dict(
    sample_size=RESOLUTION // PATCH,
    in_channels=3 * PATCH * PATCH,
    out_channels=3 * PATCH * PATCH,
    block_out_channels=(64, 64, 96),
    layers_per_block=1,
    down_block_types=("DownBlock2D", "DownBlock2D", "CrossAttnDownBlock2D"),
    up_block_types=("CrossAttnUpBlock2D", "UpBlock2D", "UpBlock2D"),
    cross_attention_dim=TEXT_DIM,
    attention_head_dim=32,
    norm_num_groups=16,
    class_embed_type="projection",
    # the camera [6] and the prompt's four token embeddings [4 × 64], added to the time embedding
    projection_class_embeddings_input_dim=CAMERA_DIM + NUM_TOKENS * TEXT_DIM,
)

LEGACY_UNET_CONFIG = UNET_CONFIG | dict(
    sample_size=RESOLUTION,
    in_channels=3,
    out_channels=3,
    block_out_channels=(32, 64, 64),
    projection_class_embeddings_input_dim=CAMERA_DIM,
)

SCHEDULER_CONFIG = dict(num_train_timesteps=1000, beta_schedule="squaredcos_cap_v2", prediction_type="epsilon", clip_sample=False)


def prompt_tokens(prompts: list[ToyPrompt | None]) -> torch.Tensor:
    """Slot indices [B, 4] (shape, colour, mark, view); 0 is the empty slot, None is the unconditional prompt."""
    rows = []
    for p in prompts:
        if p is None:
            rows.append([0, 0, 0, 0])
            continue
        rows.append(
            [
                SHAPES.index(p.shape) + 1,
                COLOURS.index(p.colour) + 1 if p.colour else 0,
                COLOURS.index(p.mark) + 1 if p.mark else 0,
                VIEWS.index(p.view) + 1 if p.view else 0,
            ]
        )
    return torch.tensor(rows, dtype=torch.long)


DISTANCE_CENTRE, DISTANCE_SCALE = 2.3, 0.3
"""camera_features normalises the camera distance as (distance − centre) / scale."""


def camera_features(azimuth_deg: torch.Tensor, elevation_deg: torch.Tensor, distance: torch.Tensor) -> torch.Tensor:
    """Continuous camera condition [B, 6]: sin/cos azimuth, sin/cos elevation, normalised distance, present=1."""
    az, el = torch.deg2rad(azimuth_deg), torch.deg2rad(elevation_deg)
    return torch.stack(
        [torch.sin(az), torch.cos(az), torch.sin(el), torch.cos(el), (distance - DISTANCE_CENTRE) / DISTANCE_SCALE, torch.ones_like(az)], dim=-1
    ).float()


def cameras_from_features(camera: torch.Tensor):
    """The cameras that camera_features [B, 6] encodes (on the CPU; a dropped camera decodes to some camera)."""
    from meshfusion.cameras import Cameras

    c = camera.detach().float().cpu()
    return Cameras(torch.rad2deg(torch.atan2(c[:, 0], c[:, 1])), torch.rad2deg(torch.atan2(c[:, 2], c[:, 3])),
                   DISTANCE_CENTRE + DISTANCE_SCALE * c[:, 4])


class ToyTextEncoder(nn.Module):
    """Encodes slot indices [B, 4] into token embeddings [B, 4, TEXT_DIM] (the 'text' of cross-attention)."""

    def __init__(self, dim: int = TEXT_DIM):
        super().__init__()
        self.shape = nn.Embedding(len(SHAPES) + 1, dim)
        self.colour = nn.Embedding(len(COLOURS) + 1, dim)
        self.mark = nn.Embedding(len(COLOURS) + 1, dim)
        self.view = nn.Embedding(len(VIEWS) + 1, dim)
        self.slot = nn.Parameter(torch.randn(NUM_TOKENS, dim) * 0.02)
        self.norm = nn.LayerNorm(dim)

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:  # [B, 4] -> [B, 4, D]
        e = torch.stack(
            [self.shape(tokens[:, 0]), self.colour(tokens[:, 1]), self.mark(tokens[:, 2]), self.view(tokens[:, 3])], dim=1
        )
        return self.norm(e + self.slot)


def camera_ray_map(camera: torch.Tensor, size: int) -> torch.Tensor:
    """World-space unit ray directions through the pixel centres [B, 3, size, size], from camera features [B, 6].

    The features are decoded back to cameras and their ``Cameras.rays`` are used. A dropped camera
    (all features 0) gives a zero map.
    """
    _, dirs = cameras_from_features(camera).rays(size)  # [B, H, W, 3]
    present = camera[:, 5].detach().float().cpu().view(-1, 1, 1, 1)
    return (dirs.permute(0, 3, 1, 2) * present).to(camera.device)


def camera_harmonics(camera: torch.Tensor, harmonics: int) -> torch.Tensor:
    """Higher azimuth harmonics of camera features [B, 6]: sin/cos(k·azimuth) for k = 2…harmonics,
    [B, 2 (harmonics − 1)], zero for a dropped camera. A cube or pyramid looks the same every 90° of
    azimuth and a torus every 180°, so how they look is a function of cos 4φ or cos 2φ, which the
    class embedding's small MLP would have to build from sin φ and cos φ."""
    az = torch.atan2(camera[:, 0], camera[:, 1])  # [B]
    k = torch.arange(2, harmonics + 1, device=camera.device, dtype=camera.dtype)  # [K − 1]
    phase = az[:, None] * k[None, :]
    return torch.cat([phase.sin(), phase.cos()], dim=1) * camera[:, 5:6]


class ToyDiffusionModel(nn.Module):
    """Text encoder + UNet: predicts the noise ε̂(x_t, t, text, camera).

    ``patch`` > 1 folds patch×patch pixels into channels before the UNet and unfolds its output
    (pixel unshuffle/shuffle): the same 32×32 images at a quarter of the positions, about half the
    time per training step and per SDS call. ``text_in_time_embedding`` adds the prompt's token
    embeddings to the time embedding beside the camera, so that every ResNet block sees the colour
    and shape, not only the cross-attention at the lowest resolution. ``ray_map`` also gives the
    UNet each pixel's world-space ray direction as 3 more input channels (``camera_ray_map``), so
    that where the camera looks is known per pixel, not only as one global vector.
    ``harmonics`` > 1 adds sin/cos of 2…harmonics times the azimuth to the camera features
    (``camera_harmonics``), after the text in the time embedding's input.
    """

    def __init__(self, unet_config: dict | None = None, patch: int = PATCH, text_in_time_embedding: bool = True, ray_map: bool = False,
                 harmonics: int = 1):
        super().__init__()
        from diffusers import UNet2DConditionModel

        self.unet_config = dict(UNET_CONFIG if unet_config is None else unet_config)
        if ray_map:
            self.unet_config["in_channels"] = 6 * patch * patch
        if harmonics > 1 and unet_config is None:
            self.unet_config["projection_class_embeddings_input_dim"] += 2 * (harmonics - 1)
        self.harmonics = harmonics
        self.patch = patch
        self.text_in_time_embedding = text_in_time_embedding
        self.ray_map = ray_map
        self.text_encoder = ToyTextEncoder()
        self.unet = UNet2DConditionModel(**self.unet_config)

    def architecture(self) -> dict:
        """What a weights file records so that it loads into the same network."""
        arch = {"unet_config": self.unet_config, "patch": self.patch, "text_in_time_embedding": self.text_in_time_embedding}
        return arch | ({"ray_map": True} if self.ray_map else {}) | ({"harmonics": self.harmonics} if self.harmonics > 1 else {})

    def forward(self, x_t: torch.Tensor, t: torch.Tensor, tokens: torch.Tensor, camera: torch.Tensor) -> torch.Tensor:
        """x_t [B, 3, H, W] in model space ([-1, 1] images noised), t [B] int, tokens [B, 4], camera [B, 6] → ε̂ [B, 3, H, W]."""
        text = self.text_encoder(tokens)  # [B, 4, D]
        labels = torch.cat([camera, text.flatten(1)], dim=1) if self.text_in_time_embedding else camera
        if self.harmonics > 1:
            labels = torch.cat([labels, camera_harmonics(camera, self.harmonics)], dim=1)
        if self.ray_map:
            x_t = torch.cat([x_t, camera_ray_map(camera, x_t.shape[-1]).to(x_t.dtype)], dim=1)  # [B, 6, H, W]
        x = F.pixel_unshuffle(x_t, self.patch) if self.patch > 1 else x_t
        eps = self.unet(x, t, encoder_hidden_states=text, class_labels=labels).sample
        return F.pixel_shuffle(eps, self.patch) if self.patch > 1 else eps


def model_from_architecture(meta: dict) -> ToyDiffusionModel:
    """The network a weights file's metadata describes; files without it are the first (legacy) prior."""
    if "patch" not in meta:
        return ToyDiffusionModel(dict(meta.get("unet_config", LEGACY_UNET_CONFIG)), patch=1, text_in_time_embedding=False)
    return ToyDiffusionModel(dict(meta["unet_config"]), patch=int(meta["patch"]), text_in_time_embedding=bool(meta["text_in_time_embedding"]),
                             ray_map=bool(meta.get("ray_map", False)), harmonics=int(meta.get("harmonics", 1)))


def with_harmonics(model: ToyDiffusionModel, harmonics: int) -> ToyDiffusionModel:
    """A copy of a prior with camera harmonics up to ``harmonics`` that predicts exactly what it does:
    the class embedding's weights for the new features start at zero."""
    if model.harmonics == harmonics:
        return model
    if model.harmonics != 1:
        raise ValueError(f"the prior already has camera harmonics up to {model.harmonics}")
    config = dict(model.unet_config)
    config["projection_class_embeddings_input_dim"] += 2 * (harmonics - 1)
    new = ToyDiffusionModel(config, patch=model.patch, text_in_time_embedding=model.text_in_time_embedding, ray_map=model.ray_map,
                            harmonics=harmonics)
    state = model.state_dict()
    w = state["unet.class_embedding.linear_1.weight"]  # [D, inputs]
    state["unet.class_embedding.linear_1.weight"] = torch.cat([w, w.new_zeros(w.shape[0], 2 * (harmonics - 1))], dim=1)
    new.load_state_dict(state)
    return new


def with_ray_map(model: ToyDiffusionModel) -> ToyDiffusionModel:
    """A ray-map copy of a prior that predicts exactly what it does: the new input channels' weights start at zero."""
    if model.ray_map:
        return model
    new = ToyDiffusionModel(dict(model.unet_config), patch=model.patch, text_in_time_embedding=model.text_in_time_embedding, ray_map=True)
    state = model.state_dict()
    w = state["unet.conv_in.weight"]  # [C, 3·p², k, k]
    state["unet.conv_in.weight"] = torch.cat([w, torch.zeros_like(w)], dim=1)
    new.load_state_dict(state)
    return new


def make_scheduler():
    from diffusers import DDPMScheduler

    return DDPMScheduler(**SCHEDULER_CONFIG)


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())
