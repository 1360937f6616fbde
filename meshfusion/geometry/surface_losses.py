"""Losses and helpers on triangle surfaces extracted from a tet grid (DMTet refinement, stage 2)."""

from __future__ import annotations

import torch


def vertex_normals(v: torch.Tensor, f: torch.Tensor) -> torch.Tensor:
    """Area-weighted vertex normals [V, 3] of a triangle mesh (faces counter-clockwise from outside)."""
    fn = torch.linalg.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # [F, 3], |fn| = 2·area
    n = torch.zeros_like(v).index_add_(0, f.reshape(-1), fn.repeat_interleave(3, dim=0))
    return n / n.norm(dim=-1, keepdim=True).clamp_min(1e-12)


def face_adjacency(f: torch.Tensor) -> torch.Tensor:
    """Pairs of faces sharing an edge [P, 2] (each interior edge once)."""
    e = torch.cat([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]).sort(dim=1).values  # [3F, 2]
    face = torch.arange(f.shape[0], device=f.device).repeat(3)
    key = e[:, 0] * (int(e.max()) + 1) + e[:, 1]
    order = key.argsort()
    key, face = key[order], face[order]
    same = key[1:] == key[:-1]
    return torch.stack([face[:-1][same], face[1:][same]], dim=1)


def normal_consistency_loss(v: torch.Tensor, f: torch.Tensor, adjacency: torch.Tensor) -> torch.Tensor:
    fn = torch.linalg.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    fn = fn / fn.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    return (1 - (fn[adjacency[:, 0]] * fn[adjacency[:, 1]]).sum(-1)).mean()


def laplacian_loss(v: torch.Tensor, f: torch.Tensor) -> torch.Tensor:
    """Uniform Laplacian: squared distance of each vertex to the mean of its neighbours."""
    e = torch.cat([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e = torch.cat([e, e.flip(1)])
    total = torch.zeros_like(v).index_add_(0, e[:, 0], v[e[:, 1]])
    count = torch.zeros(v.shape[0], device=v.device).index_add_(0, e[:, 0], torch.ones(e.shape[0], device=v.device))
    return ((v - total / count.clamp_min(1)[:, None]) ** 2).sum(-1).mean()


def enclosed_volume(v: torch.Tensor, f: torch.Tensor) -> torch.Tensor:
    """Volume enclosed by a closed mesh [V, 3], [F, 3] (faces counter-clockwise from outside): the sum of the
    signed volumes of the tetrahedra from the origin to each face (the divergence theorem)."""
    return (v[f[:, 0]] * torch.linalg.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6.0


def sdf_sign_loss(sdf: torch.Tensor, edges: torch.Tensor) -> torch.Tensor:
    """Fantasia3D/Magic3D's SDF regulariser: BCE between sigmoid(sdf_a) and sign(sdf_b) on crossing edges."""
    a, b = sdf[edges[:, 0]], sdf[edges[:, 1]]
    crossing = (a > 0) != (b > 0)
    if not crossing.any():
        return sdf.sum() * 0
    a, b = a[crossing], b[crossing]
    bce = torch.nn.functional.binary_cross_entropy_with_logits
    return bce(a, (b > 0).float()) + bce(b, (a > 0).float())
