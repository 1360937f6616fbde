"""A dense voxel density + albedo field with an occupancy grid (stage 1, pure torch).

Representation (DVGO, Sun et al. 2022, "post-activation" interpolation):
- ``density``: raw density values on an R×R×R grid of vertices spanning [-bound, bound]^3.
  σ(x) = act(trilinear(raw)(x) + shift), act = exp (default) or softplus. Interpolating
  *before* the activation lets one voxel hold a sharp surface (DVGO §4.1).
- ``albedo``: albedo logits on the same grid; albedo(x) = sigmoid(trilinear(logits)(x)).
  (An albedo grid rather than an MLP head: measured on this project, 32³ density and
  colour grids beat 64³ and an MLP costs more per sample than a trilinear lookup.)

Storage layout: ``density[0, 0, k, j, i]`` is the vertex at world
``(x_i, y_j, z_k)``, ``x_i = -bound + 2·bound·i/(R-1)``; this is exactly the layout that
``torch.nn.functional.grid_sample`` expects for a [1, C, D, H, W] input with
``align_corners=True`` and sample coordinates ``(x, y, z) / bound``. World frame as
toyworld.md: y up, front +z.

Occupancy grid: one bit per *cell* ((R-1)^3 cells, a cell spans 2×2×2 vertices). A cell
is occupied when the largest density inside it is >= ``occupancy_threshold``. Because
trilinear interpolation inside a cell never exceeds its largest corner value and the
activation is monotone, that largest density is exactly ``act(max of the 8 corner raws +
shift)``: the test is conservative, skipping a cell only drops samples whose density is
below the threshold. A sample in an occupied cell pushes gradient into all 8 corners,
including corners shared with empty neighbours, so an object can grow by a cell per
occupancy update.

Growing (``upsample``): the new grid is the trilinear resampling of the old one. When
``new_res - 1`` is a multiple of ``res - 1`` (17 → 33 → 65) the field is reproduced
exactly, because a trilinear function on a cell is trilinear on each of its sub-cells.
``upsample`` replaces the ``density`` and ``albedo`` Parameters with new tensors: an
optimiser built before growing still points at the old ones. **After upsampling, build
a new optimiser over ``field.parameters()``** (Adam moments are per-element and shaped
like the old grid; restarting them is what DVGO and Plenoxels do at each growth step).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Literal, NamedTuple

import torch
import torch.nn.functional as F

DensityActivation = Literal["exp", "softplus"]

# exp(raw) is clamped to exp(EXP_MAX) so one bad step cannot overflow to inf.
EXP_MAX = 15.0


@dataclass
class VoxelFieldConfig:
    resolution: int = 33
    """Grid vertices per axis (R). Use 2^k + 1 (17, 33, 65) so that growing ×2 is exact."""
    bound: float = 0.75
    """The field covers [-bound, bound]^3 in world units (toy objects fit in [-0.5, 0.5]^3)."""
    density_activation: DensityActivation = "exp"
    """σ = exp(raw + shift) (Adam steps change σ by a fixed ratio) or softplus(raw + shift)."""
    density_shift: float = 0.0
    """Added to the interpolated raw density before the activation."""
    blob_density: float = 10.0
    """DreamFusion's initial density blob: raw += blob_density · (1 − ‖x‖ / blob_radius) (0 = none).
    With exp and the defaults: σ = e^10 at the centre, the rendered edge near ‖x‖ = 0.4, σ = 1 at 0.6."""
    blob_radius: float = 0.6
    """Radius scale of the initial blob, world units."""
    occupancy_threshold: float = 0.02
    """Cells whose largest density σ is below this are empty and their samples are skipped.
    At a render step of 0.023 (64 samples over the box) that is an opacity of 5e-4 per sample;
    a ray loses at most 1 − exp(−threshold · (length of its path through empty cells))."""


def _inverse_activation(sigma: torch.Tensor, activation: DensityActivation) -> torch.Tensor:
    sigma = sigma.clamp_min(1e-12)
    if activation == "exp":
        return torch.log(sigma)
    # softplus^-1(s) = log(expm1(s)), written stably for large s.
    return sigma + torch.log(-torch.expm1(-sigma))


class _TruncExp(torch.autograd.Function):
    """exp(min(x, EXP_MAX)) whose gradient is exp(min(x, EXP_MAX)) everywhere (never 0), so a
    saturated voxel can still be pulled down (stable-dreamfusion's trunc_exp, made finite forward too)."""

    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        y = torch.exp(x.clamp(max=EXP_MAX))
        ctx.save_for_backward(y)
        return y

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        (y,) = ctx.saved_tensors
        return grad * y


class _GatherCorners(torch.autograd.Function):
    """out [C, K] = Σ_k table[:, index[k]] · weight[k] over the 8 cell corners, from table [C, N],
    index [8, K] and weight [8, K] (constants); the backward is 8 index_adds into the table.
    The forward gathers with ``torch.gather`` over the index broadcast to [C, K]: on a CPU that is
    1.4–1.8× faster than ``index_select`` along dim 1 (the thirty-eighth session, 262k points)."""

    @staticmethod
    def forward(ctx, table: torch.Tensor, index: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        c = table.shape[0]
        out = torch.gather(table, 1, index[0].expand(c, -1)) * weight[0]
        for k in range(1, 8):
            out.addcmul_(torch.gather(table, 1, index[k].expand(c, -1)), weight[k])
        ctx.save_for_backward(index, weight)
        ctx.table_size = table.shape[1]
        return out

    @staticmethod
    def backward(ctx, grad: torch.Tensor):  # type: ignore[override]
        index, weight = ctx.saved_tensors
        g_table = grad.new_zeros(grad.shape[0], ctx.table_size)
        for k in range(8):
            g_table.index_add_(1, index[k], grad * weight[k])
        return g_table, None, None


class TrilinearCorners(NamedTuple):
    """The 8 grid vertices around each of K points and their trilinear weights (constants)."""

    index: torch.Tensor  # [8, K] int64 flat vertex index into a [D, H, W] grid ([z, y, x] storage)
    weight: torch.Tensor  # [8, K] trilinear weights, summing to 1 over the 8

    def select(self, keep: torch.Tensor) -> "TrilinearCorners":
        """The corners of the points ``keep`` [K'] (indices into K)."""
        return TrilinearCorners(self.index.index_select(1, keep), self.weight.index_select(1, keep))


def trilinear_corners(ux: torch.Tensor, uy: torch.Tensor, uz: torch.Tensor, dims: tuple[int, int, int]) -> TrilinearCorners:
    """Corners of the points (ux, uy, uz) [K] each, in vertex units (x in [0, W − 1] etc.), of a
    grid of ``dims`` = (D, H, W) vertices. Points outside are clamped to the border (as
    ``grid_sample``'s ``padding_mode="border"``); a point on a top face stays in the last cell.
    Computed once per render and shared by every grid looked up at the same points."""
    d, h, w = dims
    with torch.no_grad():
        frac, low = [], []
        for u, size in ((ux, w), (uy, h), (uz, d)):
            f = u.clamp(0.0, size - 1)  # a new tensor, so the in-place steps below leave u alone
            i0 = f.floor().clamp_(max=max(size - 2, 0))  # the cell's low corner
            frac.append(f.sub_(i0))
            low.append(i0)
        if d * h * w <= 2**24:  # every flat index is exact in float32: one conversion instead of three
            base = low[2].mul_(h).add_(low[1]).mul_(w).add_(low[0]).long()  # [K] flat index of the low corner
        else:
            lx, ly, lz = (i.long() for i in low)
            base = lx + w * (ly + h * lz)
        offsets = torch.tensor([dx + w * (dy + h * dz) for dz in (0, 1) for dy in (0, 1) for dx in (0, 1)],
                               dtype=torch.long, device=base.device)
        index = base[None, :] + offsets[:, None]  # [8, K]
        fx, fy, fz = frac
        wx, wy, wz = (torch.stack([1.0 - f, f]) for f in (fx, fy, fz))  # [2, K] each
        weight = (wz[:, None, :] * wy[None, :, :]).view(4, 1, -1).mul(wx[None]).view(8, -1)  # [8, K], order (dz, dy, dx)
    return TrilinearCorners(index, weight)


def gather_corners(grid: torch.Tensor, corners: TrilinearCorners) -> torch.Tensor:
    """Trilinear lookup of grid [1, C, D, H, W] at the points of ``corners`` -> [C, K],
    differentiable with respect to the grid (its backward is about twice as fast as
    ``grid_sample``'s on a CPU)."""
    return _GatherCorners.apply(grid.reshape(grid.shape[1], -1), corners.index, corners.weight)


def trilinear_gather(grid: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
    """grid [1, C, D, H, W] at normalised points g [K, 3] (x, y, z in [-1, 1]) -> [C, K]: the same as
    ``grid_sample(mode="bilinear", padding_mode="border", align_corners=True)``, differentiable with
    respect to the grid only (sample points are constants)."""
    d, h, w = grid.shape[2:]
    with torch.no_grad():
        size = torch.tensor([w, h, d], dtype=g.dtype, device=g.device)
        p = (g.clamp(-1, 1) + 1) * (0.5 * (size - 1))  # [K, 3] in vertex units
    return gather_corners(grid, trilinear_corners(p[:, 0], p[:, 1], p[:, 2], (d, h, w)))


def density_activation(raw: torch.Tensor, activation: DensityActivation) -> torch.Tensor:
    """σ from raw (already shifted) densities: exp (saturating at exp(EXP_MAX)) or softplus."""
    if activation == "exp":
        return _TruncExp.apply(raw)
    return F.softplus(raw)


class VoxelField(torch.nn.Module):
    """Density + albedo voxel grids over [-bound, bound]^3 with an occupancy grid."""

    density: torch.nn.Parameter  # [1, 1, R, R, R] raw density
    albedo: torch.nn.Parameter  # [1, 3, R, R, R] albedo logits
    occupancy: torch.Tensor  # bool, indexed [z, y, x]

    def __init__(self, config: VoxelFieldConfig | None = None, device: torch.device | str | None = None):
        super().__init__()
        self.config = config or VoxelFieldConfig()
        r = self.config.resolution
        if r < 2:
            raise ValueError(f"resolution must be at least 2, got {r}")
        self.density = torch.nn.Parameter(torch.zeros(1, 1, r, r, r, device=device))
        self.albedo = torch.nn.Parameter(torch.zeros(1, 3, r, r, r, device=device))
        self.register_buffer("occupancy", torch.ones(r - 1, r - 1, r - 1, dtype=torch.bool, device=device))
        if self.config.blob_density != 0.0:
            self.add_density_blob_(self.config.blob_density, self.config.blob_radius)
        self.update_occupancy()

    # ------------------------------------------------------------------ geometry
    @property
    def resolution(self) -> int:
        return self.density.shape[-1]

    @property
    def bound(self) -> float:
        return self.config.bound

    @property
    def voxel_size(self) -> float:
        """Distance between neighbouring grid vertices, world units."""
        return 2.0 * self.bound / (self.resolution - 1)

    def vertex_positions(self, resolution: int | None = None) -> torch.Tensor:
        """World positions of the grid vertices, [R, R, R, 3] indexed [z, y, x], holding (x, y, z)."""
        r = resolution or self.resolution
        lin = torch.linspace(-self.bound, self.bound, r, device=self.density.device)
        z, y, x = torch.meshgrid(lin, lin, lin, indexing="ij")
        return torch.stack([x, y, z], dim=-1)

    # ------------------------------------------------------------------ queries
    def _sample(self, grid: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """Trilinear lookup of a [1, C, R, R, R] grid at world points x [..., 3] -> [..., C]."""
        shape = x.shape[:-1]
        g = (x / self.bound).reshape(1, 1, 1, -1, 3)
        out = F.grid_sample(grid, g, mode="bilinear", padding_mode="border", align_corners=True)  # [1, C, 1, 1, K]
        return out.reshape(grid.shape[1], -1).t().reshape(*shape, grid.shape[1])

    def activate(self, raw: torch.Tensor) -> torch.Tensor:
        """σ from interpolated raw density (adds the shift, applies the activation)."""
        return density_activation(raw + self.config.density_shift, self.config.density_activation)

    def density_at(self, x: torch.Tensor) -> torch.Tensor:
        """σ at world points x [..., 3] -> [...]. Points outside the box read the border."""
        return self.activate(self._sample(self.density, x)[..., 0])

    def albedo_at(self, x: torch.Tensor) -> torch.Tensor:
        """Albedo in [0, 1] at world points x [..., 3] -> [..., 3]."""
        return torch.sigmoid(self._sample(self.albedo, x))

    def density_grid(self) -> torch.Tensor:
        """σ at the grid vertices, [R, R, R] indexed [z, y, x]."""
        return self.activate(self.density[0, 0])

    def density_gradient_grid(self) -> torch.Tensor:
        """Central differences of the raw density at the vertices, [1, 3, R, R, R] holding (d/dx, d/dy, d/dz).

        Normals are -∇σ/‖∇σ‖ (DreamFusion §3.2). The activation is monotone, so ∇σ and
        ∇raw point the same way and the raw grid (well scaled even where σ ≈ 0) is used.
        One-sided differences at the faces of the box.
        """
        d = self.density[0, 0]  # [R, R, R] (z, y, x)
        h = self.voxel_size
        gx = torch.gradient(d, spacing=h, dim=2, edge_order=1)[0]
        gy = torch.gradient(d, spacing=h, dim=1, edge_order=1)[0]
        gz = torch.gradient(d, spacing=h, dim=0, edge_order=1)[0]
        return torch.stack([gx, gy, gz], dim=0)[None]

    def normals_at(self, x: torch.Tensor) -> torch.Tensor:
        """Outward unit normals -∇σ/‖∇σ‖ at world points x [..., 3] -> [..., 3]."""
        g = self._sample(self.density_gradient_grid(), x)
        return -g / g.norm(dim=-1, keepdim=True).clamp_min(1e-8)

    # ------------------------------------------------------------------ editing
    @torch.no_grad()
    def add_density_blob_(self, strength: float, radius: float) -> None:
        """DreamFusion's initial blob (appendix A.2): raw += strength · (1 − ‖x‖ / radius)."""
        x = self.vertex_positions()
        self.density[0, 0] += strength * (1.0 - x.norm(dim=-1) / radius)

    @torch.no_grad()
    def set_density_(self, fn: Callable[[torch.Tensor], torch.Tensor]) -> None:
        """Set the grid so that σ equals fn(x) at every vertex (fn: [..., 3] -> [...], σ >= 0)."""
        sigma = fn(self.vertex_positions()).to(self.density)
        raw = _inverse_activation(sigma, self.config.density_activation) - self.config.density_shift
        self.density[0, 0] = raw
        self.update_occupancy()

    @torch.no_grad()
    def fill_cavities_(self, level: float) -> int:
        """Raise σ to ``level`` at the vertices below it that are enclosed by vertices at or above it.

        Such pockets are hidden from every camera, so SDS never shapes them: fog that the
        optimisation left inside an object. Marching cubes would mesh each one as an inner
        shell. A hole that reaches the box's border, such as a torus's, is not enclosed and stays
        (6-connected flood fill from the border, scipy.ndimage.binary_fill_holes). Returns the
        number of vertices raised.
        """
        from scipy.ndimage import binary_fill_holes  # lazy: scipy is slow to import

        solid = (self.density_grid() >= level).cpu().numpy()  # [R, R, R]
        pockets = torch.from_numpy(binary_fill_holes(solid) & ~solid).to(self.density.device)
        self._raise_to_level(pockets, level)
        return int(pockets.sum())

    @torch.no_grad()
    def close_tunnels_(self, level: float, voxels: int) -> int:
        """Raise σ to ``level`` where a morphological closing of the solid (σ ≥ level) by ``voxels`` adds it.

        SDS from a light blob leaves narrow tunnels and slits through objects (a cube of genus 9).
        Closing (dilate, then erode, 6-connected, ``voxels`` times each) fills gaps up to about
        2 · ``voxels`` vertices across and leaves wider openings alone: a torus's hole is 0.4
        world units across, 8.5 vertices at 33³, and stays open at 2. Returns the number of
        vertices raised.
        """
        if voxels <= 0:
            return 0
        from scipy.ndimage import binary_closing, generate_binary_structure  # lazy: scipy is slow to import

        solid = (self.density_grid() >= level).cpu().numpy()  # [R, R, R]
        closed = binary_closing(solid, structure=generate_binary_structure(3, 1), iterations=voxels, border_value=0)
        added = torch.from_numpy(closed & ~solid).to(self.density.device)
        self._raise_to_level(added, level)
        return int(added.sum())

    def _raise_to_level(self, mask: torch.Tensor, level: float) -> None:
        """Set the raw density of the vertices in ``mask`` [R, R, R] just above ``level``."""
        if bool(mask.any()):
            raw = _inverse_activation(torch.tensor(level, device=self.density.device), self.config.density_activation)
            self.density[0, 0][mask] = raw - self.config.density_shift + 1e-3
            self.update_occupancy()

    @torch.no_grad()
    def set_albedo_(self, fn: Callable[[torch.Tensor], torch.Tensor]) -> None:
        """Set the albedo grid so that albedo equals fn(x) (in (0, 1)) at every vertex."""
        a = fn(self.vertex_positions()).to(self.albedo).clamp(1e-4, 1 - 1e-4)  # [R, R, R, 3]
        self.albedo[0] = torch.logit(a).permute(3, 0, 1, 2)

    # ------------------------------------------------------------------ occupancy
    @torch.no_grad()
    def update_occupancy(self, threshold: float | None = None) -> float:
        """Recompute the occupancy grid from the current density; returns the occupied cell fraction.

        Call every N optimisation steps (Instant-NGP updates every 16; 10–50 is fine here):
        between updates the grid only lags, it is never wrong by more than what the density
        moved since.
        """
        thr = self.config.occupancy_threshold if threshold is None else threshold
        cell_max_raw = F.max_pool3d(self.density.detach(), kernel_size=2, stride=1)[0, 0]
        self.occupancy = self.activate(cell_max_raw) >= thr
        return self.occupancy.float().mean().item()

    def maybe_update_occupancy(self, step: int, every: int = 16) -> None:
        """``update_occupancy()`` when ``step`` is a multiple of ``every``."""
        if step % every == 0:
            self.update_occupancy()

    def occupied_cells(self, u: torch.Tensor) -> torch.Tensor:
        """Occupancy at points u [K, 3] in cell units ((x/bound + 1)·(R−1)/2, in [0, R−1]) -> bool [K]."""
        n = self.resolution - 1
        cell = u.clamp(0.0, n - 1e-3).floor_()  # [K, 3] (x, y, z) cell indices
        # Flat index z·n² + y·n + x as one mat-vec (exact in float32 up to 2^24 cells).
        strides = torch.tensor([1.0, float(n), float(n * n)], device=u.device, dtype=u.dtype)
        return self.occupancy.view(-1)[(cell @ strides).long()]

    def occupied_cells_xyz(self, ux: torch.Tensor, uy: torch.Tensor, uz: torch.Tensor) -> torch.Tensor:
        """``occupied_cells`` with the cell-unit coordinates given per axis (same shapes) -> bool, that shape."""
        n = self.resolution - 1
        hi = n - 1e-3
        flat = ux.clamp(0.0, hi).floor_()
        flat.add_(uy.clamp(0.0, hi).floor_(), alpha=n).add_(uz.clamp(0.0, hi).floor_(), alpha=n * n)
        return self.occupancy.view(-1).index_select(0, flat.view(-1).long()).view(ux.shape)

    def occupied_at_normalized(self, g: torch.Tensor) -> torch.Tensor:
        """Occupancy of the cells holding points g [..., 3] (world / bound, in [-1, 1]) -> bool [...]."""
        u = (g.reshape(-1, 3) + 1.0) * (0.5 * (self.resolution - 1))
        return self.occupied_cells(u).view(g.shape[:-1])

    # ------------------------------------------------------------------ growing
    @torch.no_grad()
    def upsample(self, new_resolution: int) -> None:
        """Grow the grids to ``new_resolution`` vertices per axis, keeping the function.

        Exact when (new_resolution − 1) is a multiple of (resolution − 1). Replaces the
        Parameters: rebuild the optimiser over ``field.parameters()`` afterwards.
        """
        size = (new_resolution,) * 3
        density = F.interpolate(self.density.detach(), size=size, mode="trilinear", align_corners=True)
        albedo = F.interpolate(self.albedo.detach(), size=size, mode="trilinear", align_corners=True)
        self.density = torch.nn.Parameter(density.contiguous())
        self.albedo = torch.nn.Parameter(albedo.contiguous())
        self.config.resolution = new_resolution
        self.update_occupancy()

    # ------------------------------------------------------------------ accounting
    def parameter_count(self) -> int:
        return sum(p.numel() for p in self.parameters())

    @torch.no_grad()
    def parameters_in_use(self) -> int:
        """Parameters that can receive gradient from a render: every channel of every vertex
        that is a corner of an occupied cell."""
        occ = self.occupancy.float()[None, None]  # [1, 1, R-1, R-1, R-1]
        used_vertices = F.max_pool3d(F.pad(occ, (1, 1, 1, 1, 1, 1)), kernel_size=2, stride=1)  # [1, 1, R, R, R]
        channels = self.density.shape[1] + self.albedo.shape[1]
        return int(used_vertices.sum().item()) * channels

    # ------------------------------------------------------------------ checkpoints
    def load_state_dict(self, state_dict, strict: bool = True, assign: bool = False):  # type: ignore[override]
        """Like ``nn.Module.load_state_dict``, but first resizes the grids to the checkpoint's
        resolution (a checkpoint taken after ``upsample``). Rebuild the optimiser afterwards."""
        if "density" in state_dict and state_dict["density"].shape != self.density.shape:
            r = state_dict["density"].shape[-1]
            dev = self.density.device
            self.density = torch.nn.Parameter(torch.zeros(1, 1, r, r, r, device=dev))
            self.albedo = torch.nn.Parameter(torch.zeros(1, 3, r, r, r, device=dev))
            self.occupancy = torch.ones(r - 1, r - 1, r - 1, dtype=torch.bool, device=dev)
            self.config.resolution = r
        return super().load_state_dict(state_dict, strict=strict, assign=assign)


def total_variation(grid: torch.Tensor) -> torch.Tensor:
    """Mean squared difference between neighbouring vertices of a [1, C, R, R, R] grid (DVGO, Plenoxels)."""
    dz = grid[:, :, 1:] - grid[:, :, :-1]
    dy = grid[:, :, :, 1:] - grid[:, :, :, :-1]
    dx = grid[..., 1:] - grid[..., :-1]
    return (dx.square().mean() + dy.square().mean() + dz.square().mean()) / 3.0


def sphere_density(radius: float, sigma_max: float = 200.0, softness: float = 0.02) -> Callable[[torch.Tensor], torch.Tensor]:
    """σ(x) = sigma_max · sigmoid((radius − ‖x‖) / softness): a sphere with a soft edge (tests, demos).

    σ = sigma_max / 2 exactly on the sphere."""

    def fn(x: torch.Tensor) -> torch.Tensor:
        return sigma_max * torch.sigmoid((radius - x.norm(dim=-1)) / softness)

    return fn


__all__ = [
    "VoxelField",
    "VoxelFieldConfig",
    "density_activation",
    "total_variation",
    "sphere_density",
    "EXP_MAX",
]
