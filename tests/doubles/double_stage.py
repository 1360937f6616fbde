"""A tiny optimisation standing in for a real stage.

It pulls the vertices of a mesh (an icosphere, or the input stage's mesh) towards a shrunken
copy under noise drawn from both the context generator and the global torch RNG, with Adam, so
a resume that loses any of parameters, optimiser moments or RNG states gives a different mesh.

Test-only knobs (environment): MESHFUSION_TEST_STEP_SLEEP (seconds per step, to give a killer
time), MESHFUSION_TEST_FAIL_AT ("stage1:5": raise RuntimeError at that step).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import torch

from meshfusion.checkpoint import load_state_strict, optimizer_from_tensors, optimizer_to_tensors, split_prefix


class _Params(torch.nn.Module):
    def __init__(self, n_vertices: int, generator: torch.Generator):
        super().__init__()
        self.offsets = torch.nn.Parameter(0.1 * torch.randn(n_vertices, 3, generator=generator))  # [V, 3]


class DoubleStage:
    def __init__(self, ctx, name: str, steps: int, lr: float):
        import trimesh

        self.ctx, self.name, self.total_steps = ctx, name, steps
        if ctx.input_mesh is not None:
            base = trimesh.load(str(ctx.input_mesh), force="mesh", process=False)
        else:
            base = trimesh.creation.icosphere(subdivisions=1, radius=0.5)
        self.faces = np.asarray(base.faces)
        self.base = torch.as_tensor(np.asarray(base.vertices), dtype=torch.float32)  # [V, 3]
        self.target = 0.8 * self.base
        self.params = _Params(len(self.base), ctx.generator)
        self.opt = torch.optim.Adam(self.params.parameters(), lr=lr)
        self.sleep = float(os.environ.get("MESHFUSION_TEST_STEP_SLEEP", "0"))
        fail = os.environ.get("MESHFUSION_TEST_FAIL_AT", "")
        self.fail_at = int(fail.split(":")[1]) if fail.startswith(name + ":") else None

    def vertices(self) -> torch.Tensor:
        return self.base + self.params.offsets  # [V, 3]

    def step(self, step: int) -> dict[str, float]:
        if step == self.fail_at:
            raise RuntimeError(f"test double failing on purpose at step {step}")
        noise = 0.05 * torch.randn(self.base.shape, generator=self.ctx.generator)  # [V, 3]
        weight = 1.0 + 0.1 * torch.rand(()).item()  # global RNG on purpose
        loss = weight * ((self.vertices() - self.target + noise) ** 2).mean()
        self.opt.zero_grad()
        loss.backward()
        self.opt.step()
        if self.sleep:
            time.sleep(self.sleep)
        return {"loss": loss.item()}

    def state_tensors(self):
        opt_t, opt_meta = optimizer_to_tensors(self.opt)
        params = {f"params.{k}": v for k, v in self.params.state_dict().items()}
        return params | opt_t, {"optim": opt_meta}

    def load_state_tensors(self, tensors, meta):
        load_state_strict(self.params, split_prefix(tensors, "params"), f"{self.name} params")
        optimizer_from_tensors(self.opt, tensors, meta["optim"])

    def finish(self, stage_dir: Path) -> Path:
        import trimesh

        colors = np.tile(np.array([204, 25, 25, 255], dtype=np.uint8), (len(self.base), 1))
        mesh = trimesh.Trimesh(self.vertices().detach().double().numpy(), self.faces, vertex_colors=colors, process=False)
        path = Path(stage_dir) / "mesh.ply"
        mesh.export(path)
        return path
