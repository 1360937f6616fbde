"""Point-to-surface distances, surface sampling, sample-based Hausdorff and Chamfer.

Everything here is numpy + scipy (no torch), shared by the simplification search
(meshfusion.mesh.simplify) and the quality report / evaluation code.

Closest-point queries are exact point-triangle distances (Ericson, *Real-Time
Collision Detection*, 5.1.5) with a centroid k-d tree and an exactness test (SurfaceQuery).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

_BRUTE_FORCE_FACES = 64  # at most this many (sub-)triangles: every one is a candidate
_CHUNK = 32768  # points per vectorised batch (bounds the temporary memory)


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("...i,...i->...", a, b)


def _closest_vw(p, a, b, c):
    """Barycentric (v, w) of the closest point a + v (b - a) + w (c - a) on triangle abc to p.

    Ericson's Voronoi-region tests; np.select takes the first region that applies, which is his
    early-return order. All arguments [..., 3]; returns two [...] arrays.
    """
    ab, ac, ap = b - a, c - a, p - a
    bp, cp = p - b, p - c
    d1, d2 = _dot(ab, ap), _dot(ac, ap)
    d3, d4 = _dot(ab, bp), _dot(ac, bp)
    d5, d6 = _dot(ab, cp), _dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v_in = np.where(denom != 0, vb / denom, 1.0 / 3.0)
        w_in = np.where(denom != 0, vc / denom, 1.0 / 3.0)
        t_ab = np.nan_to_num(d1 / (d1 - d3))
        t_ac = np.nan_to_num(d2 / (d2 - d6))
        t_bc = np.nan_to_num((d4 - d3) / ((d4 - d3) + (d5 - d6)))
    conds = [
        (d1 <= 0) & (d2 <= 0),  # vertex a
        (d3 >= 0) & (d4 <= d3),  # vertex b
        (vc <= 0) & (d1 >= 0) & (d3 <= 0),  # edge ab
        (d6 >= 0) & (d5 <= d6),  # vertex c
        (vb <= 0) & (d2 >= 0) & (d6 <= 0),  # edge ac
        (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0),  # edge bc
    ]
    zero = np.zeros_like(d1)
    one = np.ones_like(d1)
    v = np.select(conds, [zero, one, t_ab, zero, zero, 1 - t_bc], default=v_in)
    w = np.select(conds, [zero, zero, zero, one, t_ac, t_bc], default=w_in)
    return v, w


def closest_point_on_triangles(
    p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Closest point on triangle (a, b, c) to p, elementwise: p, a, b, c [..., 3].

    Returns (closest [..., 3], barycentric [..., 3]).
    """
    v, w = _closest_vw(p, a, b, c)
    q = a + v[..., None] * (b - a) + w[..., None] * (c - a)
    return q, np.stack([1 - v - w, v, w], axis=-1)


def _sq_dist(p, tri):
    """Squared distance from p [..., 3] to triangles tri [..., 3, 3]: [...]."""
    a, b, c = tri[..., 0, :], tri[..., 1, :], tri[..., 2, :]
    v, w = _closest_vw(p, a, b, c)
    d = a + v[..., None] * (b - a) + w[..., None] * (c - a) - p
    return _dot(d, d)


def _squared_edges(tri: np.ndarray) -> np.ndarray:
    """Squared lengths of the edges 01, 12 and 20 of triangles tri [F, 3, 3]: [F, 3]."""
    d = tri - np.roll(tri, -1, axis=1)  # [F, 3, 3]: corner k minus corner k + 1
    return _dot(d, d)


def _bisect_long_triangles(
    tri: np.ndarray, parent: np.ndarray, h: float, max_passes: int = 12
) -> tuple[np.ndarray, np.ndarray]:
    """Split triangles tri [F, 3, 3] at the midpoint of their longest edge until every edge is at
    most h: (sub-triangles [F', 3, 3], their parent ids [F']). The surface and each triangle's
    winding are unchanged. Each pass splits every triangle still too long in two, so one triangle
    yields at most 2^max_passes pieces (4,096, as the regular 64-split before it). A sliver of
    length L and h = L/20 (the true cylinder's sides) gives 243 pieces, a fat triangle of edge 20·h
    1,536."""
    done_tri, done_parent = [], []
    for _ in range(max_passes):
        e2 = _squared_edges(tri)  # [F, 3]: edges 01, 12, 20
        long = e2.max(axis=1) > h * h
        done_tri.append(tri[~long])
        done_parent.append(parent[~long])
        if not long.any():
            break
        tri, parent, first = tri[long], parent[long], e2[long].argmax(axis=1)  # the longest edge is (first, first + 1)
        tri = tri[np.arange(len(tri))[:, None], (first[:, None] + np.arange(3)) % 3]  # rolled: the longest edge is 01
        mid = 0.5 * (tri[:, 0] + tri[:, 1])
        tri = np.concatenate([np.stack([tri[:, 0], mid, tri[:, 2]], axis=1), np.stack([mid, tri[:, 1], tri[:, 2]], axis=1)])
        parent = np.concatenate([parent, parent])
    else:
        done_tri.append(tri)
        done_parent.append(parent)
    return np.concatenate(done_tri), np.concatenate(done_parent)


class SurfaceQuery:
    """Closest points on one triangle mesh, for many query points.

    Triangles longer than 1.5× the mesh's median longest edge, or than 1/32 of its bounding-box
    diagonal, are split at their longest edge's midpoint, again and again (the surface is
    unchanged), so all triangles are small. `distances` and `closest` use the k nearest centroids:
    an upper bound on each distance, exact nearly always. `max_distance` is exact: a triangle whose
    centroid is farther than d + R (R: the largest centroid-to-corner radius) cannot be closer than
    d, so a point is certain once its k-th centroid is that far; k grows 4x for the points where it
    is not, and only the points that could hold the maximum are certified.

    The diagonal bound is from the thirty-eighth session. Before it, a mesh of long slivers (the
    true cylinder's sides and the true cone's: 144 and 72 triangles of length 0.9) had a long
    median edge and was not split, and the 8 nearest centroids of a point near a rim could all be
    on the cap: the true cylinder was 0.0082 from itself in Chamfer-L1, the true cone 0.0116. With
    it, the k-nearest distances of stage-1 and stage-2 meshes to the true cone, cylinder and torus
    (and back) exceed the exact ones by less than 1e-5 on average (docs/results.md).
    Coordinates are centred and kept in float32 for speed (errors ~1e-7 of the mesh size).
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, split_factor: float = 1.5, diagonal_split: int = 32):
        self.vertices = np.asarray(vertices, dtype=np.float64)  # [V, 3]
        self.faces = np.asarray(faces, dtype=np.int64)  # [F, 3]
        self.center = self.vertices.mean(axis=0) if len(self.vertices) else np.zeros(3)
        local = (self.vertices - self.center).astype(np.float32)
        tri, parent = local[self.faces], np.arange(len(self.faces))  # [F, 3, 3] centred float32
        if len(tri) > _BRUTE_FORCE_FACES:
            edge = np.sqrt(_squared_edges(tri).max(axis=1))  # [F] longest edge
            diagonal = float(np.linalg.norm(np.ptp(local[np.unique(self.faces)], axis=0)))
            # The longest sub-triangle edge: the typical edge, and at most 1/diagonal_split of the
            # diagonal (a mesh of long slivers has a long median edge, and R would be as long).
            h = max(min(split_factor * float(np.median(edge)), diagonal / diagonal_split), 1e-30)
            tri, parent = _bisect_long_triangles(tri, parent, h)
        self.sub_tri = tri  # [F', 3, 3] centred
        self.sub_parent = parent  # [F']
        centroid = tri.mean(axis=1)
        self.radius = float(np.sqrt(_dot(tri - centroid[:, None], tri - centroid[:, None]).max())) if len(tri) else 0.0
        self.extent = float(np.linalg.norm(np.ptp(self.vertices, axis=0))) if len(tri) else 0.0  # a slack scale only
        self.brute = len(tri) <= _BRUTE_FORCE_FACES
        if not self.brute:
            self.tree = cKDTree(centroid)

    def _local(self, points: np.ndarray) -> np.ndarray:
        return (np.asarray(points, dtype=np.float64) - self.center).astype(np.float32)

    def _nearest_sub(self, pts: np.ndarray, k: int, exact: bool) -> tuple[np.ndarray, np.ndarray]:
        """Nearest sub-triangle per (centred float32) point: (distance [n], sub id [n])."""
        n_sub = len(self.sub_tri)
        if self.brute:
            d2 = _sq_dist(pts[:, None, :], self.sub_tri[None])  # [n, F']
            j = np.argmin(d2, axis=1)
            return np.sqrt(d2[np.arange(len(pts)), j]), j
        best_d = np.zeros(len(pts))
        best_id = np.zeros(len(pts), dtype=np.int64)
        todo = np.arange(len(pts))
        k = min(k, n_sub)
        while len(todo):
            dk, ik = self.tree.query(pts[todo], k=k)
            dk, ik = dk.reshape(len(todo), -1), ik.reshape(len(todo), -1)
            d2 = _sq_dist(pts[todo][:, None, :], self.sub_tri[ik])  # [m, k]
            j = np.argmin(d2, axis=1)
            r = np.arange(len(todo))
            best_d[todo] = np.sqrt(d2[r, j])
            best_id[todo] = ik[r, j]
            if not exact or k >= n_sub:
                break
            todo = todo[dk[:, -1] < best_d[todo] + self.radius]
            k = min(4 * k, n_sub)
            if k > 1024 and len(todo):  # the few left: every triangle, a bounded batch at a time
                step = max(1, 4_000_000 // n_sub)
                for s in range(0, len(todo), step):
                    sel = todo[s : s + step]
                    d2 = _sq_dist(pts[sel][:, None, :], self.sub_tri[None])  # [m, F']
                    j = np.argmin(d2, axis=1)
                    best_d[sel] = np.sqrt(d2[np.arange(len(sel)), j])
                    best_id[sel] = j
                break
        return best_d, best_id

    def _batched(self, pts: np.ndarray, k: int, exact: bool) -> tuple[np.ndarray, np.ndarray]:
        d = np.empty(len(pts))
        sid = np.empty(len(pts), dtype=np.int64)
        step = max(1, _CHUNK * 8 // (len(self.sub_tri) if self.brute else k))
        for s in range(0, len(pts), step):
            d[s : s + step], sid[s : s + step] = self._nearest_sub(pts[s : s + step], k, exact)
        return d, sid

    def distances(self, points: np.ndarray, k: int = 8) -> np.ndarray:
        """[N] distance upper bounds (exact nearly always; see the class docstring)."""
        return self._batched(self._local(points), k, exact=False)[0]

    def max_distance(self, points: np.ndarray, k: int = 8, stop_above: float = np.inf) -> float:
        """Exact max over points of the distance to the surface (may stop once > stop_above)."""
        pts = self._local(points)
        est = self._batched(pts, k, exact=False)[0]  # upper bounds
        order = np.argsort(-est)
        best, i, block = 0.0, 0, 256
        slack = 1e-6 * self.extent  # float32 noise: not worth certifying
        while i < len(order) and est[order[i]] > best * 1.001 + slack and best <= stop_above:
            sel = order[i : i + block]
            best = max(best, float(self._batched(pts[sel], k, exact=True)[0].max()))
            i += block
            block *= 2
        return best

    def closest(self, points: np.ndarray, k: int = 8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """points [N, 3] -> (distance [N], face id [N], barycentric in that face [N, 3])."""
        points = np.asarray(points, dtype=np.float64)
        _, sid = self._batched(self._local(points), k, exact=False)
        face = self.sub_parent[sid]
        t = self.vertices[self.faces[face]]
        q, bary = closest_point_on_triangles(points, t[:, 0], t[:, 1], t[:, 2])
        return np.linalg.norm(q - points, axis=1), face, bary


def face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """[F] triangle areas."""
    t = vertices[faces]
    return 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)


def sample_surface(
    vertices: np.ndarray, faces: np.ndarray, n: int, seed: int = 0
) -> np.ndarray:
    """n area-weighted uniform samples on the surface, seeded: [n, 3]."""
    return sample_surface_faces(vertices, faces, n, seed)[0]


def sample_surface_faces(
    vertices: np.ndarray, faces: np.ndarray, n: int, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """As sample_surface, with the face each sample lies on: (points [n, 3], face ids [n]).
    A surface of zero area gives its vertices (and, for each, a face that uses it)."""
    areas = face_areas(vertices, faces)
    total = areas.sum()
    if n <= 0 or total <= 0:
        used, first = np.unique(faces, return_index=True)
        return np.asarray(vertices, dtype=np.float64)[used], first // 3
    rng = np.random.default_rng(seed)
    cdf = np.cumsum(areas)
    fid = np.minimum(np.searchsorted(cdf, rng.random(n) * total), len(faces) - 1)
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    w = np.stack([1 - s, s * (1 - r2), s * r2], axis=1)  # [n, 3] uniform barycentrics
    t = vertices[faces[fid]]  # [n, 3, 3]
    return np.einsum("nk,nkd->nd", w, t), fid


def _as_vf(mesh) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(mesh, tuple):
        return np.asarray(mesh[0], dtype=np.float64), np.asarray(mesh[1], dtype=np.int64)
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)


def one_sided_distances(a, b, n: int = 50000, seed: int = 0) -> np.ndarray:
    """Distances from n seeded samples on surface a (plus a's vertices) to surface b: [n + V_a]."""
    va, fa = _as_vf(a)
    vb, fb = _as_vf(b)
    pts = np.concatenate([sample_surface(va, fa, n, seed), va[np.unique(fa)]])
    return SurfaceQuery(vb, fb).distances(pts)


def hausdorff(a, b, n: int = 50000, seed: int = 0) -> float:
    """Symmetric sample-based Hausdorff distance (absolute units) between two meshes.

    a, b: trimesh.Trimesh or (vertices, faces). n samples per side, seeded.
    """
    va, fa = _as_vf(a)
    vb, fb = _as_vf(b)
    pa = np.concatenate([sample_surface(va, fa, n, seed), va[np.unique(fa)]])
    pb = np.concatenate([sample_surface(vb, fb, n, seed + 1), vb[np.unique(fb)]])
    return float(max(SurfaceQuery(vb, fb).max_distance(pa), SurfaceQuery(va, fa).max_distance(pb)))


def chamfer_l1(a, b, n: int = 50000, seed: int = 0) -> float:
    """Symmetric L1 Chamfer distance: mean point-to-surface distance, averaged over both directions."""
    va, fa = _as_vf(a)
    vb, fb = _as_vf(b)
    d_ab = SurfaceQuery(vb, fb).distances(sample_surface(va, fa, n, seed))
    d_ba = SurfaceQuery(va, fa).distances(sample_surface(vb, fb, n, seed + 1))
    return float(0.5 * (d_ab.mean() + d_ba.mean()))
