"""A coarse coloured mesh from a VoxelField by marching cubes (stage 1's artifact for stage 2).

Threshold rule (``extraction_level``, default ``rule="silhouette"``): the density level σ*
whose level set {σ ≥ σ*} has the same silhouettes as the rendered object. A pixel lies
inside the silhouette of {σ ≥ L} exactly when the largest σ along its ray is ≥ L, and
inside the rendered object when its accumulated alpha is ≥ 0.5; the IoU of the two masks
is measured over 12 views spanning the training cameras (toyworld.md draws elevations from
−10° to 80°; the views sit at −10°, 15° and 75°, all round), and σ* is the lowest level whose
IoU is within ``SILHOUETTE_IOU_TOLERANCE`` (1 %) of the best. Why the silhouettes: the prior
only ever judged the field through its renders, so the mesh should look like them; a level
fixed in advance cannot know how soft the field's edges are (a soft edge renders opaque well
outside any one-step level because grazing rays cross a lot of thin fog; measured in
tests/test_fields.py). Why the lowest level near the best: near its maximum the IoU hardly
changes with the level (a ring of pixels), and a silhouette is drawn by an object's outline
only; the levels it cannot tell apart differ inside the outline, where SDS often leaves the
sides fainter than the edges (a pyramid's sides, lower than its edges, left holes and handles
at the old choice, the middle of the best levels). On the default preset's stage-1 fields of
the 42 plain prompts the lowest level within 1 % gave a mean Chamfer-L1 of 0.0212, the middle
0.0230 (docs/stage1_experiments.md).

Fallback (``rule="step"``, and when no pixel renders opaque): σ* = ln 2 / δ, the density
at which one render step of length δ has opacity 0.5, δ = 2·bound / n_samples (the bin
width of a ray through the middle of the cube). This level is clamped into the field's
actual range, [min + 0.1 %, min + 95 %] of the span of σ over the grid's vertices, so the
iso-surface exists (the upper end matters: a faint field that never reaches ln 2 / δ). The
silhouette level needs no clamp: it is one of the densities sampled inside the field. (It was
clamped too until the thirtieth session, and a field with a few very dense vertices, a
span of 76,000, had its level raised from 10 to 76 by the clamp's lower end.)

Output frame: toyworld.md (y up, front +z, world units). Faces are wound counter-clockwise
seen from outside (outward normals, positive signed volume). Vertex colours are the albedo
half a voxel inside the surface, where the colour the renderer composited lives (the albedo
just outside the surface is never seen and is whatever the optimiser left there).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
import torch.nn.functional as F

from meshfusion.cameras import Cameras
from meshfusion.fields.voxel_field import VoxelField


@dataclass
class CoarseMesh:
    vertices: np.ndarray  # [N, 3] float32, world (x, y, z)
    faces: np.ndarray  # [M, 3] int64, counter-clockwise from outside
    colours: np.ndarray  # [N, 3] float32 albedo in [0, 1]
    level: float  # the density threshold σ* that was used


LevelRule = Literal["silhouette", "step"]

SILHOUETTE_IOU_TOLERANCE = 0.01
"""The silhouette level is the lowest whose mask IoU is within this of the best level's."""


def _clamp_to_range(field: VoxelField, level: float) -> float:
    with torch.no_grad():
        sigma = field.density_grid()
    lo, hi = float(sigma.min()), float(sigma.max())
    if hi <= lo:
        return level
    return float(min(max(level, lo + 0.001 * (hi - lo)), lo + 0.95 * (hi - lo)))


def step_level(field: VoxelField, n_samples: int = 64) -> float:
    """ln 2 / δ with δ = 2·bound / n_samples: one render step of this density has opacity 0.5."""
    return math.log(2.0) / (2.0 * field.bound / n_samples)


def level_cameras() -> Cameras:
    """12 views over the training range: 8 azimuths at 15°, two at 75°, two at −10°."""
    az = [0.0, 45.0, 90.0, 135.0, 180.0, 225.0, 270.0, 315.0, 30.0, 210.0, 60.0, 240.0]
    el = [15.0] * 8 + [75.0, 75.0, -10.0, -10.0]
    return Cameras.from_lists(az, el, [2.3] * 12)


@torch.no_grad()
def silhouette_level(
    field: VoxelField, n_samples: int = 64, size: int = 64, cameras: Cameras | None = None,
    tolerance: float = SILHOUETTE_IOU_TOLERANCE,
) -> float | None:
    """The lowest level whose silhouettes match the rendered alpha ≥ 0.5 masks within ``tolerance``
    of the best level's IoU (None: nothing renders opaque)."""
    from meshfusion.render.volume import composite_weights, ray_box_intersect, stratified_samples

    cams = cameras or level_cameras()
    o, d = cams.rays(size)
    device = field.density.device
    o, d = o.reshape(-1, 3).to(device), d.reshape(-1, 3).to(device)  # [N, 3]
    t0, t1, hit = ray_box_intersect(o, d, field.bound)
    idx = hit.nonzero().squeeze(1)
    t, delta = stratified_samples(t0[idx], t1[idx], n_samples)  # bin centres: [Nh, S], [Nh]
    sigma = torch.empty_like(t)
    for c in range(0, idx.shape[0], 4096):  # chunks keep the [rays, S, 3] positions small
        sl = slice(c, c + 4096)
        x = o[idx[sl], None, :] + t[sl, :, None] * d[idx[sl], None, :]
        sigma[sl] = field.density_at(x)
    alpha = composite_weights(sigma, delta).sum(1)  # [Nh]
    peak = sigma.amax(1)  # [Nh] largest σ along each ray
    mask = alpha >= 0.5
    if not bool(mask.any()):
        return None
    # Rays that miss the cube see neither; they cannot change the IoU and are left out.
    lo = max(float(sigma.min()), 1e-6)
    hi = float(sigma.max())
    levels = torch.logspace(math.log10(lo), math.log10(hi), 256, device=device)  # [L]
    inside = peak[None, :] >= levels[:, None]  # [L, Nh]
    inter = (inside & mask[None]).sum(1).float()
    union = (inside | mask[None]).sum(1).float()
    iou = inter / union.clamp_min(1)
    return float(levels[iou >= iou.max() - tolerance].min())


def extraction_level(field: VoxelField, n_samples: int = 64, rule: LevelRule = "silhouette") -> float:
    """The density threshold for ``extract_mesh`` (see the module docstring for the rule)."""
    level = silhouette_level(field, n_samples) if rule == "silhouette" else None
    if level is None:
        return _clamp_to_range(field, step_level(field, n_samples))
    return level


@torch.no_grad()
def extract_mesh(
    field: VoxelField,
    level: float | None = None,
    n_samples: int = 64,
    resolution: int | None = None,
    rule: LevelRule = "silhouette",
) -> CoarseMesh:
    """Marching cubes of σ at ``level`` (default: ``extraction_level(field, n_samples, rule)``).

    resolution: vertices per axis at which σ is resampled (trilinearly, as the renderer
    reads it) before marching cubes; default 2·(R − 1) + 1, i.e. each voxel split in 8.
    """
    from skimage.measure import marching_cubes  # lazy: scikit-image is slow to import

    if level is None:
        level = extraction_level(field, n_samples, rule)
    r = resolution or 2 * (field.resolution - 1) + 1
    raw = F.interpolate(field.density.detach(), size=(r, r, r), mode="trilinear", align_corners=True)
    sigma = field.activate(raw)[0, 0].float().cpu().numpy()  # [r, r, r] indexed [z, y, x]
    # A border of empty space closes the surface where the object touches the cube.
    vol = np.pad(sigma, 1, mode="constant", constant_values=0.0)
    if not (vol.min() < level < vol.max()):
        empty = np.zeros((0, 3), np.float32)
        return CoarseMesh(empty, np.zeros((0, 3), np.int64), empty.copy(), float(level))
    spacing = 2.0 * field.bound / (r - 1)
    verts_zyx, faces, _, _ = marching_cubes(vol, level=level, spacing=(spacing,) * 3, gradient_direction="descent")
    verts = (verts_zyx[:, ::-1] - spacing - field.bound).astype(np.float32)  # [N, 3] (x, y, z); undo the pad
    faces = faces.astype(np.int64)
    # Swapping the z and x axes mirrors the mesh, which flips the winding; fix it by the
    # sign of the enclosed volume rather than by reasoning about skimage's convention.
    if _signed_volume(verts, faces) < 0:
        faces = faces[:, ::-1].copy()

    # Colours half a voxel inside: along −n, n = −∇σ/‖∇σ‖ outward.
    x = torch.from_numpy(verts).to(field.density.device)
    n = field.normals_at(x)  # [N, 3]
    inside = x - 0.5 * field.voxel_size * n
    colours = field.albedo_at(inside).float().cpu().numpy().astype(np.float32)
    return CoarseMesh(verts, np.ascontiguousarray(faces), colours, float(level))


def _signed_volume(verts: np.ndarray, faces: np.ndarray) -> float:
    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


__all__ = ["CoarseMesh", "LevelRule", "SILHOUETTE_IOU_TOLERANCE", "extraction_level", "silhouette_level", "step_level", "level_cameras", "extract_mesh"]
