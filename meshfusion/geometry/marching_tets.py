"""Differentiable marching tetrahedra (DMTet, Shen et al. 2021, §3.1.2; as kaolin / nvdiffrec do it).

Sign convention: ``sdf < 0`` is inside, ``sdf >= 0`` outside. A grid edge whose ends have
different signs carries one mesh vertex, at the linear zero crossing

    p = v_a + t (v_b - v_a),   t = s_a / (s_a - s_b)            (DMTet eq. 2)

which is differentiable in both the (deformed) grid vertices and the SDF. Because the vertex
belongs to the *grid edge*, every tet sharing that edge reuses it, so the mesh is watertight
wherever the surface stays inside the grid. Each mixed tet emits 1 triangle (one vertex on the
other side of the others) or 2 (a 2 | 2 split; the quad's diagonal lies inside the tet, so the
neighbours never need to agree on it). Triangles are wound counter-clockwise seen from outside,
i.e. their normals point from the ``sdf < 0`` side to the ``sdf >= 0`` side, for positively
oriented tets (see :mod:`meshfusion.geometry.tetgrid`).

The 16-case table is built at import from a reference tet rather than typed in: each triangle
is oriented by checking its normal against (outside centroid − inside centroid). That
orientation is invariant under any orientation-preserving affine map and under moving the
crossings along their edges, so it holds for every positively oriented tet.
"""

from __future__ import annotations

import numpy as np
import torch

from meshfusion.geometry.tetgrid import TET_EDGE_PAIRS

_EDGE_ID = {pair: k for k, pair in enumerate(TET_EDGE_PAIRS)}


def _local_edge(a: int, b: int) -> int:
    return _EDGE_ID[(min(a, b), max(a, b))]


def _build_tables() -> tuple[np.ndarray, np.ndarray]:
    """``triangle_table`` [16, 6] (local edge ids, -1 padded) and ``num_triangles`` [16]."""
    ref = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])  # positive volume
    table = -np.ones((16, 6), dtype=np.int64)
    count = np.zeros(16, dtype=np.int64)
    for case in range(16):
        inside = [i for i in range(4) if (case >> i) & 1]
        outside = [i for i in range(4) if not (case >> i) & 1]
        if len(inside) in (1, 3):
            lone = inside[0] if len(inside) == 1 else outside[0]
            others = [i for i in range(4) if i != lone]
            tris = [[_local_edge(lone, o) for o in others]]
        elif len(inside) == 2:
            (i, j), (k, m) = inside, outside
            # The four crossings form the cycle ik -> im -> jm -> jk.
            quad = [_local_edge(i, k), _local_edge(i, m), _local_edge(j, m), _local_edge(j, k)]
            tris = [[quad[0], quad[1], quad[2]], [quad[0], quad[2], quad[3]]]
        else:
            continue
        direction = ref[outside].mean(0) - ref[inside].mean(0)
        for t, tri in enumerate(tris):
            p = [ref[list(TET_EDGE_PAIRS[e])].mean(0) for e in tri]  # crossings at edge midpoints
            if np.dot(np.cross(p[1] - p[0], p[2] - p[0]), direction) < 0:
                tri = [tri[0], tri[2], tri[1]]
            table[case, 3 * t : 3 * t + 3] = tri
        count[case] = len(tris)
    return table, count


TRIANGLE_TABLE_NP, NUM_TRIANGLES_NP = _build_tables()
_TABLE_CACHE: dict[torch.device, tuple[torch.Tensor, torch.Tensor]] = {}


def _tables(device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    if device not in _TABLE_CACHE:
        _TABLE_CACHE[device] = (torch.from_numpy(TRIANGLE_TABLE_NP).to(device),
                                torch.from_numpy(NUM_TRIANGLES_NP).to(device))
    return _TABLE_CACHE[device]


def marching_tets(
    vertices: torch.Tensor,  # [V, 3] deformed grid vertices
    sdf: torch.Tensor,  # [V]
    tets: torch.Tensor,  # [T, 4] int64, positively oriented
    edges: torch.Tensor,  # [E, 2] int64, unique
    tet_edges: torch.Tensor,  # [T, 6] int64 into edges, order TET_EDGE_PAIRS
    return_edge_index: bool = False,
):
    """Extract the ``sdf = 0`` surface: ``(mesh_vertices [M, 3], faces [F, 3] int64)``.

    Differentiable w.r.t. ``vertices`` and ``sdf``. Every returned vertex is used by a face.
    With ``return_edge_index=True`` also returns ``edge_index`` [M]: the grid edge each mesh
    vertex lies on (e.g. for DMTet's SDF sign regulariser or per-edge attributes).
    The mesh is closed unless the surface reaches the grid's boundary.
    """
    device = vertices.device
    table, num_tri = _tables(device)
    inside = sdf < 0  # [V]
    weights = torch.tensor([1, 2, 4, 8], device=device)
    case = (inside[tets].long() * weights).sum(-1)  # [T]

    crossing = inside[edges[:, 0]] != inside[edges[:, 1]]  # [E]
    edge_index = crossing.nonzero()[:, 0]  # [M]
    edge_to_vertex = torch.full((edges.shape[0],), -1, dtype=torch.long, device=device)
    edge_to_vertex[edge_index] = torch.arange(edge_index.shape[0], device=device)

    a, b = edges[edge_index, 0], edges[edge_index, 1]  # [M]
    s_a, s_b = sdf[a], sdf[b]
    t = s_a / (s_a - s_b)  # [M] in [0, 1]: signs differ, so the denominator is non-zero
    mesh_vertices = vertices[a] + t[:, None] * (vertices[b] - vertices[a])  # [M, 3]

    n_tri = num_tri[case]  # [T]
    faces = []
    for k in (1, 2):
        sel = (n_tri >= k).nonzero()[:, 0]  # tets with a k-th triangle
        local = table[case[sel], 3 * (k - 1) : 3 * k]  # [S, 3] local edge ids
        grid_edge = torch.gather(tet_edges[sel], 1, local)  # [S, 3]
        faces.append(edge_to_vertex[grid_edge])
    faces = torch.cat(faces, dim=0)  # [F, 3]
    if return_edge_index:
        return mesh_vertices, faces, edge_index
    return mesh_vertices, faces
