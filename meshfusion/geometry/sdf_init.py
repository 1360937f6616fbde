"""Initial SDF values on a tet grid's vertices, from stage 1's result (DMTet's starting surface).

Convention (as in :mod:`meshfusion.geometry.marching_tets`): negative inside, positive outside,
the surface is the zero level; values are clamped to [-1, 1].

Two rules, selected by ``stage2.sdf_init``:

* :func:`sdf_from_mesh` (default): the signed distance to stage 1's coarse mesh, in units of
  ``scale`` (twice the grid's mean edge). Its magnitude is the exact point-to-triangle distance
  (:class:`meshfusion.mesh.distance.SurfaceQuery`); its sign is whether the field's density at the
  vertex reaches stage 1's extraction level, the level the coarse mesh was cut at. A distance is
  linear across the surface, so marching tets' linear interpolation puts the zero crossing where
  the coarse mesh is, and stage 2 starts from stage 1's surface (measured on the fast preset's
  blue sphere: Chamfer-L1 0.0132 at step 0 against stage 1's 0.0125).
* :func:`sdf_from_density`: ``(log τ − log σ) / 4`` — "threshold − density" as Magic3D and
  threestudio write it, in log space because the density is exp-activated and spans orders of
  magnitude. Interpolating log-density linearly along coarse tet edges moves the surface: the
  same sphere started at 0.0212.
"""

from __future__ import annotations

import math

import numpy as np
import torch


def sdf_from_density(sigma: torch.Tensor, level: float) -> torch.Tensor:
    """sigma [V] density at the grid vertices, level the extraction level τ -> sdf [V] in [-1, 1]."""
    return ((math.log(level) - torch.log(sigma.clamp_min(1e-8))) / 4).clamp(-1, 1)


def sdf_from_mesh(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray, inside: np.ndarray, scale: float) -> np.ndarray:
    """Signed distance of points [V, 3] to the mesh (vertices [N, 3], faces [F, 3]) over scale.

    inside [V] bool gives the sign (True: negative). Returns float32 [V] in [-1, 1].
    """
    from meshfusion.mesh.distance import SurfaceQuery

    if scale <= 0:
        raise ValueError(f"scale must be positive, got {scale}")
    distance = SurfaceQuery(vertices, faces).distances(points)  # [V]
    signed = np.where(np.asarray(inside, dtype=bool), -distance, distance) / scale
    return np.clip(signed, -1.0, 1.0).astype(np.float32)
