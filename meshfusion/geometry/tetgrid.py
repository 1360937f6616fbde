"""Tetrahedral grids for DMTet (Shen et al. 2021, §3.1; Magic3D §3.2 uses them for its fine stage).

Two grids, so that they can be compared (issue 6, item 1):

* :func:`regular_tet_grid` — a Kuhn / Freudenthal triangulation of a box: every cube of a
  regular ``res``³ lattice is cut into 6 tetrahedra along its main diagonal. Pure, vectorised
  numpy, deterministic.
* :func:`adaptive_tet_grid` — fTetWild (via ``pytetwild``) meshes the box with a sizing field:
  fine tetrahedra near a given surface (stage 1's coarse mesh), coarse ones far from it.
  fTetWild's output differs from run to run, so a stage that uses it must keep the grid in its
  checkpoint (:func:`tetgrid_to_tensors` / :func:`tetgrid_from_tensors`) and never regenerate it.

Conventions, shared by both grids and by :mod:`meshfusion.geometry.marching_tets`:

* ``tets`` are positively oriented: ``det(v1 - v0, v2 - v0, v3 - v0) > 0``.
* ``edges`` [E, 2] are unique, with ``edges[:, 0] < edges[:, 1]``.
* ``tet_edges`` [T, 6] index ``edges`` in the local order :data:`TET_EDGE_PAIRS`
  ``(0,1), (0,2), (0,3), (1,2), (1,3), (2,3)``.
* ``local_size`` [V] is the length of the shortest edge at each vertex; DMTet bounds the vertex
  offsets by a fraction of it (see :func:`bounded_deformation`) so that tets rarely invert.
"""

from __future__ import annotations

import itertools
import os
import sys
import tempfile
import types
from dataclasses import dataclass

import numpy as np

#: Local vertex pairs of a tet's 6 edges; ``tet_edges[:, k]`` is the edge ``TET_EDGE_PAIRS[k]``.
TET_EDGE_PAIRS: tuple[tuple[int, int], ...] = ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))


@dataclass
class TetGrid:
    """A tetrahedral grid (numpy arrays; see the module docstring for the conventions)."""

    vertices: np.ndarray  # [V, 3] float32
    tets: np.ndarray  # [T, 4] int64, positively oriented
    edges: np.ndarray  # [E, 2] int64, unique, edges[:, 0] < edges[:, 1]
    tet_edges: np.ndarray  # [T, 6] int64 into edges, local order TET_EDGE_PAIRS
    local_size: np.ndarray  # [V] float32, shortest incident edge length

    @property
    def num_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def num_tets(self) -> int:
        return int(self.tets.shape[0])

    def tet_volumes(self) -> np.ndarray:  # [T] float64, signed
        v = self.vertices.astype(np.float64)[self.tets]  # [T, 4, 3]
        a, b, c = v[:, 1] - v[:, 0], v[:, 2] - v[:, 0], v[:, 3] - v[:, 0]
        return np.einsum("ij,ij->i", np.cross(a, b), c) / 6.0

    def edge_lengths(self) -> np.ndarray:  # [E] float32
        return np.linalg.norm(self.vertices[self.edges[:, 1]] - self.vertices[self.edges[:, 0]], axis=1)


# ----------------------------------------------------------------------------------------------
# Regular (Kuhn / Freudenthal) grid
# ----------------------------------------------------------------------------------------------

def regular_tet_grid(res: int, bbox_min=(-1.0, -1.0, -1.0), bbox_max=(1.0, 1.0, 1.0)) -> TetGrid:
    """Kuhn triangulation of ``[bbox_min, bbox_max]`` with ``res`` cubes per axis (6 tets each).

    Vertices: ``(res + 1)³`` lattice points, index ``(i * n + j) * n + k`` for lattice point
    ``(i, j, k)``, ``n = res + 1``. Tet ``p`` of a cube with corner ``c`` is the monotone chain
    ``c, c + e_p0, c + e_p0 + e_p1, c + (1, 1, 1)`` for the permutation ``p`` of the axes; its
    volume has the sign of ``p``, so odd permutations swap their last two vertices.
    Every edge joins ``x`` and ``x + o`` for one of the 7 offsets ``o ∈ {0, 1}³ \\ {0}``, which
    gives the unique edges without sorting.
    """
    if res < 1:
        raise ValueError(f"res must be >= 1, got {res}")
    lo = np.asarray(bbox_min, dtype=np.float64)
    hi = np.asarray(bbox_max, dtype=np.float64)
    if lo.shape != (3,) or hi.shape != (3,) or np.any(hi <= lo):
        raise ValueError(f"need bbox_min < bbox_max (3 values each), got {bbox_min}, {bbox_max}")
    n = res + 1
    g = [np.linspace(lo[a], hi[a], n) for a in range(3)]
    vertices = np.stack(np.meshgrid(*g, indexing="ij"), axis=-1).reshape(-1, 3).astype(np.float32)  # [V, 3]

    stride = np.array([n * n, n, 1], dtype=np.int64)
    corner = np.arange(n, dtype=np.int64)[:-1]
    base = (corner[:, None, None] * stride[0] + corner[None, :, None] * stride[1] + corner[None, None, :]).reshape(-1)

    tets = []
    for perm in itertools.permutations(range(3)):
        chain = [base]
        for axis in perm:
            chain.append(chain[-1] + stride[axis])
        # Parity of the permutation = sign of det(e_p0, e_p1, e_p2) = sign of the tet volume.
        inversions = sum(1 for i in range(3) for j in range(i + 1, 3) if perm[i] > perm[j])
        if inversions % 2 == 1:
            chain[2], chain[3] = chain[3], chain[2]
        tets.append(np.stack(chain, axis=1))
    tets = np.concatenate(tets, axis=0)  # [T, 4], T = 6 res³

    # Unique edges: a dense id base * 7 + code(offset), compacted to the offsets that stay inside.
    offsets = np.array([[(c >> 2) & 1, (c >> 1) & 1, c & 1] for c in range(1, 8)], dtype=np.int64)  # [7, 3]
    ijk = np.stack(np.meshgrid(np.arange(n), np.arange(n), np.arange(n), indexing="ij"), -1).reshape(-1, 1, 3)
    valid = np.all(ijk + offsets[None] < n, axis=-1)  # [V, 7]
    dense_to_edge = np.full(valid.size, -1, dtype=np.int64)
    dense_to_edge[valid.reshape(-1)] = np.arange(int(valid.sum()))
    src = np.repeat(np.arange(n**3, dtype=np.int64), 7).reshape(-1, 7)
    dst = src + (offsets @ stride)[None]
    edges = np.stack([src[valid], dst[valid]], axis=1)  # [E, 2], src < dst

    # tet_edges: for each local pair, the lower (componentwise smaller) vertex is the base.
    tet_edges = np.empty((tets.shape[0], 6), dtype=np.int64)
    for k, (a, b) in enumerate(TET_EDGE_PAIRS):
        p, q = np.minimum(tets[:, a], tets[:, b]), np.maximum(tets[:, a], tets[:, b])
        d = q - p  # = offset @ stride, a unique code per offset
        code = (d // stride[0]) * 4 + ((d % stride[0]) // stride[1]) * 2 + (d % stride[1]) - 1
        tet_edges[:, k] = dense_to_edge[p * 7 + code]
    assert np.all(tet_edges >= 0)

    h = (hi - lo) / res
    local_size = np.full(n**3, h.min(), dtype=np.float32)  # the shortest edges are the axis edges
    return TetGrid(vertices, tets, edges, tet_edges, local_size)


# ----------------------------------------------------------------------------------------------
# Generic helpers (any tet mesh)
# ----------------------------------------------------------------------------------------------

def edges_from_tets(tets: np.ndarray, num_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Unique edges [E, 2] (sorted pairs) and ``tet_edges`` [T, 6] of an arbitrary tet mesh."""
    tets = np.asarray(tets, dtype=np.int64)
    pairs = np.stack([tets[:, [a, b]] for a, b in TET_EDGE_PAIRS], axis=1)  # [T, 6, 2]
    lo, hi = pairs.min(-1), pairs.max(-1)
    key = (lo * num_vertices + hi).reshape(-1)  # [6T]
    uniq, inverse = np.unique(key, return_inverse=True)
    edges = np.stack([uniq // num_vertices, uniq % num_vertices], axis=1)
    return edges, inverse.reshape(-1, 6)


def local_edge_size(vertices: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Shortest incident edge length per vertex [V] (inf for a vertex on no edge)."""
    length = np.linalg.norm(vertices[edges[:, 1]] - vertices[edges[:, 0]], axis=1).astype(np.float32)
    out = np.full(vertices.shape[0], np.inf, dtype=np.float32)
    np.minimum.at(out, edges[:, 0], length)
    np.minimum.at(out, edges[:, 1], length)
    return out


def tetgrid_from_arrays(vertices: np.ndarray, tets: np.ndarray) -> TetGrid:
    """Build a :class:`TetGrid` from raw vertices and tets: orients tets positively, finds edges."""
    vertices = np.ascontiguousarray(vertices, dtype=np.float32)
    tets = np.array(tets, dtype=np.int64)
    v = vertices.astype(np.float64)[tets]
    vol = np.einsum("ij,ij->i", np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), v[:, 3] - v[:, 0])
    neg = vol < 0
    tets[neg, 2], tets[neg, 3] = tets[neg, 3].copy(), tets[neg, 2].copy()
    edges, tet_edges = edges_from_tets(tets, vertices.shape[0])
    return TetGrid(vertices, tets, edges, tet_edges, local_edge_size(vertices, edges))


def bounded_deformation(raw_offsets, local_size, max_fraction: float = 0.5):
    """DMTet's bounded vertex offsets: ``max_fraction * local_size * tanh(raw)`` (torch, [V, 3]).

    DMTet (§3.1) keeps each vertex inside its neighbourhood so that tets rarely flip; with the
    default half of the shortest incident edge two neighbours can never swap along that edge.
    """
    import torch

    local_size = torch.as_tensor(local_size, dtype=raw_offsets.dtype, device=raw_offsets.device)
    return max_fraction * local_size[:, None] * torch.tanh(raw_offsets)  # [V, 3]


def neighbour_mean_operator(edges, n: int, dtype=None):
    """[n, n] sparse CSR matrix ``M`` with ``(M x)_v`` the mean of ``x`` over the vertices joined to
    ``v`` by ``edges`` [E, 2] (torch; 0 for a vertex without edges). Build it once per grid: one
    ``M @ x`` is ~20x faster on a CPU than the same mean by ``index_add`` (a 32³ Kuhn grid, [V, 4]).
    """
    import warnings

    import torch

    both = torch.cat([edges.t(), edges.t().flip(0)], dim=1)  # [2, 2E] each edge both ways
    dtype = dtype or torch.float32
    degree = torch.zeros(n, dtype=dtype, device=edges.device).index_add_(0, both[0], torch.ones(both.shape[1], dtype=dtype, device=edges.device))
    coo = torch.sparse_coo_tensor(both, 1.0 / degree[both[0]], (n, n), check_invariants=False).coalesce()
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Sparse CSR tensor support is in beta")
        return coo.to_sparse_csr()


def smooth_on_edges(values, edges, iterations: int, weight: float = 1.0, operator=None):
    """Diffuse per-vertex ``values`` [V, C] over the grid's ``edges`` [E, 2] (torch; no autograd needed).

    Each iteration replaces a vertex's value by ``(x + weight · mean of its neighbours) / (1 + weight)``:
    a few Jacobi steps towards ``(I + weight · L)⁻¹ x``, the preconditioner of "Large Steps in Inverse
    Rendering" (Nicolet et al. 2021). Applied to the gradient (SDS and regularisers) of DMTet's
    per-vertex SDF and offsets, it removes the vertex-scale noise that Adam's per-entry steps
    otherwise carve into the surface, and keeps the gradient's smooth part. A constant field is
    left unchanged. ``operator``: :func:`neighbour_mean_operator` of the same edges, to reuse.
    """
    if iterations <= 0:
        return values
    n = values.shape[0]
    mean = operator if operator is not None else neighbour_mean_operator(edges, n, values.dtype)
    x = values.reshape(n, -1)
    for _ in range(iterations):
        x = (x + weight * (mean @ x)) / (1 + weight)
    return x.reshape(values.shape)


# ----------------------------------------------------------------------------------------------
# Adaptive grid (pytetwild / fTetWild)
# ----------------------------------------------------------------------------------------------

def _import_pytetwild():
    """Import pytetwild, shielding its unconditional ``import pyvista``.

    pytetwild 0.4.2's package ``__init__`` imports ``_accessor``, which imports pyvista only to
    register a ``.tetwild`` accessor on ``pyvista.PolyData`` (and is a no-op when pyvista lacks
    ``register_dataset_accessor``). The array API we call, ``pytetwild.tetrahedralize``, never
    touches pyvista. Depending on pyvista would pull in VTK (~100 MB) for nothing, so when pyvista
    is not installed we put an empty stand-in module in ``sys.modules`` for the duration of this
    one import and remove it right after, so no other code ever sees a fake pyvista. When pyvista
    is installed it is used as is.
    """
    if "pytetwild" in sys.modules:
        return sys.modules["pytetwild"]
    try:
        import pyvista  # noqa: F401
    except ImportError:
        stub = types.ModuleType("pyvista")
        stub.__doc__ = "meshfusion stand-in: pytetwild imports pyvista only for an optional accessor"
        sys.modules["pyvista"] = stub
        try:
            import pytetwild
        finally:
            if sys.modules.get("pyvista") is stub:
                del sys.modules["pyvista"]
        return pytetwild
    import pytetwild

    return pytetwild


def _surface_distance(points: np.ndarray, surface_vertices: np.ndarray, surface_faces: np.ndarray,
                      samples: int = 20_000) -> np.ndarray:
    """Approximate unsigned distance [N] from points to a triangle surface (dense surface samples).

    Good to about the sample spacing, which is all a sizing field needs; seeded, so deterministic.
    """
    from scipy.spatial import cKDTree

    tri = surface_vertices[surface_faces].astype(np.float64)  # [F, 3, 3]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    rng = np.random.default_rng(0)
    face = rng.choice(len(tri), size=samples, p=area / area.sum())
    u, v = rng.random(samples), rng.random(samples)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tri[face]
    pts = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    pts = np.concatenate([pts, surface_vertices.astype(np.float64)], axis=0)
    dist, _ = cKDTree(pts).query(points)
    return dist


def adaptive_tet_grid(
    surface_vertices: np.ndarray,
    surface_faces: np.ndarray,
    bbox_min=(-1.0, -1.0, -1.0),
    bbox_max=(1.0, 1.0, 1.0),
    fine_edge: float = 0.03,
    coarse_edge: float = 0.15,
    band: float | None = None,
    num_threads: int = 2,
    num_opt_iter: int = 80,
) -> TetGrid:
    """Tetrahedralise the box with fTetWild, fine (``fine_edge``) near a surface, coarse far away.

    The surface (e.g. stage 1's marching-cubes mesh, [Vs, 3] / [Fs, 3]) is *not* inserted into the
    mesh: the grid fills the whole box, as DMTet needs, and the surface only shapes fTetWild's
    sizing field (its ``bg_vertices`` / ``bg_tets`` / ``bg_values`` arguments). The field lives on
    a regular background grid of spacing ≈ ``fine_edge``; its target edge length is ``fine_edge``
    within ``band`` (default ``3 * fine_edge``) of the surface and grows linearly with the
    distance beyond it, up to ``coarse_edge``.

    fTetWild is not deterministic (its output differs run to run): keep the result in the
    checkpoint. It writes ``__tracked_surface.stl`` into the current folder, so it runs in a
    temporary folder here. Cost on 2 cores: a few seconds for ~100k tets.
    """
    if not 0 < fine_edge <= coarse_edge:
        raise ValueError(f"need 0 < fine_edge <= coarse_edge, got {fine_edge}, {coarse_edge}")
    lo = np.asarray(bbox_min, dtype=np.float64)
    hi = np.asarray(bbox_max, dtype=np.float64)
    if lo.shape != (3,) or hi.shape != (3,) or np.any(hi <= lo):
        raise ValueError(f"need bbox_min < bbox_max (3 values each), got {bbox_min}, {bbox_max}")
    surface_vertices = np.asarray(surface_vertices, dtype=np.float64)
    surface_faces = np.asarray(surface_faces, dtype=np.int64)
    band = 3.0 * fine_edge if band is None else band

    # The box's 12 triangles, outward.
    corners = np.array(list(itertools.product(*zip(lo, hi))), dtype=np.float64)  # [8, 3], bit i*4+j*2+k
    box_faces = np.array([
        [0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5],  # x = lo, x = hi
        [0, 4, 5], [0, 5, 1], [2, 3, 7], [2, 7, 6],  # y = lo, y = hi
        [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3],  # z = lo, z = hi
    ], dtype=np.int32)

    # Sizing field on a regular background grid a little larger than the box (fTetWild falls back
    # to the global edge length outside it).
    pad = 0.05 * (hi - lo)
    bg_res = int(np.clip(np.ceil((hi - lo + 2 * pad).max() / fine_edge), 4, 96))
    bg = regular_tet_grid(bg_res, lo - pad, hi + pad)
    dist = _surface_distance(bg.vertices.astype(np.float64), surface_vertices, surface_faces)
    bg_values = np.clip(fine_edge + (dist - band), fine_edge, coarse_edge)

    pytetwild = _import_pytetwild()
    cwd = os.getcwd()
    with tempfile.TemporaryDirectory(prefix="meshfusion_tetwild_") as tmp:
        os.chdir(tmp)  # fTetWild writes __tracked_surface.stl into the cwd
        try:
            vertices, tets = pytetwild.tetrahedralize(
                corners, box_faces, edge_length_abs=coarse_edge, optimize=True, simplify=True,
                num_threads=num_threads, num_opt_iter=num_opt_iter, quiet=True,
                bg_vertices=bg.vertices.astype(np.float64), bg_tets=bg.tets.astype(np.int32),
                bg_values=bg_values.astype(np.float64),
            )
        finally:
            os.chdir(cwd)
    return tetgrid_from_arrays(vertices, tets)


# ----------------------------------------------------------------------------------------------
# Checkpoint round trip
# ----------------------------------------------------------------------------------------------

_TENSOR_KEYS = ("vertices", "tets", "edges", "tet_edges", "local_size")


def tetgrid_to_tensors(grid: TetGrid, prefix: str = "tetgrid.") -> dict:
    """Flat ``{name: torch.Tensor}`` for a safetensors checkpoint (contiguous, CPU)."""
    import torch

    return {prefix + k: torch.from_numpy(np.ascontiguousarray(getattr(grid, k))) for k in _TENSOR_KEYS}


def tetgrid_from_tensors(tensors: dict, prefix: str = "tetgrid.") -> TetGrid:
    """Inverse of :func:`tetgrid_to_tensors`; raises ``KeyError`` naming a missing key."""
    missing = [prefix + k for k in _TENSOR_KEYS if prefix + k not in tensors]
    if missing:
        raise KeyError(f"tet grid checkpoint is missing {missing}")
    arr = {k: tensors[prefix + k].detach().cpu().numpy() for k in _TENSOR_KEYS}
    return TetGrid(
        vertices=arr["vertices"].astype(np.float32),
        tets=arr["tets"].astype(np.int64),
        edges=arr["edges"].astype(np.int64),
        tet_edges=arr["tet_edges"].astype(np.int64),
        local_size=arr["local_size"].astype(np.float32),
    )
