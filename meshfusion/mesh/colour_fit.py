"""Vertex colours of a simplified mesh, fitted to the dense mesh's colours, with edge splits where a
colour boundary needs them.

A simplified mesh has few vertices, and a vertex colour is shared by every face around the vertex.
Sampling the dense mesh's colour at each simplified vertex (what stage 3 did before) loses any
colour boundary that runs along an edge: the flattened cube of "a white cube with a red front" has
8 corner vertices, each on the red front and on two white sides, so its front came out pink or
white. Here, instead:

1. ``fit_vertex_colours``: the vertex colours are the least-squares fit (the L2 projection) of the
   dense mesh's colour over the whole simplified surface, sampled at fixed barycentric points of
   every face and weighted by area. Each face gets its residual (mean |fit − source|).
2. ``refine_colour_boundaries``: faces whose residual is above a tolerance, and over which the
   source's colour spans at least a minimum contrast (so that colour noise is left alone), have
   their longest edge split at its midpoint (both faces beside the edge are split, so the mesh stays closed and
   manifold; the surface itself does not move), and the colours are fitted again. A few rounds
   narrow the band over which a colour boundary blends to about the length of the shortest edge
   split, and leave evenly coloured parts (a plain object) as they are.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

# Barycentric sample points of each face: its centroid, points towards the corners and towards the
# edge midpoints (fixed, so a fit is deterministic).
_BARY = np.array(
    [[1 / 3, 1 / 3, 1 / 3],
     [2 / 3, 1 / 6, 1 / 6], [1 / 6, 2 / 3, 1 / 6], [1 / 6, 1 / 6, 2 / 3],
     [0.45, 0.45, 0.10], [0.10, 0.45, 0.45], [0.45, 0.10, 0.45],
     [0.80, 0.10, 0.10], [0.10, 0.80, 0.10], [0.10, 0.10, 0.80]]
)  # [S, 3]

ColourSource = Callable[[np.ndarray], np.ndarray]  # points [n, 3] -> colours [n, C] in [0, 1] (C = 3 or 4)


@dataclass
class ColourFit:
    vertices: np.ndarray  # [V, 3] float64 (the input's, plus the midpoints of split edges)
    faces: np.ndarray  # [F, 3] int64, wound as the input
    colours: np.ndarray  # [V, C] float64 in [0, 1]
    residual: np.ndarray  # [F] mean |fitted − source colour| over each face's samples
    contrast: np.ndarray  # [F] largest per-channel range of the source over each face's samples and corners
    split_edges: int  # edges split over all rounds
    rounds: int  # rounds that split something


def fit_vertex_colours(
    vertices: np.ndarray, faces: np.ndarray, source: ColourSource
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(colours [V, C] in [0, 1], residual [F], contrast [F]) for vertices [V, 3] and faces [F, 3]:
    the area-weighted least-squares vertex colours of `source`, each face's mean absolute residual,
    and the largest per-channel range of the source over the face's samples and corners (both over
    the first 3 channels, RGB). A vertex
    that no face of positive area uses gets the source's colour at its position."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    v, f = np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64)
    n_f, n_s = len(f), len(_BARY)
    points = np.einsum("sk,fkc->fsc", _BARY, v[f]).reshape(-1, 3)  # [F·S, 3]
    target = np.asarray(source(points), dtype=np.float64)
    target = target.reshape(n_f, n_s, target.shape[-1])  # [F, S, C]
    at_vertices = np.asarray(source(v), dtype=np.float64)  # [V, C]
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)  # [F]
    row_weight = np.repeat(np.sqrt(area / n_s), n_s)  # [F·S]: squared, a sample weighs its share of the face's area
    # One row per sample (row fi·S + s), one entry per corner k of its face: column f[fi, k], value
    # _BARY[s, k] times the row's weight.
    rows = np.repeat(np.arange(n_f * n_s), 3)  # [F·S·3]
    cols = np.repeat(f, n_s, axis=0).reshape(-1)  # [F·S·3]
    vals = (np.tile(_BARY, (n_f, 1)) * row_weight[:, None]).reshape(-1)  # [F·S·3]
    a = sp.csr_matrix((vals, (rows, cols)), shape=(n_f * n_s, len(v)))
    b = target.reshape(n_f * n_s, -1) * row_weight[:, None]  # [F·S, C]
    ata = (a.T @ a).tocsc()
    used = ata.diagonal() > 0  # [V]
    ridge = 1e-9 * float(ata.diagonal()[used].mean()) if used.any() else 1.0  # unused vertices keep the system solvable
    colours = spla.splu(ata + ridge * sp.identity(len(v), format="csc")).solve(np.asarray(a.T @ b))
    colours[~used] = at_vertices[~used]
    colours = np.clip(colours, 0.0, 1.0)
    fitted = np.einsum("sk,fkc->fsc", _BARY, colours[f])  # [F, S, C]
    rgb = slice(0, 3)  # residual and contrast judge the colour; an alpha channel is fitted alongside
    residual = np.abs(fitted[..., rgb] - target[..., rgb]).mean(axis=(1, 2))  # [F]
    spread = np.concatenate([target[..., rgb], at_vertices[f][..., rgb]], axis=1)  # [F, S + 3, 3]: a boundary along an edge shows at its corners
    contrast = (spread.max(axis=1) - spread.min(axis=1)).max(axis=1)  # [F]
    return colours, residual, contrast


def _edge_faces(f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(edges [E, 2] sorted vertex pairs, edge_of [F, 3]: the edge index of corner p's edge p → p+1)."""
    pairs = np.sort(np.stack([f, np.roll(f, -1, axis=1)], axis=2), axis=2).reshape(-1, 2)  # [F·3, 2]
    edges, inverse = np.unique(pairs, axis=0, return_inverse=True)
    return edges, inverse.reshape(len(f), 3)


def split_edges(vertices: np.ndarray, faces: np.ndarray, edges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split each edge [E, 2] of a mesh (vertices [V, 3], faces [F, 3]) at its midpoint; every face
    beside it becomes two faces of the same winding. Raises ValueError when a face touches more
    than one of the edges (the caller chooses them so that none does)."""
    v, f = np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64).copy()
    if len(edges) == 0:
        return v, f
    all_edges, edge_of = _edge_faces(f)
    index = {(int(a), int(b)): i for i, (a, b) in enumerate(all_edges)}
    chosen = np.full(len(all_edges), -1, dtype=np.int64)  # [E_all]: the new midpoint vertex, or -1
    for j, (a, b) in enumerate(np.sort(np.asarray(edges, dtype=np.int64), axis=1)):
        chosen[index[(int(a), int(b))]] = len(v) + j
    mid_of = chosen[edge_of]  # [F, 3]
    if ((mid_of >= 0).sum(axis=1) > 1).any():
        raise ValueError("split_edges: a face touches more than one of the edges to split")
    v = np.concatenate([v, 0.5 * (v[edges[:, 0]] + v[edges[:, 1]])])
    hit, p = np.nonzero(mid_of >= 0)  # faces to split and the corner their split edge starts at
    u, w, x = f[hit, p], f[hit, (p + 1) % 3], f[hit, (p + 2) % 3]
    m = mid_of[hit, p]
    f[hit] = np.stack([u, m, x], axis=1)
    return v, np.concatenate([f, np.stack([m, w, x], axis=1)])


def _edges_to_split(
    v: np.ndarray, f: np.ndarray, wanted: np.ndarray, residual: np.ndarray, min_edge: float
) -> np.ndarray:
    """Edges [E, 2] to split: the longest edge of each wanted face (wanted [F] bool, residual [F]) if
    longer than min_edge, worst residual first, skipping any edge beside a face that an earlier
    choice already splits (so no face touches two)."""
    corner = v[f]  # [F, 3, 3]
    length = np.linalg.norm(corner[:, [1, 2, 0]] - corner, axis=2)  # [F, 3]: edge p runs from corner p to p+1
    longest = length.argmax(axis=1)  # [F]
    want = np.flatnonzero(wanted & (length.max(axis=1) > min_edge))
    if len(want) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    edges, edge_of = _edge_faces(f)
    order = np.argsort(edge_of.reshape(-1), kind="stable")
    face_of_slot = np.arange(len(f) * 3)[order] // 3  # faces sorted by edge
    start = np.searchsorted(edge_of.reshape(-1)[order], np.arange(len(edges) + 1))  # [E + 1]
    taken = np.zeros(len(f), dtype=bool)
    chosen = []
    for fi in want[np.argsort(-residual[want], kind="stable")]:
        e = int(edge_of[fi, longest[fi]])
        beside = face_of_slot[start[e]:start[e + 1]]
        if taken[beside].any():
            continue
        taken[beside] = True
        chosen.append(e)
    return edges[np.asarray(chosen, dtype=np.int64)]


def refine_colour_boundaries(
    vertices: np.ndarray,
    faces: np.ndarray,
    source: ColourSource,
    tol: float,
    min_contrast: float,
    min_edge: float,
    max_rounds: int = 6,
    max_faces: int | None = None,
) -> ColourFit:
    """Fitted vertex colours of a closed mesh (vertices [V, 3], faces [F, 3]), with longest-edge
    splits of the faces that cross a colour boundary: a residual above tol (mean absolute error per
    channel, colours in [0, 1]) where the source's colour spans at least min_contrast over the face
    (noise in an evenly coloured part spans less), until no such face is left, max_rounds have
    split, or a split would take the mesh over max_faces (a split adds two faces on a closed mesh)."""
    v, f = np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64)
    colours, residual, contrast = fit_vertex_colours(v, f, source)
    total, rounds = 0, 0
    for _ in range(max_rounds):
        edges = _edges_to_split(v, f, (residual > tol) & (contrast >= min_contrast), residual, min_edge)
        if max_faces is not None:
            edges = edges[: max(0, (max_faces - len(f)) // 2)]
        if len(edges) == 0:
            break
        v, f = split_edges(v, f, edges)
        colours, residual, contrast = fit_vertex_colours(v, f, source)
        total, rounds = total + len(edges), rounds + 1
    return ColourFit(vertices=v, faces=f, colours=colours, residual=residual, contrast=contrast, split_edges=total, rounds=rounds)
