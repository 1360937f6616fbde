"""Mesh-quality report (issue 3 item 4) and the distance helpers that eval code reuses."""

from __future__ import annotations

import math

import numpy as np

from meshfusion.mesh import repair
from meshfusion.mesh.distance import chamfer_l1, hausdorff  # re-exported for eval code
from meshfusion.mesh.intersect import self_intersecting_pairs

__all__ = ["quality_report", "chamfer_l1", "hausdorff", "triangle_angles", "aspect_ratios"]

_ASPECT_CAP = 1e6  # degenerate triangles have an infinite ratio; JSON wants a number


def triangle_angles(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """[F, 3] interior angles in degrees."""
    t = v[f]  # [F, 3, 3]
    out = np.empty((len(f), 3))
    for k in range(3):
        a = t[:, (k + 1) % 3] - t[:, k]
        b = t[:, (k + 2) % 3] - t[:, k]
        cos = np.einsum("ij,ij->i", a, b) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1) + 1e-300)
        out[:, k] = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    return out


def aspect_ratios(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """[F] circumradius / (2 * inradius): 1 for an equilateral triangle, large for slivers."""
    t = v[f]
    a = np.linalg.norm(t[:, 1] - t[:, 2], axis=1)
    b = np.linalg.norm(t[:, 2] - t[:, 0], axis=1)
    c = np.linalg.norm(t[:, 0] - t[:, 1], axis=1)
    s = 0.5 * (a + b + c)
    with np.errstate(divide="ignore", invalid="ignore"):
        # R = abc / (4 area), r = area / s  =>  R / 2r = abc s / (8 area^2); area^2 by Heron
        area2 = np.maximum(s * (s - a) * (s - b) * (s - c), 0.0)
        ratio = a * b * c * s / (8.0 * area2)
    return np.where(np.isfinite(ratio), np.minimum(ratio, _ASPECT_CAP), _ASPECT_CAP)


def _manifold3d_status(v: np.ndarray, f: np.ndarray) -> tuple[str, int | None]:
    from meshfusion.mesh.manifold import to_manifold

    try:
        man, status = to_manifold(v, f)
    except Exception as e:  # noqa: BLE001
        return f"error: {type(e).__name__}", None
    return status, (int(man.genus()) if man is not None else None)


def quality_report(mesh, reference=None, n_samples: int = 50000, check_self_intersections: bool = True) -> dict:
    """Quality of `mesh` (trimesh.Trimesh); with `reference`, its Hausdorff/Chamfer error to it.

    genus: sum over components of the per-component genus, from Euler: g = C - chi / 2
    (meaningful for closed surfaces; a sphere 0, a torus 1, two spheres 0).
    """
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces, dtype=np.int64)
    rep: dict = {"faces": int(len(f)), "vertices": int(len(v))}
    if len(f) == 0:
        rep.update(watertight=False, winding_consistent=False, manifold3d="Empty")
        return rep
    e = repair.group_edges(f, len(v))
    n_edges = len(e.count)
    watertight = bool((e.count == 2).all())
    two = e.start[e.count == 2]
    h1, h2 = e.order[two], e.order[two + 1]
    winding = bool((e.u[h1] != e.u[h2]).all()) and bool((e.count <= 2).all())
    n_comp, _ = repair.face_components(len(f), np.stack([h1 // 3, h2 // 3], axis=1))
    used = len(np.unique(f))
    euler = int(used - n_edges + len(f))
    status, m3_genus = _manifold3d_status(v, f)
    angles = triangle_angles(v, f)
    ar = aspect_ratios(v, f)
    diag = float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))
    rep.update(
        watertight=watertight,
        winding_consistent=winding,
        manifold3d=status,
        manifold3d_valid=status == "NoError",
        euler=euler,
        genus=float(n_comp - euler / 2) if watertight else None,
        components=int(n_comp),
        boundary_edges=int((e.count == 1).sum()),
        nonmanifold_edges=int((e.count > 2).sum()),
        bbox_diagonal=diag,
        area=float(mesh.area) if hasattr(mesh, "area") else None,
        volume=float(mesh.volume) if watertight else None,
        min_angle_deg=float(angles.min()),
        mean_min_angle_deg=float(angles.min(axis=1).mean()),
        aspect_ratio={f"p{q}": float(np.percentile(ar, q)) for q in (50, 90, 99)} | {"max": float(ar.max())},
    )
    if rep["genus"] is not None and math.isfinite(rep["genus"]) and rep["genus"] == int(rep["genus"]):
        rep["genus"] = int(rep["genus"])
    if check_self_intersections:
        rep["self_intersections"] = int(len(self_intersecting_pairs(v, f)))
    if reference is not None:
        rdiag = float(np.linalg.norm(np.ptp(np.asarray(reference.vertices), axis=0)))
        h = hausdorff(mesh, reference, n=n_samples)
        c = chamfer_l1(mesh, reference, n=n_samples)
        rep.update(
            hausdorff=h,
            hausdorff_relative=h / rdiag if rdiag > 0 else None,
            chamfer_l1=c,
            chamfer_l1_relative=c / rdiag if rdiag > 0 else None,
        )
    return rep
