"""Self-intersection detection: pairs of triangles whose interiors cross.

Candidate pairs come from bounding spheres (triangles bucketed by size so that one big triangle
does not make every pair a candidate), filtered by bounding boxes, then tested exactly:
- pairs sharing no vertex: Moller's interval test (Moller 1997, "A fast triangle-triangle
  intersection test"), strict, so triangles that merely touch do not count;
- pairs sharing one vertex: they cross iff the edge opposite the shared vertex of one triangle
  pierces the other (the intersection segment starts at the shared vertex and must leave
  through an opposite edge);
- pairs sharing an edge: they overlap only when folded flat onto each other (dihedral 0).
Coplanar pairs that share no vertex are not counted (a documented limitation).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def _candidate_pairs(tri: np.ndarray) -> np.ndarray:
    """[P, 2] face pairs (i < j) whose bounding spheres overlap."""
    centre = tri.mean(axis=1)  # [F, 3]
    radius = np.linalg.norm(tri - centre[:, None, :], axis=2).max(axis=1)  # [F]
    rmin = max(float(radius[radius > 0].min()) if (radius > 0).any() else 1e-12, 1e-12)
    level = np.floor(np.log2(np.maximum(radius, rmin) / rmin)).astype(np.int64)
    levels = np.unique(level)
    groups = [np.flatnonzero(level == lv) for lv in levels]
    trees = [cKDTree(centre[g]) for g in groups]
    rmax = [float(radius[g].max()) for g in groups]
    out = []
    for a in range(len(groups)):
        for b in range(a, len(groups)):
            d = rmax[a] + rmax[b]
            if a == b:
                p = trees[a].query_pairs(d, output_type="ndarray")
                if len(p):
                    out.append(groups[a][p])
            else:
                m = trees[a].sparse_distance_matrix(trees[b], d, output_type="ndarray")
                if len(m):
                    out.append(np.stack([groups[a][m["i"]], groups[b][m["j"]]], axis=1))
    if not out:
        return np.zeros((0, 2), dtype=np.int64)
    pairs = np.concatenate(out)
    return np.sort(pairs, axis=1)


def _segment_hits_triangle(p0, p1, a, b, c, eps):
    """Strict segment/triangle crossing, elementwise: [N] bool."""
    n = np.cross(b - a, c - a)
    nn = np.linalg.norm(n, axis=1) + 1e-300
    d0 = np.einsum("ij,ij->i", p0 - a, n) / nn
    d1 = np.einsum("ij,ij->i", p1 - a, n) / nn
    crosses = ((d0 > eps) & (d1 < -eps)) | ((d0 < -eps) & (d1 > eps))
    out = np.zeros(len(a), dtype=bool)
    m = np.flatnonzero(crosses)  # most pairs stop here: the rest only for the few that cross
    if len(m) == 0:
        return out
    p0, p1, a, b, c, n, nn, d0, d1 = p0[m], p1[m], a[m], b[m], c[m], n[m], nn[m], d0[m], d1[m]
    t = d0 / np.where(d0 - d1 == 0, 1, d0 - d1)
    x = p0 + t[:, None] * (p1 - p0)
    # inside test with a margin: all three edge functions strictly positive
    inside = np.ones(len(a), dtype=bool)
    for u, v in ((a, b), (b, c), (c, a)):
        s = np.einsum("ij,ij->i", np.cross(v - u, x - u), n) / nn
        inside &= s > eps * np.linalg.norm(v - u, axis=1)
    out[m] = inside
    return out


def _tri_tri_disjoint_vertices(t1: np.ndarray, t2: np.ndarray, eps: float) -> np.ndarray:
    """Moller's test for [N, 3, 3] triangle pairs; strict: touching is not crossing."""
    def plane_dist(t, q):
        n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        n = n / (np.linalg.norm(n, axis=1, keepdims=True) + 1e-300)
        return np.einsum("nkd,nd->nk", q - t[:, None, 0], n), n

    d2, n1 = plane_dist(t1, t2)  # distances of t2's vertices to t1's plane
    d1, n2 = plane_dist(t2, t1)
    d2 = np.where(np.abs(d2) < eps, 0.0, d2)
    d1 = np.where(np.abs(d1) < eps, 0.0, d1)
    straddle2 = (d2.max(axis=1) > 0) & (d2.min(axis=1) < 0)
    straddle1 = (d1.max(axis=1) > 0) & (d1.min(axis=1) < 0)
    ok = straddle1 & straddle2
    out = np.zeros(len(t1), dtype=bool)
    m = np.flatnonzero(ok)  # intervals only for pairs that straddle each other's planes
    if len(m) == 0:
        return out
    t1, t2, d1, d2, n1, n2 = t1[m], t2[m], d1[m], d2[m], n1[m], n2[m]
    line = np.cross(n1, n2)

    def interval(t, d):
        proj = np.einsum("nkd,nd->nk", t, line)
        # intersection points of the triangle's edges with the other plane
        lo = np.full(len(t), np.inf)
        hi = np.full(len(t), -np.inf)
        for i, j in ((0, 1), (1, 2), (2, 0)):
            di, dj = d[:, i], d[:, j]
            cross = (di * dj < 0)
            s = di / np.where(di - dj == 0, 1, di - dj)
            x = proj[:, i] + s * (proj[:, j] - proj[:, i])
            lo = np.where(cross, np.minimum(lo, x), lo)
            hi = np.where(cross, np.maximum(hi, x), hi)
            on = di == 0  # a vertex on the plane is an interval end too
            lo = np.where(on, np.minimum(lo, proj[:, i]), lo)
            hi = np.where(on, np.maximum(hi, proj[:, i]), hi)
        return lo, hi

    lo1, hi1 = interval(t1, d1)
    lo2, hi2 = interval(t2, d2)
    scale = np.linalg.norm(line, axis=1)
    overlap = (np.minimum(hi1, hi2) - np.maximum(lo1, lo2)) > eps * np.maximum(scale, 1e-300)
    out[m] = overlap
    return out


def self_intersecting_pairs(vertices: np.ndarray, faces: np.ndarray, eps_rel: float = 1e-9) -> np.ndarray:
    """[P, 2] pairs of face ids whose triangles cross each other."""
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if len(faces) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    tri = vertices[faces]  # [F, 3, 3]
    eps = eps_rel * float(np.linalg.norm(vertices.max(axis=0) - vertices.min(axis=0)))
    pairs = _candidate_pairs(tri)
    if len(pairs) == 0:
        return pairs
    lo, hi = tri.min(axis=1), tri.max(axis=1)
    box = np.all((lo[pairs[:, 0]] <= hi[pairs[:, 1]] + eps) & (lo[pairs[:, 1]] <= hi[pairs[:, 0]] + eps), axis=1)
    pairs = pairs[box]
    fa, fb = faces[pairs[:, 0]], faces[pairs[:, 1]]
    shared = (fa[:, :, None] == fb[:, None, :])  # [P, 3, 3]
    n_shared = shared.sum(axis=(1, 2))
    hit = np.zeros(len(pairs), dtype=bool)

    m = n_shared == 0
    if m.any():
        hit[m] = _tri_tri_disjoint_vertices(tri[pairs[m, 0]], tri[pairs[m, 1]], eps)

    m = np.flatnonzero(n_shared == 1)
    if len(m):
        sa = shared[m].any(axis=2)  # [M, 3] which corner of a is shared
        sb = shared[m].any(axis=1)
        ia = np.argmax(sa, axis=1)
        ib = np.argmax(sb, axis=1)
        ta, tb = tri[pairs[m, 0]], tri[pairs[m, 1]]
        r = np.arange(len(m))
        a1, a2 = ta[r, (ia + 1) % 3], ta[r, (ia + 2) % 3]
        b1, b2 = tb[r, (ib + 1) % 3], tb[r, (ib + 2) % 3]
        h = _segment_hits_triangle(a1, a2, tb[:, 0], tb[:, 1], tb[:, 2], eps)
        h |= _segment_hits_triangle(b1, b2, ta[:, 0], ta[:, 1], ta[:, 2], eps)
        hit[m] = h

    m = np.flatnonzero(n_shared == 2)
    if len(m):
        ta, tb = tri[pairs[m, 0]], tri[pairs[m, 1]]
        na = np.cross(ta[:, 1] - ta[:, 0], ta[:, 2] - ta[:, 0])
        nb = np.cross(tb[:, 1] - tb[:, 0], tb[:, 2] - tb[:, 0])
        na /= np.linalg.norm(na, axis=1, keepdims=True) + 1e-300
        nb /= np.linalg.norm(nb, axis=1, keepdims=True) + 1e-300
        # consistently wound neighbours folded onto each other have (almost) equal-and-opposite
        # normals... and so do flat-unfolded ones with flipped winding; winding is consistent by
        # the time this runs, so a fold shows as normals pointing opposite ways
        hit[m] = np.einsum("ij,ij->i", na, nb) < -1 + 1e-6
    return pairs[hit]


def revert_self_intersections(
    original: np.ndarray, moved: np.ndarray, faces: np.ndarray, max_rounds: int = 5
) -> tuple[np.ndarray, int, bool]:
    """Put back the vertices of faces that cross other faces after a move, until none cross.

    original, moved: [V, 3] positions of the same faces [F, 3] before and after the move. Returns
    (vertices [V, 3], how many vertices were put back, True) once no pair crosses, or
    (original, 0, False) when crossings remain after `max_rounds` rounds of putting back.
    """
    moved = np.array(moved, dtype=np.float64)
    reverted = np.zeros(len(original), dtype=bool)
    for round_ in range(max_rounds + 1):
        pairs = np.asarray(self_intersecting_pairs(moved, faces)).reshape(-1, 2)
        if len(pairs) == 0:
            return moved, int(reverted.sum()), True
        if round_ == max_rounds:
            break
        touched = np.unique(faces[np.unique(pairs)].ravel())
        reverted[touched] = True
        moved[touched] = original[touched]
    return np.array(original, dtype=np.float64), 0, False
