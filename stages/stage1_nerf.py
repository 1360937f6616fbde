"""Stage 1: a coarse NeRF (voxel density + albedo) optimised by score distillation (DreamFusion §3).

Each step renders ``views_per_step`` random toy-world cameras (toyworld.md distances and elevations,
random grey backgrounds, lights near the camera), asks the frozen prior for the SDS gradient with the
view-dependent prompt of each camera (optionally, for a marked object, the first ``body_first_fraction``
of the steps without its mark; off by default), and adds the regularisers
(opacity sparsity, alpha entropy, DreamFusion's orientation loss, density TV). The grid grows
coarse-to-fine (17³ → 33³ vertices), the t-range anneals downwards, the learning rate decays
exponentially. A NaN/inf loss or parameter restores the last good state, halves the learning
rate, and is logged.

At the end, before the field is saved and meshed, tunnels narrower than about 2 · close_tunnels
voxels are closed, and pockets of low density that the object encloses (fog no camera sees) are
filled, both at the extraction level. So neither the coarse mesh nor stage 2's SDF gets spurious
handles or an inner shell; the numbers of vertices raised are in stats.json.
"""

from __future__ import annotations

from pathlib import Path

import torch

from meshfusion.runner import StageContext

NAME = "stage1"
DARK_BACKGROUND_MAX = 0.4  # brightest background grey while stage1.dark_background_fraction holds
INPUTS: tuple[int, ...] = ()


class CoarseNeRFStage:
    name = NAME

    def __init__(self, ctx: StageContext):
        from meshfusion.fields.voxel_field import VoxelField, VoxelFieldConfig
        from meshfusion.priors import prior_from_config

        self.ctx = ctx
        self.cfg = cfg = ctx.config.stage1
        self.total_steps = cfg.steps
        self.device = torch.device(ctx.device)
        torch.set_num_threads(ctx.config.threads)
        self.prior = prior_from_config(ctx.config, use_camera=cfg.camera_condition)
        self.prior.validate(ctx.prompt)
        self.field = VoxelField(
            VoxelFieldConfig(resolution=cfg.grid_res_start, blob_density=cfg.blob_density, blob_radius=cfg.blob_radius),
            device=self.device,
        )
        self.lr_scale = 1.0  # halved on every NaN recovery
        self.grown = cfg.grid_res_start == cfg.grid_res
        self._make_optimizer()
        self.good = self._snapshot()
        self.nan_recoveries = 0
        self.skipped = []  # fraction of samples skipped, per step

    # -- optimisation -------------------------------------------------------------------------
    def _make_optimizer(self) -> None:
        self.opt = torch.optim.Adam(self.field.parameters(), lr=self.cfg.lr, betas=(0.9, 0.99), eps=1e-15)

    def _lr(self, step: int) -> float:
        frac = step / max(self.total_steps - 1, 1)
        return self.cfg.lr * self.lr_scale * self.cfg.lr_final_ratio**frac

    def _t_range(self, step: int) -> tuple[float, float]:
        frac = step / max(self.total_steps - 1, 1)
        hi = self.cfg.t_max + (self.cfg.t_max_final - self.cfg.t_max) * frac
        return self.cfg.t_min, max(hi, self.cfg.t_min + 0.01)

    def _annealed(self, step: int, start: float, end: float | None) -> float:
        """start at the first step, linearly to end at the last (end None: start throughout)."""
        if end is None:
            return start
        frac = step / max(self.total_steps - 1, 1)
        return start + (end - start) * frac

    def _guidance(self, step: int) -> float:
        return self._annealed(step, self.cfg.guidance_scale, self.cfg.guidance_scale_final)

    def _opacity_weight(self, step: int) -> float:
        return self._annealed(step, self.cfg.lambda_opacity, self.cfg.lambda_opacity_final)

    def _background_max(self, step: int) -> float:
        if step < self.cfg.dark_background_fraction * self.total_steps:
            return min(DARK_BACKGROUND_MAX, self.cfg.background_max)
        return self.cfg.background_max

    def _prompt(self, step: int) -> str:
        if step < self.cfg.body_first_fraction * self.total_steps:
            return self.prior.body_prompt(self.ctx.prompt)
        return self.ctx.prompt

    def _shading(self, gen: torch.Generator) -> str:
        u = float(torch.rand(1, generator=gen))
        if u < self.cfg.albedo_probability:
            return "albedo"
        if u < self.cfg.albedo_probability + self.cfg.textureless_probability:
            return "textureless"
        return "lambertian"

    def _snapshot(self) -> dict:
        return {k: v.detach().clone() for k, v in self.field.state_dict().items()}

    def _maybe_grow(self, step: int) -> None:
        if not self.grown and step >= int(self.cfg.grow_at * self.total_steps):
            self.field.upsample(self.cfg.grid_res)
            self._make_optimizer()
            self.grown = True
            self.good = self._snapshot()
            self.ctx.logger.info(f"stage1: grid grown to {self.cfg.grid_res}^3 at step {step}")

    def step(self, step: int) -> dict[str, float]:
        from meshfusion.cameras import background_greys, light_directions, sample_cameras
        from meshfusion.render.volume import (density_tv_loss, entropy_loss, frame_fill_excess_loss, opacity_loss,
                                             orientation_loss, render)

        cfg, gen = self.cfg, self.ctx.generator
        self._maybe_grow(step)
        self.field.maybe_update_occupancy(step, every=16)
        for g in self.opt.param_groups:
            g["lr"] = self._lr(step)
        cams = sample_cameras(cfg.views_per_step, gen)
        lights = light_directions(cams, gen)
        background = background_greys(cfg.views_per_step, self._background_max(step), gen)
        shading = self._shading(gen)
        out = render(self.field, cams, cfg.resolution, n_samples=cfg.n_samples, generator=gen, shading=shading,
                     light_dirs=lights, background=background, with_normals=cfg.lambda_orientation > 0)
        images = out["image"].permute(0, 3, 1, 2)  # [B, 3, H, W]
        cond = self.prior.condition(self._prompt(step), cams, view_prompts=cfg.view_prompts)
        sds = self.prior.sds(images, cond, t_range=self._t_range(step), guidance_scale=self._guidance(step),
                             weighting=cfg.sds_weighting, grad_clip=cfg.grad_clip or None, generator=gen)
        loss = sds.loss
        # The SDS surrogate sums over an image's pixels (mean over images); the image-space
        # regularisers are pixel means, so they are scaled by the pixel count to weigh per pixel
        # as the SDS gradient does, and the λ's read as per-pixel weights relative to SDS.
        pixels = float(cfg.resolution**2)
        reg = {"opacity": opacity_loss(out["alpha"]), "entropy": entropy_loss(out["alpha"]), "tv": density_tv_loss(self.field)}
        ramp = min(1.0, step / max(0.5 * self.total_steps, 1))  # entropy ramps in: early on, soft alpha lets shape move
        loss = loss + pixels * (self._opacity_weight(step) * reg["opacity"] + ramp * cfg.lambda_entropy * reg["entropy"])
        loss = loss + cfg.lambda_tv * reg["tv"]
        if cfg.lambda_frame_fill > 0:
            reg["frame_fill"] = frame_fill_excess_loss(out["alpha"], cams.distance, cfg.frame_fill_max)
            loss = loss + pixels * cfg.lambda_frame_fill * reg["frame_fill"]
        if cfg.lambda_orientation > 0 and "sample_normals" in out:
            reg["orientation"] = orientation_loss(out)
            loss = loss + pixels * cfg.lambda_orientation * reg["orientation"]
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        if step == cfg.inject_nan_at:
            with torch.no_grad():
                self.field.density.view(-1)[0] = float("nan")
        self.skipped.append(float(out["skipped_fraction"]))
        if not (torch.isfinite(loss) and all(torch.isfinite(p).all() for p in self.field.parameters())):
            self._recover(step)
            return {"loss": float("nan"), "recovered": 1.0}
        if step % 10 == 0:
            self.good = self._snapshot()
        return {"loss": float(loss.detach()), "sds": float(sds.loss.detach()), "alpha": float(out["alpha"].detach().mean()),
                "skipped": float(out["skipped_fraction"])}

    def _recover(self, step: int) -> None:
        """NaN/inf: restore the last good state, halve the learning rate, continue (and say so in the log)."""
        self.field.load_state_dict(self.good)
        self.lr_scale *= 0.5
        self._make_optimizer()
        self.nan_recoveries += 1
        self.ctx.logger.warning(f"stage1: NaN/inf at step {step}: restored the last good state, learning rate halved to {self._lr(step):.4g}")

    # -- checkpoints --------------------------------------------------------------------------
    def state_tensors(self) -> tuple[dict[str, torch.Tensor], dict]:
        from meshfusion.checkpoint import optimizer_to_tensors

        opt_t, opt_meta = optimizer_to_tensors(self.opt)
        tensors = {f"field.{k}": v for k, v in self.field.state_dict().items()} | opt_t
        tensors |= {f"good.{k}": v for k, v in self.good.items()}
        return tensors, {"optimizer": opt_meta, "lr_scale": self.lr_scale, "grown": self.grown,
                         "nan_recoveries": self.nan_recoveries, "skipped": self.skipped}

    def load_state_tensors(self, tensors: dict[str, torch.Tensor], meta: dict) -> None:
        from meshfusion.checkpoint import load_state_strict, optimizer_from_tensors, split_prefix

        load_state_strict(self.field, split_prefix(tensors, "field"), "stage1 field")
        self.good = split_prefix(tensors, "good")
        self.lr_scale, self.grown = meta["lr_scale"], meta["grown"]
        self.nan_recoveries, self.skipped = meta["nan_recoveries"], meta["skipped"]
        self._make_optimizer()
        optimizer_from_tensors(self.opt, tensors, meta["optimizer"])

    # -- artifact -----------------------------------------------------------------------------
    def finish(self, stage_dir: Path) -> Path:
        import numpy as np
        import trimesh

        from meshfusion.cameras import coverage_cameras
        from meshfusion.fields.artifact import FIELD_FILE, save_field
        from meshfusion.fields.extract import extract_mesh, extraction_level
        from meshfusion.mesh.unseen_colours import fill_unseen_mesh_colours
        from meshfusion.render.preview import save_stage_mesh

        self.field.update_occupancy()
        level = extraction_level(self.field, n_samples=self.cfg.n_samples)
        tunnel_vertices = self.field.close_tunnels_(level, self.cfg.close_tunnels)  # narrow tunnels would become handles
        cavity_vertices = self.field.fill_cavities_(level)  # hidden inner fog would become inner shells
        coarse = extract_mesh(self.field, level=level, n_samples=self.cfg.n_samples)
        if len(coarse.faces) == 0:
            raise RuntimeError("stage 1 collapsed to an empty scene (no surface above the density threshold); try another --seed, or a lower guidance scale")
        colors = (np.clip(coarse.colours, 0, 1) * 255).round().astype(np.uint8)
        mesh = trimesh.Trimesh(coarse.vertices, coarse.faces, vertex_colors=colors, process=False)
        unseen_filled = fill_unseen_mesh_colours(mesh, coverage_cameras().positions().numpy()) if self.cfg.fill_unseen_colours else 0
        stats = {
            "field_parameters": self.field.parameter_count(),
            "field_parameters_in_use": self.field.parameters_in_use(),
            "occupied_fraction": float(self.field.occupancy.float().mean()),
            "samples_skipped_mean": float(np.mean(self.skipped)) if self.skipped else 0.0,
            "level": coarse.level,
            "level_rule": "silhouette: the lowest density level whose marching-cubes silhouettes match the rendered alpha masks within 1% IoU of the best level",
            "cavity_vertices_filled": cavity_vertices,
            "tunnel_vertices_closed": tunnel_vertices,
            "unseen_vertices_recoloured": unseen_filled,
            "faces": int(len(mesh.faces)),
            "vertices": int(len(mesh.vertices)),
            "nan_recoveries": self.nan_recoveries,
        }
        save_field(stage_dir / FIELD_FILE, self.field, coarse.level, stats)
        out = save_stage_mesh(mesh, stage_dir, stats)
        self.ctx.logger.info(f"stage1: {stats}")
        return out


def preflight(config, prompt: str) -> None:
    """Before anything is written: the prior's weights exist and the prompt is one it can represent."""
    from meshfusion.priors import preflight_prompt_and_prior

    preflight_prompt_and_prior(config, prompt)


def build(ctx: StageContext) -> CoarseNeRFStage:
    return CoarseNeRFStage(ctx)


