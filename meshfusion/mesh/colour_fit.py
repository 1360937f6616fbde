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
2. ``refine_colour_boundaries``: faces whose residual is above a tolerance have their longest edge
   split at its midpoint (both faces beside the edge are split, so the mesh stays closed and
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

ColourSource = Callable[[np.ndarray], np.ndarray]  # points [n, 3] -> colours [n, 3] in [0, 1]


@dataclass
class ColourFit:
    vertices: np.ndarray  # [V, 3] float64 (the input's, plus the midpoints of split edges)
    faces: np.ndarray  # [F, 3] int64, wound as the input
    colours: np.ndarray  # [V, 3] float64 in [0, 1]
    residual: np.ndarray  # [F] mean |fitted − source colour| over each face's samples
    contrast: np.ndarray  # [F] largest per-channel range of the source colour over each face's samples and corners
    split_edges: int  # edges split over all rounds
    rounds: int  # rounds that split something


def fit_vertex_colours(vertices: np.ndarray, faces: np.ndarray, source: ColourSource) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(colours [V, 3] in [0, 1], residual [F], contrast [F]): the area-weighted least-squares vertex
    colours of `source`, each face's mean absolute residual, and the largest per-channel range of
    the source over the face's samples and corners."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    v, f = np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64)
    n_f, n_s = len(f), len(_BARY)
    points = np.einsum("sk,fkc->fsc", _BARY, v[f]).reshape(-1, 3)  # [F·S, 3]
    target = np.asarray(source(points), dtype=np.float64).reshape(n_f, n_s, 3)
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)  # [F]
    w = np.sqrt(np.maximum(area, 1e-30) / n_s)  # [F] row weight of each of the face's samples
    rows = np.repeat(np.arange(n_f * n_s), 3)
    cols = np.repeat(f, n_s, axis=0).reshape(-1)  # [F·S·3]: the face's 3 corners for each sample
    vals = (np.tile(_BARY, (n_f, 1)) * np.repeat(w, n_s)[:, None]).reshape(-1)
    a = sp.csr_matrix((vals, (rows, cols)), shape=(n_f * n_s, len(v)))
    b = target.reshape(-1, 3) * np.repeat(w, n_s)[:, None]
    ata = (a.T @ a).tocsc()
    ridge = 1e-9 * float(ata.diagonal().mean() or 1.0)  # vertices no face uses keep a solvable system
    colours = spla.splu(ata + ridge * sp.identity(len(v), format="csc")).solve(np.asarray(a.T @ b))
    colours = np.clip(colours, 0.0, 1.0)
    fitted = np.einsum("sk,fkc->fsc", _BARY, colours[f])  # [F, S, 3]
    residual = np.abs(fitted - target).mean(axis=(1, 2))  # [F]
    at_corners = np.asarray(source(v), dtype=np.float64)[f]  # [F, 3, 3]: a boundary along an edge shows at its corners
    spread = np.concatenate([target, at_corners], axis=1)  # [F, S + 3, 3]
    contrast = (spread.max(axis=1) - spread.min(axis=1)).max(axis=1)  # [F]
    return colours, residual, contrast


def split_edges(vertices: np.ndarray, faces: np.ndarray, edges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split each edge [E, 2] at its midpoint; every face beside it becomes two faces of the same winding.

    Each face may touch at most one of the edges (the caller chooses them so)."""
    v, f = np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64).copy()
    if len(edges) == 0:
        return v, f
    mid = len(v) + np.arange(len(edges))
    v = np.concatenate([v, 0.5 * (v[edges[:, 0]] + v[edges[:, 1]])])
    key = {(int(min(a, b)), int(max(a, b))): int(m) for (a, b), m in zip(edges, mid)}
    new = []
    for fi in range(len(f)):
        tri = f[fi]
        for p in range(3):
            u, w, x = int(tri[p]), int(tri[(p + 1) % 3]), int(tri[(p + 2) % 3])
            m = key.get((min(u, w), max(u, w)))
            if m is not None:
                f[fi] = (u, m, x)
                new.append((m, w, x))
                break
    if new:
        f = np.concatenate([f, np.asarray(new, dtype=np.int64)])
    return v, f


def _edges_to_split(v: np.ndarray, f: np.ndarray, wanted: np.ndarray, residual: np.ndarray, min_edge: float) -> np.ndarray:
    """The longest edge of each wanted face [F] bool (if longer than min_edge), worst residual first,
    skipping any edge beside a face that an earlier choice already splits."""
    corner = v[f]  # [F, 3, 3]
    length = np.linalg.norm(corner[:, [1, 2, 0]] - corner, axis=2)  # [F, 3]: edge p runs from corner p to p+1
    longest = length.argmax(axis=1)
    want = np.flatnonzero(wanted & (length.max(axis=1) > min_edge))
    if len(want) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    faces_of: dict[tuple[int, int], list[int]] = {}
    for fi, tri in enumerate(f):
        for p in range(3):
            a, b = int(tri[p]), int(tri[(p + 1) % 3])
            faces_of.setdefault((min(a, b), max(a, b)), []).append(fi)
    taken = np.zeros(len(f), dtype=bool)
    chosen = []
    for fi in want[np.argsort(-residual[want], kind="stable")]:
        p = int(longest[fi])
        a, b = int(f[fi, p]), int(f[fi, (p + 1) % 3])
        beside = faces_of[(min(a, b), max(a, b))]
        if taken[beside].any():
            continue
        taken[beside] = True
        chosen.append((a, b))
    return np.asarray(chosen, dtype=np.int64).reshape(-1, 2)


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
    """Fitted vertex colours, with longest-edge splits of the faces that cross a colour boundary: a
    residual above tol (mean absolute error per channel, colours in [0, 1]) where the source's
    colour spans at least min_contrast over the face (noise in an evenly coloured part spans less),
    until no such face is left, max_rounds have split, or a split would take the mesh over max_faces."""
    v, f = np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64)
    colours, residual, contrast = fit_vertex_colours(v, f, source)
    total, rounds = 0, 0
    for _ in range(max_rounds):
        edges = _edges_to_split(v, f, (residual > tol) & (contrast >= min_contrast), residual, min_edge)
        if max_faces is not None:  # each split adds two faces
            edges = edges[: max(0, (max_faces - len(f)) // 2)]
        if len(edges) == 0:
            break
        v, f = split_edges(v, f, edges)
        colours, residual, contrast = fit_vertex_colours(v, f, source)
        total, rounds = total + len(edges), rounds + 1
    return ColourFit(vertices=v, faces=f, colours=colours, residual=residual, contrast=contrast, split_edges=total, rounds=rounds)
