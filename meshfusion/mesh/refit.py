"""Refit a simplified mesh's vertices to the dense surface it came from.

Error-bounded simplification keeps every point within the bound, but it does not centre the coarse
surface on the dense one: on a convex patch a simplified mesh's faces are chords, so the whole
coarse surface sits inside the dense one (a 290-face sphere about 0.0015 inside the stage-2 mesh).
`refit_to_surface` moves the vertices, with the faces unchanged, to lower the two-sided mean squared
distance between the two surfaces: points sampled on each surface are paired with their closest point
on the other, the vertex positions that best match those pairs are one sparse linear least-squares
solve, and the pairs are found again from the new positions for a few rounds (a Chamfer ICP).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from meshfusion.mesh.distance import SurfaceQuery, sample_surface, sample_surface_faces

REFIT_ROUNDS = 4
REFIT_SAMPLES = 20000  # samples per surface and round
# Damping towards the current positions, as a fraction of the mean diagonal of the normal equations:
# it keeps a vertex that few samples see (a sliver's) from drifting along the surface.
REFIT_DAMPING = 0.05
# A vertex this near a plane (a fraction of the mesh's diagonal) is on it: after flattening and the
# second simplification, flat sides' vertices lie up to 1e-4 of the diagonal off their planes.
PLANE_TOLERANCE = 2e-4


@dataclass
class RefitResult:
    vertices: np.ndarray  # [V, 3] float64: the refitted positions (the input's where nothing moved)
    mean_distance_before: float  # two-sided mean distance to the dense surface, before
    mean_distance_after: float  # and after
    max_move: float  # the largest vertex move


def _bary_rows(faces: np.ndarray, face_ids: np.ndarray, bary: np.ndarray, n_vertices: int):
    """The sparse [n, V] matrix whose row i gives sample i (face_ids [n], bary [n, 3] in faces [F, 3])
    as its face's barycentric blend of the vertices."""
    import scipy.sparse as sp

    n = len(face_ids)
    rows = np.repeat(np.arange(n), 3)
    return sp.csr_matrix((bary.ravel(), (rows, faces[face_ids].ravel())), shape=(n, n_vertices))


def _uniform_bary(n: int, rng: np.random.Generator) -> np.ndarray:
    s, r = np.sqrt(rng.random(n)), rng.random(n)
    return np.stack([1 - s, s * (1 - r), s * r], axis=1)  # [n, 3]


def two_sided_mean_distance(v: np.ndarray, f: np.ndarray, dense: SurfaceQuery, dense_points: np.ndarray,
                            n: int = REFIT_SAMPLES, seed: int = 0) -> float:
    """Mean of the two one-sided mean distances between (v [V, 3], f [F, 3]) and the dense surface
    (its query, and dense_points [N, 3] sampled on it)."""
    to_coarse = SurfaceQuery(v, f).distances(dense_points)
    to_dense = dense.distances(sample_surface(v, f, n, seed))
    return float(0.5 * (to_coarse.mean() + to_dense.mean()))


def _vertex_bases(v: np.ndarray, planes: np.ndarray | None, movable: np.ndarray, tol: float) -> list[np.ndarray]:
    """Per vertex, an orthonormal basis [3, k] of the directions it may move in: none where it is
    not movable, the directions within every plane of `planes` ([R, 4]: n, d with n · x = d) it
    lies on (within tol), all three otherwise."""
    on = np.zeros((len(v), 0), dtype=bool)
    if planes is not None and len(planes):
        on = np.abs(v @ planes[:, :3].T - planes[:, 3]) <= tol  # [V, R]
    bases = []
    for i in range(len(v)):
        if not movable[i]:
            bases.append(np.zeros((3, 0)))
            continue
        normals = planes[on[i], :3] if on.shape[1] else np.zeros((0, 3))
        if len(normals) == 0:
            bases.append(np.eye(3))
            continue
        _, s, vt = np.linalg.svd(normals, full_matrices=True)
        rank = int((s > 1e-3).sum())
        bases.append(vt[rank:].T)  # [3, 3 - rank]
    return bases


def mean_distance(v: np.ndarray, f: np.ndarray, dense_v: np.ndarray, dense_f: np.ndarray,
                  n: int = REFIT_SAMPLES, seed: int = 0) -> float:
    """two_sided_mean_distance of (v [V, 3], f [F, 3]) to (dense_v [Vd, 3], dense_f [Fd, 3]), its
    samples and query made here (seeded as in refit_to_surface)."""
    dense = SurfaceQuery(dense_v, dense_f)
    return two_sided_mean_distance(v, f, dense, sample_surface(dense_v, dense_f, n, seed), n, seed + 1)


def refit_to_surface(v: np.ndarray, f: np.ndarray, dense_v: np.ndarray, dense_f: np.ndarray,
                     movable: np.ndarray | None = None, planes: np.ndarray | None = None,
                     rounds: int = REFIT_ROUNDS, n: int = REFIT_SAMPLES, seed: int = 0) -> RefitResult:
    """Vertices of (v [V, 3], f [F, 3]) moved to lower the two-sided mean squared distance to
    (dense_v, dense_f). `movable` [V] bool keeps the others where they are (all move when None);
    a vertex on one of `planes` ([R, 4]: unit normal n and offset d, n · x = d) moves only within
    it, on two only along their line, on three not at all. The connectivity is unchanged; the
    caller checks that the result is still valid."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    v = np.asarray(v, dtype=np.float64)
    f = np.asarray(f, dtype=np.int64)
    movable = np.ones(len(v), dtype=bool) if movable is None else np.asarray(movable, dtype=bool)
    diag = float(np.linalg.norm(np.ptp(v, axis=0))) if len(v) else 0.0
    bases = _vertex_bases(v, planes, movable, PLANE_TOLERANCE * max(diag, 1e-30))
    dofs = np.array([b.shape[1] for b in bases], dtype=np.int64)
    # S [3V, D]: vertex i's xyz = its start + its basis times its own unknowns
    col0 = np.concatenate([[0], np.cumsum(dofs)])
    rows = np.concatenate([np.repeat(3 * i + np.arange(3), b.shape[1]) for i, b in enumerate(bases)] or [np.zeros(0, int)])
    cols = np.concatenate([np.tile(col0[i] + np.arange(b.shape[1]), 3) for i, b in enumerate(bases)] or [np.zeros(0, int)])
    vals = np.concatenate([b.ravel() for b in bases] or [np.zeros(0)])
    s_mat = sp.csc_matrix((vals, (rows, cols)), shape=(3 * len(v), int(col0[-1])))
    dense = SurfaceQuery(dense_v, dense_f)
    dense_points = sample_surface(dense_v, dense_f, n, seed)
    before = two_sided_mean_distance(v, f, dense, dense_points, n, seed + 1)
    cur = v.copy()
    rng = np.random.default_rng(seed + 2)
    if col0[-1] > 0:
        for _ in range(rounds):
            # dense samples -> their closest points on the coarse surface (linear in its vertices)
            _, fid, bary = SurfaceQuery(cur, f).closest(dense_points)
            a1 = _bary_rows(f, fid, bary, len(cur))
            # coarse samples (fixed barycentrics) -> their closest points on the dense surface
            _, cfid = sample_surface_faces(cur, f, n, int(rng.integers(1 << 30)))
            cb = _uniform_bary(len(cfid), rng)
            a2 = _bary_rows(f, cfid, cb, len(cur))
            q = np.einsum("nk,nkd->nd", cb, cur[f[cfid]])
            _, dfid, dbary = dense.closest(q)
            targets2 = np.einsum("nk,nkd->nd", dbary, dense.vertices[dense.faces[dfid]])
            a = sp.vstack([a1 / np.sqrt(len(dense_points)), a2 / np.sqrt(len(q))]).tocsr()
            b = np.vstack([dense_points / np.sqrt(len(dense_points)), targets2 / np.sqrt(len(q))])
            # per coordinate the same [n, V] matrix: the normal equations in xyz are kron(AᵀA, I3)
            ata = (a.T @ a).tocsr()
            m3 = sp.kron(ata, sp.identity(3), format="csr")
            atr = (a.T @ (b - a @ cur)).ravel()  # [3V]: the gradient at the current positions
            m = (s_mat.T @ m3 @ s_mat).tocsc()
            lam = REFIT_DAMPING * float(m.diagonal().mean())
            m = m + lam * sp.identity(m.shape[0], format="csc")
            u = spla.spsolve(m, s_mat.T @ atr)
            cur = cur + (s_mat @ u).reshape(-1, 3)
    after = two_sided_mean_distance(cur, f, dense, dense_points, n, seed + 1)
    move = float(np.linalg.norm(cur - v, axis=1).max()) if len(v) else 0.0
    return RefitResult(cur, before, after, move)
