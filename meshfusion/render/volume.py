"""Volume rendering of a VoxelField (NeRF quadrature, DreamFusion shading) and its regularisers.

One render:
1. rays from ``Cameras.rays(size)``; ray–box intersection with the field's cube; rays
   that miss it cost nothing;
2. ``n_samples`` stratified samples in [t_near, t_far] per ray, each representing its bin
   of width δ = (t_far − t_near) / n_samples (jitter from the passed generator, bin
   centres without one, so a render is deterministic);
3. samples in empty occupancy cells are skipped (σ = 0, never interpolated);
4. early ray termination: while training, the transmittance computed without gradient
   finds where it falls below ``early_stop``, and the samples behind that point are dropped
   from the rest of the render (they hold at most ``early_stop`` of the pixel);
5. weights w_i = T_i − T_{i+1}, T_i = exp(−Σ_{j<i} σ_j δ) (NeRF eq. 3, written as a
   difference of transmittances so that Σ w = 1 − T_end ≤ 1 holds in floating point);
6. albedo and normals are interpolated only at samples with weight > ``min_weight``.

Normals: n = −∇σ/‖∇σ‖ (DreamFusion §3.2) with ∇ by central differences on the density
grid, trilinearly interpolated (``VoxelField.density_gradient_grid``). Why not autograd
of the interpolant: the gradient of a trilinear function is discontinuous across cell
faces (blocky normals) and needs a second backward through grid_sample; the difference
grid costs O(R³) once per render and its interpolation is smooth, and gradient still
flows to the density through it (the shading is a geometry cue, as in DreamFusion).
"""

from __future__ import annotations

import math
from typing import Literal, TypedDict

import torch

from meshfusion.cameras import MEAN_DISTANCE, Cameras
from meshfusion.fields.voxel_field import VoxelField, gather_corners, total_variation, trilinear_corners

Shading = Literal["albedo", "lambertian", "textureless"]
SHADINGS: tuple[str, ...] = ("albedo", "lambertian", "textureless")

# toyworld.md shading: albedo * (AMBIENT + DIFFUSE * max(0, n·l)).
AMBIENT = 0.35
DIFFUSE = 0.65


class RenderOutput(TypedDict, total=False):
    image: torch.Tensor  # [B, H, W, 3] in [0, 1], background composited
    alpha: torch.Tensor  # [B, H, W] accumulated opacity Σ w
    depth: torch.Tensor  # [B, H, W] expected depth Σ w t / Σ w along the ray (0 where empty)
    sample_weights: torch.Tensor  # [K] weights of the shaded samples
    sample_normals: torch.Tensor  # [K, 3] outward unit normals there (when computed)
    sample_cos: torch.Tensor  # [K] n·d there (when normals are computed)
    sample_dirs: torch.Tensor  # [K, 3] unit ray directions there
    sample_pixel: torch.Tensor  # [K] flat pixel index (b·H·W + row·W + col) of each shaded sample
    n_pixels: int
    samples_total: int  # pixels × n_samples
    samples_in_box: int  # samples inside the field's cube
    samples_evaluated: int  # samples kept after empty-space skipping and early termination
    samples_shaded: int  # albedo / normal interpolations
    skipped_fraction: float  # 1 − samples_evaluated / samples_total


def ray_box_intersect(
    origins: torch.Tensor, dirs: torch.Tensor, bound: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Slab test against [-bound, bound]^3: (t_near [N], t_far [N], hit [N] bool).

    origins, dirs: [N, 3]. t_near is clamped at 0 (a ray starting inside starts at its origin).
    """
    d = torch.where(dirs.abs() < 1e-9, torch.full_like(dirs, 1e-9) * torch.where(dirs < 0, -1.0, 1.0), dirs)
    inv = 1.0 / d  # [N, 3]
    t0 = (-bound - origins) * inv
    t1 = (bound - origins) * inv
    t_near = torch.minimum(t0, t1).amax(dim=-1).clamp_min(0.0)  # [N]
    t_far = torch.maximum(t0, t1).amin(dim=-1)  # [N]
    return t_near, t_far, t_far > t_near


def stratified_samples(
    t_near: torch.Tensor, t_far: torch.Tensor, n_samples: int, generator: torch.Generator | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Stratified sample distances (NeRF eq. 2): (t [N, S], δ [N]).

    Sample i lies uniformly in bin [t_near + iδ, t_near + (i+1)δ), δ = (t_far − t_near)/S;
    without a generator, at the bin centre.
    """
    n = t_near.shape[0]
    delta = (t_far - t_near) / n_samples  # [N]
    if generator is None:
        u = torch.full((n, n_samples), 0.5, device=t_near.device)
    else:
        u = torch.rand(n, n_samples, generator=generator, device=generator.device).to(t_near.device)
    i = torch.arange(n_samples, device=t_near.device, dtype=t_near.dtype)
    t = t_near[:, None] + (i[None, :] + u) * delta[:, None]  # [N, S]
    return t, delta


def composite_weights(sigma: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
    """Compositing weights w_i = T_i − T_{i+1} = T_i (1 − exp(−σ_i δ_i)) (NeRF eq. 3), [N, S].

    sigma: [N, S] >= 0; delta: [N] (one bin width per ray) or [N, S].
    """
    tau = sigma * (delta[:, None] if delta.dim() == 1 else delta)  # [N, S] optical depth per sample
    t_incl = torch.exp(-torch.cumsum(tau, dim=1))  # [N, S] transmittance after sample i
    t_excl = torch.cat([torch.ones_like(t_incl[:, :1]), t_incl[:, :-1]], dim=1)  # [N, S] before sample i
    return t_excl - t_incl


def _optical_depth_before(tau: torch.Tensor, idx: torch.Tensor, ray: torch.Tensor, n_rays: int, n_samples: int) -> torch.Tensor:
    """Σ_{j<i} τ_j along each ray for packed samples (τ [K], flat index idx [K] into
    n_rays·n_samples, ray = idx // n_samples, sorted). Dense per-ray cumsum when most samples
    are present, a packed segment sum when few are (whichever touches less memory)."""
    if idx.shape[0] == n_rays * n_samples:  # every sample: idx is 0, 1, 2, ...
        return torch.cumsum(tau.view(n_rays, n_samples), dim=1).view(-1) - tau
    if idx.shape[0] > 0.2 * n_rays * n_samples:
        full = torch.zeros(n_rays * n_samples, device=tau.device, dtype=tau.dtype).index_put((idx,), tau)
        return torch.cumsum(full.view(n_rays, n_samples), dim=1).view(-1).index_select(0, idx) - tau
    return _segment_cumsum(tau, ray, exclusive=True)


def _segment_cumsum(x: torch.Tensor, segment: torch.Tensor, exclusive: bool = False) -> torch.Tensor:
    """Cumulative sum of x [K] restarted at every new value of the sorted ``segment`` [K].

    Summed in float64: one global cumsum minus each segment's starting value, which in
    float32 would lose the small optical depths of late rays against the large total.
    """
    c = torch.cumsum(x.double(), dim=0)
    c_excl = c - x.double()
    first = torch.ones_like(segment, dtype=torch.bool)
    first[1:] = segment[1:] != segment[:-1]
    seg_id = torch.cumsum(first, dim=0) - 1
    base = c_excl[first].index_select(0, seg_id)
    return ((c_excl if exclusive else c) - base).to(x.dtype)


def _subset(mask: torch.Tensor, total: int) -> torch.Tensor | None:
    """The indices [K] where ``mask`` [total] is true, or None when it is true everywhere (checked
    first: ``all`` costs a twentieth of ``nonzero``, and in the first steps of stage 1 every mask is full)."""
    if mask.shape[0] == total and bool(mask.all()):
        return None
    index = mask.nonzero().squeeze(1)
    return None if index.shape[0] == total else index


def render_rays(
    field: VoxelField,
    origins: torch.Tensor,
    dirs: torch.Tensor,
    n_samples: int = 64,
    generator: torch.Generator | None = None,
    shading: Shading = "albedo",
    light_dirs: torch.Tensor | None = None,
    with_normals: bool | None = None,
    skip_empty: bool = True,
    early_stop: float = 1e-4,
    min_weight: float = 1e-5,
) -> dict:
    """Render N rays: colour [N, 3] (no background), alpha [N], depth [N] plus per-sample data.

    origins, dirs: [N, 3] world, dirs unit length. light_dirs: [N, 3] unit vectors towards the
    light (lambertian / textureless; default: towards the ray origin). with_normals: also
    interpolate normals in "albedo" mode (the orientation loss needs them; default: only
    when the shading does). early_stop: transmittance below which the remaining samples are
    dropped from the rest of the render (0 disables; only used when gradients are on).
    min_weight: samples with a smaller weight are not shaded.
    """
    if shading not in SHADINGS:
        raise ValueError(f"shading must be one of {SHADINGS}, got {shading!r}")
    need_normals = shading != "albedo" if with_normals is None else (with_normals or shading != "albedo")
    device = field.density.device
    origins, dirs = origins.to(device), dirs.to(device)
    n_rays, s = origins.shape[0], n_samples
    bound = field.bound

    t_near, t_far, hit = ray_box_intersect(origins, dirs, bound)
    ray_idx = hit.nonzero().squeeze(1)  # [Nh] rays that cross the cube
    nh = ray_idx.shape[0]
    t, delta = stratified_samples(t_near[ray_idx], t_far[ray_idx], s, generator)  # [Nh, S], [Nh]
    # Sample positions in cell units u ∈ [0, n]^3 (n = R − 1 cells per axis): the occupancy
    # lookup is a floor, and u is also the grid's vertex unit of the trilinear corners.
    n = field.resolution - 1
    to_cell = 0.5 * n / bound
    o_c = (origins.index_select(0, ray_idx) + bound) * to_cell  # [Nh, 3]
    d_c = dirs.index_select(0, ray_idx) * to_cell
    # One [Nh, S] tensor per axis: broadcasting a per-ray column is fast, a trailing dim of 3 is not.
    ux, uy, uz = (torch.addcmul(o_c[:, a : a + 1], t, d_c[:, a : a + 1]) for a in range(3))  # [Nh, S] each

    # Everything below is packed: one entry per sample that is evaluated, ordered by ray.
    # A subset that turns out to be every sample is not copied (``_subset`` gives None): the
    # first steps of stage 1 render a fog in which no sample is skipped.
    idx = _subset(field.occupied_cells_xyz(ux, uy, uz).view(-1), nh * s) if skip_empty else None  # [K0] into Nh·S
    if idx is None:
        idx = torch.arange(nh * s, device=device)
        points = (ux.reshape(-1), uy.reshape(-1), uz.reshape(-1))
    else:
        points = tuple(c.view(-1).index_select(0, idx) for c in (ux, uy, uz))
    # The 8 grid vertices around each sample and their weights, found once and shared by the
    # density, albedo and normal lookups.
    corners = trilinear_corners(*points, field.density.shape[2:])  # [8, K0]
    grad_on = torch.is_grad_enabled() and field.density.requires_grad
    sigma = field.activate(gather_corners(field.density, corners)[0])  # [K0]
    evaluated = None  # [K] the samples kept of the K0, when early termination drops some
    early_stop_ran = early_stop > 0 and grad_on and idx.numel() > 0
    if early_stop_ran:
        # Drop the samples behind the point where the transmittance < early_stop.
        with torch.no_grad():
            ray0 = torch.div(idx, s, rounding_mode="floor")
            before0 = _optical_depth_before(sigma * delta.index_select(0, ray0), idx, ray0, nh, s)
            evaluated = _subset(before0 < -math.log(early_stop), idx.shape[0])
        if evaluated is not None:
            idx, sigma = idx.index_select(0, evaluated), sigma.index_select(0, evaluated)

    ray_k = ray0 if early_stop_ran and evaluated is None else torch.div(idx, s, rounding_mode="floor")  # [K] hit-ray of each sample
    tau = sigma * delta.index_select(0, ray_k)  # [K] optical depth of each sample
    before = _optical_depth_before(tau, idx, ray_k, nh, s)  # [K] optical depth in front of each sample
    w_k = torch.exp(-before) - torch.exp(-(before + tau))  # [K] NeRF eq. 3 as T_i − T_{i+1}
    alpha_h = torch.zeros(nh, device=device, dtype=w_k.dtype).index_add(0, ray_k, w_k)  # [Nh]
    t_k = t.view(-1) if idx.shape[0] == nh * s else t.view(-1).index_select(0, idx)
    depth_h = torch.zeros(nh, device=device, dtype=w_k.dtype).index_add(0, ray_k, w_k * t_k) / alpha_h.clamp_min(1e-6)

    # Shade only the samples that matter. Per-sample vectors are kept channel-first ([3, K2]):
    # reductions over a trailing dimension of 3 are several times slower on CPU.
    keep = _subset(w_k.detach() > min_weight, w_k.shape[0])  # [K2] of the K, or None for all
    if keep is None:
        sidx, w_s, ray_of_s = idx, w_k, ray_k
        shade_corners = corners if evaluated is None else corners.select(evaluated)
    else:
        sidx = idx.index_select(0, keep)  # [K2]
        w_s = w_k.index_select(0, keep)  # [K2]
        ray_of_s = ray_k.index_select(0, keep)  # [K2] index into the Nh hit rays
        shade_corners = corners.select(keep if evaluated is None else evaluated.index_select(0, keep))
    grids = []
    if shading != "textureless":
        grids.append(field.albedo)
    if need_normals:
        grids.append(field.density_gradient_grid())
    grid = torch.cat(grids, dim=1) if len(grids) > 1 else grids[0]
    feats = gather_corners(grid, shade_corners)  # [C, K2]
    out: dict = {}
    if shading == "textureless":
        albedo = torch.ones(3, sidx.shape[0], device=device)
        grad = feats
    else:
        albedo = torch.sigmoid(feats[:3])  # [3, K2]
        grad = feats[3:6] if need_normals else None
    dirs_t = dirs.index_select(0, ray_idx).t().contiguous()  # [3, Nh]
    d_s = dirs_t.index_select(1, ray_of_s)  # [3, K2]
    if grad is not None:
        inv_len = torch.rsqrt((grad[0] * grad[0] + grad[1] * grad[1] + grad[2] * grad[2]).clamp_min(1e-16))  # [K2]
        normals = -grad * inv_len  # [3, K2] outward (DreamFusion §3.2)
        out["sample_normals"] = normals.t()  # [K2, 3] view
        out["sample_cos"] = (normals * d_s).sum(0)  # [K2] n·d
    if shading == "albedo":
        colour = albedo
    else:
        l_t = (-dirs_t if light_dirs is None else light_dirs.to(device).index_select(0, ray_idx).t())  # [3, Nh]
        l_s = l_t.index_select(1, ray_of_s)  # [3, K2]
        colour = albedo * (AMBIENT + DIFFUSE * (normals * l_s).sum(0).clamp_min(0.0))  # [3, K2]
    rgb_h = torch.zeros(3, nh, device=device, dtype=colour.dtype).index_add(1, ray_of_s, colour * w_s).t()  # [Nh, 3]

    def to_all(x_h: torch.Tensor) -> torch.Tensor:
        full = torch.zeros((n_rays,) + x_h.shape[1:], device=device, dtype=x_h.dtype)
        return full.index_put((ray_idx,), x_h)

    out.update(
        rgb=to_all(rgb_h),  # [N, 3]
        alpha=to_all(alpha_h),  # [N]
        depth=to_all(depth_h),  # [N]
        sample_weights=w_s,
        sample_dirs=d_s.t(),
        sample_ray=ray_idx[ray_of_s],
        samples_total=n_rays * s,
        samples_in_box=nh * s,
        samples_evaluated=int(idx.shape[0]),
        samples_shaded=int(sidx.shape[0]),
    )
    return out


def render(
    field: VoxelField,
    cameras: Cameras,
    size: int,
    n_samples: int = 64,
    generator: torch.Generator | None = None,
    shading: Shading = "albedo",
    light_dirs: torch.Tensor | None = None,
    background: torch.Tensor | float | None = None,
    with_normals: bool | None = None,
    skip_empty: bool = True,
    early_stop: float = 1e-4,
    min_weight: float = 1e-5,
) -> RenderOutput:
    """Render B square views of ``size`` pixels.

    light_dirs: [B, 3] unit directions towards the light (``meshfusion.cameras.light_directions``);
    default: towards each camera. background: a grey level per image [B] (or one float)
    composited behind; None leaves the image premultiplied (black behind).
    See ``render_rays`` for the other arguments.
    """
    origins, dirs = cameras.rays(size)  # [B, H, W, 3]
    b = len(cameras)
    device = field.density.device
    light = None
    if light_dirs is not None:
        light = light_dirs.to(device)[:, None, :].expand(b, size * size, 3).reshape(-1, 3)
    r = render_rays(
        field,
        origins.reshape(-1, 3),
        dirs.reshape(-1, 3),
        n_samples=n_samples,
        generator=generator,
        shading=shading,
        light_dirs=light,
        with_normals=with_normals,
        skip_empty=skip_empty,
        early_stop=early_stop,
        min_weight=min_weight,
    )
    alpha = r["alpha"].view(b, size, size)
    image = r["rgb"].view(b, size, size, 3)
    if background is not None:
        bg = torch.as_tensor(background, dtype=image.dtype, device=device).reshape(-1)
        bg = bg.expand(b) if bg.numel() == 1 else bg
        image = image + (1.0 - alpha)[..., None] * bg[:, None, None, None]
    out: RenderOutput = {
        "image": image.clamp(0.0, 1.0),
        "alpha": alpha,
        "depth": r["depth"].view(b, size, size),
        "sample_weights": r["sample_weights"],
        "sample_dirs": r["sample_dirs"],
        "sample_pixel": r["sample_ray"],
        "n_pixels": b * size * size,
        "samples_total": r["samples_total"],
        "samples_in_box": r["samples_in_box"],
        "samples_evaluated": r["samples_evaluated"],
        "samples_shaded": r["samples_shaded"],
        "skipped_fraction": 1.0 - r["samples_evaluated"] / max(r["samples_total"], 1),
    }
    if "sample_normals" in r:
        out["sample_normals"] = r["sample_normals"]
        out["sample_cos"] = r["sample_cos"]
    return out


# ---------------------------------------------------------------------- regularisers


def opacity_loss(alpha: torch.Tensor) -> torch.Tensor:
    """Opacity sparsity: mean √(α² + 0.01), an L1 penalty on α made smooth at 0 (as in threestudio's DreamFusion)."""
    return (alpha.square() + 0.01).sqrt().mean()


def frame_fill_excess_loss(alpha: torch.Tensor, distance: torch.Tensor, max_fill: float,
                           reference_distance: float = MEAN_DISTANCE) -> torch.Tensor:
    """How far the batch's mean silhouette area exceeds ``max_fill``: relu(mean_b c_b − max), 0 below it.

    alpha: [B, H, W] accumulated alpha; distance: [B] camera distances. c_b is the mean α of
    view b scaled by (distance_b / reference_distance)², so it reads as the frame fill the object
    would have from the reference distance (an object's image area falls as 1/distance²).
    Unlike the opacity penalty it costs nothing for objects below the cap, so it bounds an
    object's size without eroding thin parts.
    """
    fill = alpha.flatten(1).mean(1) * (distance.to(alpha) / reference_distance).square()  # [B]
    return torch.relu(fill.mean() - max_fill)


def entropy_loss(alpha: torch.Tensor, eps: float = 1e-3) -> torch.Tensor:
    """Binary entropy of the accumulated alpha, mean over pixels: pushes α towards 0 or 1."""
    a = alpha.clamp(eps, 1.0 - eps)
    return -(a * torch.log(a) + (1.0 - a) * torch.log1p(-a)).mean()


def orientation_loss(out: RenderOutput, detach_weights: bool = True) -> torch.Tensor:
    """DreamFusion's orientation loss (Ref-NeRF eq. 12): Σ_i w_i max(0, n_i · d)², mean over pixels.

    d is the ray direction (camera → scene), so a normal facing the camera has n·d < 0 and
    costs nothing; normals facing away from the camera are penalised. The weights are
    detached by default, as threestudio's DreamFusion does, so the loss moves the normals
    rather than hiding them by lowering the weights. Needs a render with normals
    (``with_normals=True`` or a shaded mode).
    """
    if "sample_normals" not in out:
        raise ValueError("orientation_loss needs normals: render with with_normals=True or a shaded mode")
    w = out["sample_weights"].detach() if detach_weights else out["sample_weights"]
    nd = out["sample_cos"].clamp_min(0.0)  # [K] n·d of each shaded sample
    return (w * nd.square()).sum() / out["n_pixels"]


def density_tv_loss(field: VoxelField) -> torch.Tensor:
    """Total variation of the raw density grid (mean squared neighbour difference; DVGO, Plenoxels)."""
    return total_variation(field.density)


__all__ = [
    "RenderOutput",
    "Shading",
    "SHADINGS",
    "ray_box_intersect",
    "stratified_samples",
    "composite_weights",
    "render_rays",
    "render",
    "opacity_loss",
    "entropy_loss",
    "orientation_loss",
    "density_tv_loss",
]
