"""Stage 2: DMTet refinement (Shen et al. 2021; Magic3D §3.2) under the same frozen prior.

From stage 1's artifact (the voxel field and its extraction level) it builds a tetrahedral grid
around the occupied box (regular Kuhn grid, or an adaptive pytetwild grid fine near stage 1's
surface), initialises an SDF on the grid vertices from the density, and optimises SDF values,
bounded vertex offsets and a colour field through differentiable marching tetrahedra and the soft
rasterizer with SDS, normal consistency, Laplacian smoothing and the SDF sign regulariser. The tet
grid is kept in every checkpoint (pytetwild's output differs run to run).

SDF initialisation (``stage2.sdf_init``, meshfusion.geometry.sdf_init): by default the signed
distance to stage 1's coarse mesh, so that stage 2 starts from stage 1's surface; or, as Magic3D
and threestudio do it, "threshold − density" (in log space).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from meshfusion.geometry.surface_losses import (
    enclosed_volume,
    face_adjacency,
    laplacian_loss,
    normal_consistency_loss,
    sdf_sign_loss,
    vertex_normals,
)
from meshfusion.runner import StageContext

NAME = "stage2"
INPUTS: tuple[int, ...] = (1,)


def surface_learning_rate(step: int, total_steps: int, lr: float) -> float:
    """The SDF's and offsets' learning rate at ``step``: lr at the first step, decaying exponentially to
    0.3 · lr at the last."""
    return lr * 0.3 ** (step / max(total_steps - 1, 1))


class DMTetStage:
    name = NAME

    def __init__(self, ctx: StageContext):
        import trimesh

        from meshfusion.fields.artifact import FIELD_FILE, load_field
        from meshfusion.geometry.tetgrid import adaptive_tet_grid, regular_tet_grid
        from meshfusion.priors import prior_from_config

        self.ctx = ctx
        self.cfg = cfg = ctx.config.stage2
        self.total_steps = cfg.steps
        self.device = torch.device(ctx.device)
        torch.set_num_threads(ctx.config.threads)
        if ctx.input_dir is None or not (Path(ctx.input_dir) / FIELD_FILE).exists():
            raise ValueError("stage 2 needs stage 1's field (stage1/field.safetensors): run stage 1 first")
        self.field, meta = load_field(Path(ctx.input_dir) / FIELD_FILE, ctx.device)
        self.level = float(meta["level"])
        self.prior = prior_from_config(ctx.config, use_camera=cfg.camera_condition)
        coarse = trimesh.load(ctx.input_mesh, force="mesh") if ctx.input_mesh else None
        lo, hi = self._box(coarse)
        if cfg.tet_grid == "adaptive":
            grid = adaptive_tet_grid(np.asarray(coarse.vertices), np.asarray(coarse.faces), lo, hi, cfg.fine_edge, cfg.coarse_edge)
        else:
            grid = regular_tet_grid(cfg.tet_res, lo, hi)
        self._set_grid(grid)
        sdf0 = self._initial_sdf(coarse)
        self.sdf = torch.nn.Parameter(sdf0.clone())
        self.deform = torch.nn.Parameter(torch.zeros_like(self.grid_vertices))
        self._make_optimizer()

    def _initial_sdf(self, coarse) -> torch.Tensor:
        """[V] SDF on the grid vertices (see the module docstring)."""
        from meshfusion.geometry.sdf_init import sdf_from_density, sdf_from_mesh

        with torch.no_grad():
            sigma = self.field.density_at(self.grid_vertices)  # [V]
        if self.cfg.sdf_init == "density" or coarse is None or len(coarse.faces) == 0:
            return sdf_from_density(sigma, self.level)
        inside = (sigma >= self.level).cpu().numpy()
        scale = 2.0 * float(self.local_size.mean())
        sdf = sdf_from_mesh(self.grid_vertices.cpu().numpy(), np.asarray(coarse.vertices), np.asarray(coarse.faces), inside, scale)
        return torch.from_numpy(sdf).to(self.device)

    def _box(self, coarse) -> tuple[np.ndarray, np.ndarray]:
        """Stage 1's occupied box, padded, inside the field's bounds."""
        b = self.field.bound
        if coarse is None or len(coarse.faces) == 0:
            return np.full(3, -b), np.full(3, b)
        pad = 0.08 + 2 * self.field.voxel_size
        return np.maximum(coarse.bounds[0] - pad, -b), np.minimum(coarse.bounds[1] + pad, b)

    def _set_grid(self, grid) -> None:
        from meshfusion.geometry.tetgrid import neighbour_mean_operator

        self.grid = grid
        d = self.device
        self.grid_vertices = torch.from_numpy(grid.vertices).float().to(d)
        self.tets = torch.from_numpy(grid.tets).to(d)
        self.edges = torch.from_numpy(grid.edges).to(d)
        self.tet_edges = torch.from_numpy(grid.tet_edges).to(d)
        self.local_size = torch.from_numpy(grid.local_size).float().to(d)
        self.neighbour_mean = neighbour_mean_operator(self.edges, self.grid_vertices.shape[0])  # for grad_smoothing

    def _make_optimizer(self) -> None:
        from meshfusion.optim import UniformAdam

        groups = [{"params": [self.sdf, self.deform], "lr": self.cfg.lr}, {"params": [self.field.albedo], "lr": self.cfg.colour_lr}]
        if self.cfg.optimizer == "uniform_adam":
            groups[1]["uniform"] = False  # colours: plain Adam
            self.opt = UniformAdam(groups)
        else:
            self.opt = torch.optim.Adam(groups)

    def surface(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The current mesh: (vertices [M, 3], faces [F, 3])."""
        from meshfusion.geometry.marching_tets import marching_tets
        from meshfusion.geometry.tetgrid import bounded_deformation

        v = self.grid_vertices + bounded_deformation(self.deform, self.local_size, self.cfg.max_deformation)
        return marching_tets(v, self.sdf, self.tets, self.edges, self.tet_edges)

    def step(self, step: int) -> dict[str, float]:
        from meshfusion.cameras import background_greys, light_directions, sample_cameras
        from meshfusion.render.soft_rasterizer import SoftRasterSettings, soft_rasterize

        cfg, gen = self.cfg, self.ctx.generator
        frac = step / max(self.total_steps - 1, 1)
        self.opt.param_groups[0]["lr"] = surface_learning_rate(step, self.total_steps, cfg.lr)
        mv, faces = self.surface()
        if faces.shape[0] == 0:
            raise RuntimeError("stage 2 lost the whole surface (the SDF has no zero crossing); try a lower lr or guidance")
        cams = sample_cameras(cfg.views_per_step, gen)
        lights = light_directions(cams, gen).to(self.device)  # [B, 3]
        background = background_greys(cfg.views_per_step, generator=gen)
        albedo = self.field.albedo_at(mv)  # [M, 3]
        normals = vertex_normals(mv, faces)  # [M, 3]
        shade = 0.35 + 0.65 * torch.einsum("vc,bc->bv", normals, lights).clamp_min(0)  # [B, M]
        colour = albedo[None] * shade[..., None]  # [B, M, 3]
        sigma = cfg.sigma_start * (cfg.sigma_end / cfg.sigma_start) ** frac
        settings = SoftRasterSettings(image_size=cfg.resolution, sigma=sigma, gamma=1e-4, cull_backfaces=True, silhouette=cfg.silhouette)
        bg = background[:, None].expand(-1, 3).to(self.device)
        out = soft_rasterize(mv, faces, colour, cams, settings, background=bg)
        images = out.image.permute(0, 3, 1, 2).clamp(0, 1)  # [B, 3, H, W]
        cond = self.prior.condition(self.ctx.prompt, cams, view_prompts=cfg.view_prompts)
        hi = cfg.t_max + (cfg.t_max_final - cfg.t_max) * frac
        sds = self.prior.sds(images, cond, t_range=(cfg.t_min, max(hi, cfg.t_min + 0.01)), guidance_scale=cfg.guidance_scale, generator=gen)
        adjacency = face_adjacency(faces)
        reg = {
            "normal": normal_consistency_loss(mv, faces, adjacency),
            "laplacian": laplacian_loss(mv, faces) / self.local_size.mean() ** 2,
            "sdf_sign": sdf_sign_loss(self.sdf, self.edges),
        }
        loss = sds.loss + cfg.lambda_normal * reg["normal"] + cfg.lambda_laplacian * reg["laplacian"] + cfg.lambda_sdf_sign * reg["sdf_sign"]
        if cfg.lambda_volume > 0:  # off by default: no extra work in the step
            reg["volume"] = enclosed_volume(mv, faces)
            loss = loss + cfg.lambda_volume * reg["volume"]
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.grad_smoothing > 0 and self.sdf.grad is not None and self.deform.grad is not None:
            from meshfusion.geometry.tetgrid import smooth_on_edges

            both = torch.cat([self.sdf.grad[:, None], self.deform.grad], dim=1)  # [V, 4]
            both = smooth_on_edges(both, self.edges, cfg.grad_smoothing, operator=self.neighbour_mean)
            self.sdf.grad, self.deform.grad = both[:, 0].contiguous(), both[:, 1:].contiguous()
        self.opt.step()
        metrics = {"loss": float(loss.detach()), "sds": float(sds.loss.detach()), "faces": float(faces.shape[0]),
                   "normal": float(reg["normal"].detach())}
        if "volume" in reg:
            metrics["volume"] = float(reg["volume"].detach())
        return metrics

    # -- checkpoints --------------------------------------------------------------------------
    def state_tensors(self) -> tuple[dict[str, torch.Tensor], dict]:
        from meshfusion.checkpoint import optimizer_to_tensors
        from meshfusion.geometry.tetgrid import tetgrid_to_tensors

        opt_t, opt_meta = optimizer_to_tensors(self.opt)
        tensors = {"sdf": self.sdf.detach(), "deform": self.deform.detach(), "albedo": self.field.albedo.detach()}
        tensors |= tetgrid_to_tensors(self.grid) | opt_t
        return tensors, {"optimizer": opt_meta, "tet_grid": self.cfg.tet_grid}

    def load_state_tensors(self, tensors: dict[str, torch.Tensor], meta: dict) -> None:
        from meshfusion.checkpoint import CheckpointError, optimizer_from_tensors
        from meshfusion.geometry.tetgrid import tetgrid_from_tensors

        missing = [k for k in ("sdf", "deform", "albedo") if k not in tensors]
        if missing:
            raise CheckpointError(f"stage2 checkpoint is missing {missing}")
        self._set_grid(tetgrid_from_tensors(tensors))  # never regenerate the grid on resume
        with torch.no_grad():
            self.sdf = torch.nn.Parameter(tensors["sdf"].to(self.device).clone())
            self.deform = torch.nn.Parameter(tensors["deform"].to(self.device).clone())
            self.field.albedo = torch.nn.Parameter(tensors["albedo"].to(self.device).clone())
        self._make_optimizer()
        optimizer_from_tensors(self.opt, tensors, meta["optimizer"])

    # -- artifact -----------------------------------------------------------------------------
    def finish(self, stage_dir: Path) -> Path:
        import trimesh

        from meshfusion.cameras import coverage_cameras
        from meshfusion.mesh.denoise import denoise_surface
        from meshfusion.mesh.unseen_colours import fill_unseen_mesh_colours
        from meshfusion.render.preview import save_stage_mesh

        with torch.no_grad():
            mv, faces = self.surface()
        if faces.shape[0] == 0:
            raise RuntimeError("stage 2 ended with an empty surface")
        faces_np = faces.cpu().numpy()
        denoise_stats = {}
        if self.cfg.denoise_iterations > 0:  # off by default: the surface is saved as DMTet made it
            denoised = denoise_surface(mv.cpu().double().numpy(), faces_np, self.cfg.denoise_iterations, self.cfg.denoise_sigma_normal)
            mv = torch.as_tensor(denoised.vertices, dtype=mv.dtype, device=mv.device)
            denoise_stats = {"denoise_reverted_vertices": denoised.reverted_vertices, "denoise_gave_up": denoised.gave_up}
        with torch.no_grad():
            colours = self.field.albedo_at(mv).clamp(0, 1)
        vc = (colours.cpu().numpy() * 255).round().astype(np.uint8)
        mesh = trimesh.Trimesh(mv.cpu().numpy(), faces_np, vertex_colors=vc, process=False)
        unseen_filled = fill_unseen_mesh_colours(mesh, coverage_cameras().positions().numpy()) if self.cfg.fill_unseen_colours else 0
        stats = {"tet_grid": self.cfg.tet_grid, "tet_vertices": self.grid.num_vertices, "tets": self.grid.num_tets,
                 "faces": int(faces.shape[0]), "vertices": int(mv.shape[0]), "watertight": bool(mesh.is_watertight),
                 "unseen_vertices_recoloured": unseen_filled, **denoise_stats}
        out = save_stage_mesh(mesh, stage_dir, stats)
        self.ctx.logger.info(f"stage2: {stats}")
        return out


def preflight(config, prompt: str) -> None:
    """Before anything is written: the prior's weights exist and the prompt is one it can represent."""
    from meshfusion.priors import preflight_prompt_and_prior

    preflight_prompt_and_prior(config, prompt)


def build(ctx: StageContext) -> DMTetStage:
    return DMTetStage(ctx)
