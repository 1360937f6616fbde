"""Vertex colours for the parts of a mesh that no training camera sees, filled from the parts they see.

Score distillation only shapes the colour of what the cameras see. The toy world's cameras
(toyworld.md) sit between −10° and 80° of elevation at a distance of 2–2.6, so they never see a
cube's bottom face from the front: its colour is whatever the colour field held there before the
run (on the default cubes of the thirty-third session: light streaks over the blue cube's bottom,
5% of its vertices more than 0.3 off its body colour), and stage 3 then splits faces to follow
those streaks (a plain cube with 74–106 faces instead of 12).

1. ``seen_vertices``: a vertex is seen when some camera position lies in front of it, at more than
   ``min_cos`` (cosine between the vertex normal and the direction to the camera). Occlusion is not
   tested, so a vertex hidden behind another part of the mesh counts as seen: the test only ever
   leaves colours as they are where it is unsure. The normals are smoothed first
   (``smoothed_normals``); small seen islands inside the unseen part count as unseen
   (``without_small_islands``), and so does a rim a few rings wide around it (``without_margin``).
2. ``fill_unseen_colours``: the unseen vertices get the harmonic interpolation of the seen vertices'
   colours over the mesh's edges (each unseen vertex the mean of its neighbours, the seen ones
   fixed), so a plain cube's bottom takes its sides' colour and a marked cube's bottom blends
   its sides'. An unseen part with no seen vertex around it (an inner shell) keeps its colours.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from meshfusion.mesh.planar import vertex_adjacency

# A vertex is unseen when every camera sees it at more than 63° from its normal (a cosine of 0.45;
# such a surface shows under half its area's worth of pixels), with its normal smoothed over
# NORMAL_ROUNDS rings (about 0.1 world units on stage 1's and stage 2's meshes) so that SDS's bumps do
# not turn a bottom face towards a low camera. Measured on the thirty-third session's default meshes
# of the 42 plain prompts and the marked cube, with stage 3 run on each (docs/stage3_colour.md):
# cosine 0.1 counted 15% of the blue cube's off-colour bottom as unseen; after stages 1+2+3 the mean
# face count went 268 → 256 / 249 and the mean albedo error 0.1033 → 0.1023 / 0.1006 at 0.3 / 0.45,
# and 232 and 0.0957 at 0.45 with the MARGIN_ROUNDS rim.
MIN_COS = 0.45
NORMAL_ROUNDS = 5
# Seen vertices in islands smaller than this share of the mesh's vertices, inside the unseen part,
# count as unseen: a bump on the cube's bottom that faces a low camera keeps a streak's light blue,
# which the fill then spreads over the bottom (at a cosine of 0.3 the blue cube kept 46 faces after
# stage 3 without this rule, 28 with it).
MIN_SEEN_ISLAND = 0.01
# The seen rim around the unseen part, this many rings wide, is filled too: the low cameras see it
# only at grazing angles, and its colour was off like the unseen part's (the default pyramids'
# lower side edges pale, so their bases came out pale, and stage 3 split faces along them).
MARGIN_ROUNDS = 3


@dataclass
class FilledColours:
    colours: np.ndarray  # [V, C] float64, the seen vertices' as given
    seen: np.ndarray  # [V] bool
    filled: int  # unseen vertices whose colour was interpolated


def seen_vertices(vertices: np.ndarray, normals: np.ndarray, camera_positions: np.ndarray, min_cos: float = MIN_COS) -> np.ndarray:
    """[V] bool: some camera (positions [C, 3]) lies in front of the vertex (vertices [V, 3], unit
    normals [V, 3]) at a cosine above ``min_cos``. Occlusion is not tested."""
    v = np.asarray(vertices, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    best = np.full(len(v), -np.inf)
    for c in np.asarray(camera_positions, dtype=np.float64):  # [3]: C is small, V may be large
        d = c[None, :] - v  # [V, 3]
        cos = np.einsum("vk,vk->v", n, d) / np.maximum(np.linalg.norm(d, axis=1), 1e-12)
        np.maximum(best, cos, out=best)
    return best > min_cos


def smoothed_normals(normals: np.ndarray, adjacency, rounds: int) -> np.ndarray:
    """Unit vertex normals [V, 3] averaged with their neighbours' ``rounds`` times (``adjacency`` from
    ``meshfusion.mesh.planar.vertex_adjacency``), so that SDS's bumps do not turn a bottom face
    towards a low camera."""
    import scipy.sparse as sp

    n = np.asarray(normals, dtype=np.float64)
    degree = np.asarray(adjacency.sum(axis=1)).ravel()
    mean = sp.diags(1.0 / np.maximum(degree, 1.0)) @ (adjacency + sp.identity(adjacency.shape[0]))
    for _ in range(rounds):
        n = mean @ n
        n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    return n


def without_small_islands(adjacency, seen: np.ndarray, min_share: float) -> np.ndarray:
    """``seen`` [V] bool without its connected parts (over the adjacency's edges) of fewer than
    ``min_share`` of the vertices."""
    import scipy.sparse.csgraph as csgraph

    index = np.flatnonzero(seen)
    if len(index) == 0:
        return seen
    _, label = csgraph.connected_components(adjacency[index][:, index], directed=False)
    sizes = np.bincount(label)
    out = np.zeros_like(seen)
    out[index[sizes[label] >= min_share * len(seen)]] = True
    return out


def without_margin(adjacency, seen: np.ndarray, rounds: int) -> np.ndarray:
    """``seen`` [V] bool less the seen vertices within ``rounds`` edges of an unseen one (``seen`` as
    it is when that would leave nothing seen)."""
    unseen = ~seen
    for _ in range(rounds):
        unseen = unseen | (adjacency @ unseen.astype(np.float64) > 0)
    return seen if unseen.all() else ~unseen


def fill_unseen_colours(adjacency, colours: np.ndarray, seen: np.ndarray) -> FilledColours:
    """Harmonic interpolation of the seen vertices' colours into the unseen ones over the mesh's
    edges (``adjacency`` from ``meshfusion.mesh.planar.vertex_adjacency``); colours [V, C]; seen [V]
    bool. Unseen vertices that no path through unseen vertices joins to a seen one keep their colours."""
    import scipy.sparse as sp
    import scipy.sparse.csgraph as csgraph
    import scipy.sparse.linalg as spla

    colours = np.asarray(colours, dtype=np.float64)
    seen = np.asarray(seen, dtype=bool)
    unseen = np.flatnonzero(~seen)
    if len(unseen) == 0 or not seen.any():
        return FilledColours(colours.copy(), seen, 0)
    # Unseen vertices joined (through unseen vertices) to a seen one: the others keep their colours.
    from_unseen = adjacency[unseen]  # [U, V]
    _, label = csgraph.connected_components(from_unseen[:, unseen], directed=False)
    touches_seen = np.asarray(from_unseen[:, np.flatnonzero(seen)].sum(axis=1)).ravel() > 0  # [U]
    fill = unseen[np.isin(label, np.unique(label[touches_seen]))]
    if len(fill) == 0:
        return FilledColours(colours.copy(), seen, 0)
    fixed = np.ones(len(colours), dtype=bool)
    fixed[fill] = False
    degree = np.asarray(adjacency.sum(axis=1)).ravel()
    rows = (sp.diags(degree) - adjacency).tocsr()[fill]  # the graph Laplacian's rows of the filled vertices
    a = rows[:, fill].tocsc()  # non-singular: every component touches a fixed vertex
    b = -(rows[:, np.flatnonzero(fixed)] @ colours[fixed])  # [U', C]
    out = colours.copy()
    out[fill] = np.asarray(spla.splu(a).solve(np.asarray(b)))
    return FilledColours(out, seen, int(len(fill)))


def fill_unseen_mesh_colours(mesh, camera_positions: np.ndarray, min_cos: float = MIN_COS) -> int:
    """``fill_unseen_colours`` on a trimesh.Trimesh with vertex colours (RGBA uint8), in place. Seen
    is ``seen_vertices`` with the area-weighted vertex normals smoothed over NORMAL_ROUNDS rings,
    less the seen islands under MIN_SEEN_ISLAND of the vertices and the MARGIN_ROUNDS rim around the
    unseen part. Returns the number of vertices filled."""
    adjacency = vertex_adjacency(np.asarray(mesh.faces, dtype=np.int64), len(mesh.vertices))
    normals = smoothed_normals(np.asarray(mesh.vertex_normals), adjacency, NORMAL_ROUNDS)
    seen = without_small_islands(adjacency, seen_vertices(np.asarray(mesh.vertices), normals, camera_positions, min_cos), MIN_SEEN_ISLAND)
    seen = without_margin(adjacency, seen, MARGIN_ROUNDS)
    result = fill_unseen_colours(adjacency, np.asarray(mesh.visual.vertex_colors, dtype=np.float64), seen)
    if result.filled:
        mesh.visual.vertex_colors = np.clip(np.round(result.colours), 0, 255).astype(np.uint8)
    return result.filled


__all__ = [
    "MIN_COS",
    "NORMAL_ROUNDS",
    "MIN_SEEN_ISLAND",
    "MARGIN_ROUNDS",
    "FilledColours",
    "smoothed_normals",
    "seen_vertices",
    "without_small_islands",
    "without_margin",
    "fill_unseen_colours",
    "fill_unseen_mesh_colours",
]
