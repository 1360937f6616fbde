"""Stage 1's artifact on disk: the trained voxel field (safetensors) + its extraction level and stats (JSON header)."""

from __future__ import annotations

from pathlib import Path

from meshfusion.checkpoint import load_checkpoint, save_checkpoint
from meshfusion.fields.voxel_field import VoxelField, VoxelFieldConfig

FIELD_FILE = "field.safetensors"


def save_field(path: Path, field: VoxelField, level: float, stats: dict) -> None:
    meta = {"kind": "meshfusion-stage1-field", "bound": field.bound, "resolution": field.resolution,
            "density_activation": field.config.density_activation, "density_shift": field.config.density_shift,
            "occupancy_threshold": field.config.occupancy_threshold, "level": level, "stats": stats}
    save_checkpoint(path, {k: v for k, v in field.state_dict().items()}, meta)


def load_field(path: Path, device: str = "cpu") -> tuple[VoxelField, dict]:
    """The field and its metadata (``level``: the density threshold of stage 1's mesh)."""
    tensors, meta = load_checkpoint(path)
    cfg = VoxelFieldConfig(resolution=meta["resolution"], bound=meta["bound"], density_activation=meta["density_activation"],
                           density_shift=meta["density_shift"], blob_density=0.0, occupancy_threshold=meta["occupancy_threshold"])
    field = VoxelField(cfg, device=device)
    field.load_state_dict({k: v.to(device) for k, v in tensors.items()}, strict=True)
    return field, meta
