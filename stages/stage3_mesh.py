"""Stage 3: clean, repair and simplify the previous stage's mesh (meshfusion.mesh does the work).

A one-step stage: ``step(0)`` reads the input stage's final mesh and cleans it; the result is kept
as tensors so that the end-of-stage checkpoint holds it and a run killed before ``finish`` resumes
without recomputing. ``finish`` writes stage3/mesh.glb, mesh.obj, mesh.ply, quality.json and preview.png.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from meshfusion.runner import StageContext

NAME = "stage3"
INPUTS = (2, 1)  # the DMTet mesh when stage 2 ran, else the stage-1 NeRF's extracted mesh


class MeshCleanupStage:
    name = NAME
    total_steps = 1

    def __init__(self, ctx: StageContext):
        from meshfusion.mesh import io as mesh_io

        if ctx.input_mesh is None:
            raise ValueError("stage 3 needs an input mesh")
        self.ctx = ctx
        self.cfg = ctx.config.stage3
        self.input_mesh = mesh_io.load_mesh(ctx.input_mesh)  # MeshInputError (a UserError) if unusable
        self.mesh = None  # trimesh.Trimesh after step 0
        self.report: dict = {}

    def step(self, step: int) -> dict[str, float]:
        from meshfusion.mesh.pipeline import clean_mesh, planar_settings

        result = clean_mesh(
            self.input_mesh,
            max_error=self.cfg.max_error,
            max_faces=self.cfg.max_faces,
            min_component_fraction=self.cfg.min_component_fraction,
            planar=planar_settings(self.cfg.flatten_planes, self.cfg.planar_angle_deg, self.cfg.planar_max_move,
                                   self.cfg.polyhedron_from_planes),
            refit=self.cfg.refit_vertices,
        )
        self.mesh = result.mesh
        # Through JSON once so the report is what a checkpoint round trip gives back.
        self.report = json.loads(json.dumps(result.report, default=_jsonable))
        return {"faces": float(len(self.mesh.faces)), "vertices": float(len(self.mesh.vertices))}

    def state_tensors(self) -> tuple[dict[str, torch.Tensor], dict]:
        if self.mesh is None:
            return {}, {"done": False}
        tensors = {
            "vertices": torch.tensor(np.array(self.mesh.vertices), dtype=torch.float64),  # [V, 3]
            "faces": torch.tensor(np.array(self.mesh.faces), dtype=torch.int64),  # [F, 3]
            "vertex_colors": torch.tensor(np.array(self.mesh.visual.vertex_colors), dtype=torch.uint8),  # [V, 4]
        }
        return tensors, {"done": True, "report": self.report}

    def load_state_tensors(self, tensors: dict[str, torch.Tensor], meta: dict) -> None:
        import trimesh

        if not meta.get("done"):
            self.mesh = None
            return
        self.mesh = trimesh.Trimesh(
            vertices=tensors["vertices"].numpy(),
            faces=tensors["faces"].numpy(),
            vertex_colors=tensors["vertex_colors"].numpy(),
            process=False,
        )
        self.report = meta["report"]

    def finish(self, stage_dir: Path) -> Path:
        from meshfusion.mesh import io as mesh_io

        if self.mesh is None:
            raise RuntimeError("stage 3 finish before step")
        from meshfusion.render.preview import save_four_views

        for ext in ("glb", "obj", "ply"):
            mesh_io.export_mesh(self.mesh, stage_dir / f"mesh.{ext}")
        mesh_io.write_report(self.report, stage_dir / "quality.json")
        # the run's preview.png is copied from the last stage's: without this one it showed stage 2's mesh
        save_four_views(self.mesh, stage_dir / "preview.png")
        return stage_dir / "mesh.glb"


def _jsonable(value):
    if hasattr(value, "tolist"):
        return value.tolist()
    if hasattr(value, "item"):
        return value.item()
    return str(value)


def build(ctx: StageContext) -> MeshCleanupStage:
    return MeshCleanupStage(ctx)
