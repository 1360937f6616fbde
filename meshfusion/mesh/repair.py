"""Topological cleanup of a triangle mesh (issue 3 item 1), numpy + scipy only.

Steps, each a pure function on (vertices [V, 3], faces [F, 3], colours [V, 4] | None):
merge duplicate vertices; drop degenerate and duplicate faces; split non-manifold
edges and vertices; make the winding consistent; drop floaters; fill holes of any
size (rings + bi-Laplacian fairing, Liepa 2003 / Kobbelt 1998); orient outwards.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import breadth_first_order, connected_components

from meshfusion.mesh.distance import face_areas


@dataclass
class Edges:
    """Undirected edges of a face list, grouped. Half-edge h = corner h % 3 of face h // 3, going
    from faces[h//3, h%3] to faces[h//3, (h%3+1)%3]."""

    order: np.ndarray  # [3F] half-edges sorted by undirected key
    start: np.ndarray  # [E] first position in `order` of each undirected edge
    count: np.ndarray  # [E] faces using the edge
    edge_of: np.ndarray  # [3F] undirected edge id of each half-edge
    u: np.ndarray  # [3F] half-edge origin
    v: np.ndarray  # [3F] half-edge target


def group_edges(faces: np.ndarray, n_vertices: int) -> Edges:
    u = faces.ravel()
    v = faces[:, [1, 2, 0]].ravel()
    key = np.minimum(u, v) * np.int64(n_vertices) + np.maximum(u, v)
    order = np.argsort(key, kind="stable")
    ks = key[order]
    is_start = np.ones(len(ks), dtype=bool)
    is_start[1:] = ks[1:] != ks[:-1]
    start = np.flatnonzero(is_start)
    count = np.diff(np.append(start, len(ks)))
    edge_sorted = np.cumsum(is_start) - 1
    edge_of = np.empty(len(ks), dtype=np.int64)
    edge_of[order] = edge_sorted
    return Edges(order, start, count, edge_of, u, v)


def merge_vertices(vertices, faces, colors, tol: float):
    """Merge vertices that fall into the same cell of a grid of spacing tol; drop unreferenced ones."""
    q = np.floor((vertices - vertices.min(axis=0)) / tol).astype(np.int64)  # [V, 3]
    span = q.max(axis=0) + 1
    if float(span[0]) * float(span[1]) * float(span[2]) < 2**62:
        key = (q[:, 0] * span[1] + q[:, 1]) * span[2] + q[:, 2]
        _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
    else:
        _, first, inverse = np.unique(q, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.ravel()
    faces = inverse[faces]
    vertices = vertices[first]
    colors = colors[first] if colors is not None else None
    return compact(vertices, faces, colors)


def compact(vertices, faces, colors):
    """Drop vertices no face uses and renumber."""
    used = np.zeros(len(vertices), dtype=bool)
    used[faces.ravel()] = True
    if used.all():
        return vertices, faces, colors
    remap = np.cumsum(used) - 1
    return vertices[used], remap[faces], (colors[used] if colors is not None else None)


def drop_degenerate_and_duplicate_faces(faces: np.ndarray) -> tuple[np.ndarray, int, int]:
    """Drop faces with a repeated vertex, and resolve faces with the same vertex set: copies
    with opposite windings cancel in pairs (a back-to-back pair is a zero-volume fin, which
    quadric simplification also leaves behind); of what remains, one copy is kept.
    Returns (faces, n_degenerate, n_duplicate_removed)."""
    good = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 2] != faces[:, 0])
    n_degenerate = int((~good).sum())
    faces = faces[good]
    if len(faces) == 0:
        return faces, n_degenerate, 0
    srt = np.sort(faces, axis=1)
    n = int(srt.max()) + 1
    if float(n) ** 3 < 2**62:  # one int64 key per face: far faster than a row-wise unique
        _, first, inv = np.unique((srt[:, 0] * n + srt[:, 1]) * n + srt[:, 2], return_index=True, return_inverse=True)
    else:
        _, first, inv = np.unique(srt, axis=0, return_index=True, return_inverse=True)
    inv = inv.ravel()
    counts = np.bincount(inv)
    if (counts == 1).all():
        return faces, n_degenerate, 0
    # winding sign: +1 if the face is an even rotation of its sorted vertex order
    rot_even = (faces[:, 0] == srt[:, 0]) & (faces[:, 1] == srt[:, 1]) | (faces[:, 1] == srt[:, 0]) & (faces[:, 2] == srt[:, 1]) | (faces[:, 2] == srt[:, 0]) & (faces[:, 0] == srt[:, 1])
    sign = np.where(rot_even, 1, -1)
    net = np.bincount(inv, weights=sign).astype(np.int64)  # [G]
    # keep, per group, the first face whose sign matches the net sign (none when net == 0)
    order = np.lexsort((np.arange(len(faces)), inv))
    want = np.sign(net)[inv[order]]
    match = sign[order] == want
    g_sorted = inv[order]
    first_match = np.full(len(net), -1, dtype=np.int64)
    idx = np.flatnonzero(match)
    # the first matching position of each group: reversed assignment leaves the smallest index
    first_match[g_sorted[idx[::-1]]] = order[idx[::-1]]
    keep = np.sort(first_match[(net != 0) & (first_match >= 0)])
    return faces[keep], n_degenerate, int(len(faces) - len(keep))


def _pair_fan(vertices, faces, edges: Edges, e: int) -> list[tuple[int, int]]:
    """Pair the k > 2 half-edges of non-manifold edge e so that each pair encloses a wedge of
    material (both face normals point out of the wedge). Returns pairs of half-edge ids."""
    hs = edges.order[edges.start[e] : edges.start[e] + edges.count[e]]
    a, b = edges.u[hs[0]], edges.v[hs[0]]
    pa, pb = vertices[a], vertices[b]
    axis = pb - pa
    axis = axis / (np.linalg.norm(axis) + 1e-300)
    e1 = np.cross(axis, [1.0, 0, 0] if abs(axis[0]) < 0.9 else [0, 1.0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    angles, side = [], []
    for h in hs:
        f = faces[h // 3]
        other = f[(h % 3 + 2) % 3]
        r = vertices[other] - pa
        ang = math.atan2(float(r @ e2), float(r @ e1))
        tangent = -math.sin(ang) * e1 + math.cos(ang) * e2  # direction of increasing angle
        t = vertices[f]
        n = np.cross(t[1] - t[0], t[2] - t[0])
        angles.append(ang)
        side.append(1 if float(n @ tangent) > 0 else -1)
    srt = np.argsort(angles)
    hs, side = hs[srt], np.asarray(side)[srt]
    m = len(hs)
    best, best_score = [], -1
    for off in (0, 1):
        pairs, score = [], 0
        for k in range(m // 2):
            i, j = (off + 2 * k) % m, (off + 2 * k + 1) % m
            pairs.append((int(hs[i]), int(hs[j])))
            score += int(side[i] < 0 and side[j] > 0)
        if score > best_score:
            best, best_score = pairs, score
    return best


def split_nonmanifold(vertices, faces, colors):
    """Give every fan of faces around a vertex its own vertex copy.

    Faces are joined across an edge used by exactly two faces, and across the wedge pairs of an
    edge used by more (see `_pair_fan`); corners (face, vertex) joined through these edges are
    one vertex, and each connected set of corners becomes one output vertex. This splits
    non-manifold edges and non-manifold (bow-tie) vertices in one pass.
    Returns (vertices, faces, colors, n_nonmanifold_edges, n_new_vertices, face_pairs, same_dir)
    where face_pairs [P, 2] are the faces joined across an edge and same_dir [P] says whether the
    two faces traverse that edge in the same direction (inconsistent winding).
    """
    n_v = len(vertices)
    edges = group_edges(faces, n_v)
    two = edges.start[edges.count == 2]
    h1 = edges.order[two]
    h2 = edges.order[two + 1]
    bad = np.flatnonzero(edges.count > 2)
    if len(bad):
        extra = [p for e in bad for p in _pair_fan(vertices, faces, edges, int(e))]
        if extra:
            ex = np.asarray(extra, dtype=np.int64)
            h1 = np.concatenate([h1, ex[:, 0]])
            h2 = np.concatenate([h2, ex[:, 1]])
    same_dir = edges.u[h1] == edges.u[h2]
    # corner ids: face*3 + local index; half-edge h starts at corner h and ends at corner next(h)
    nxt = lambda h: (h // 3) * 3 + (h % 3 + 1) % 3  # noqa: E731
    c1_from, c1_to = h1, nxt(h1)
    c2_from, c2_to = h2, nxt(h2)
    join_a = np.concatenate([c1_from, c1_to])
    join_b = np.concatenate([np.where(same_dir, c2_from, c2_to), np.where(same_dir, c2_to, c2_from)])
    n_c = faces.size
    g = sp.coo_matrix((np.ones(len(join_a), dtype=np.int8), (join_a, join_b)), shape=(n_c, n_c))
    n_groups, label = connected_components(g, directed=False)
    corner_vertex = faces.ravel()
    face_pairs = np.stack([h1 // 3, h2 // 3], axis=1)
    n_used = len(np.unique(corner_vertex))
    if n_groups == n_used:  # already manifold at every vertex: keep the numbering
        return vertices, faces, colors, int(len(bad)), 0, face_pairs, same_dir
    rep = np.zeros(n_groups, dtype=np.int64)
    rep[label] = corner_vertex  # any corner of the group names its original vertex
    new_faces = label.reshape(-1, 3).astype(np.int64)
    new_colors = colors[rep] if colors is not None else None
    return vertices[rep], new_faces, new_colors, int(len(bad)), int(n_groups - n_used), face_pairs, same_dir


def face_components(n_faces: int, face_pairs: np.ndarray) -> tuple[int, np.ndarray]:
    g = sp.coo_matrix(
        (np.ones(len(face_pairs), dtype=np.int8), (face_pairs[:, 0], face_pairs[:, 1])), shape=(n_faces, n_faces)
    )
    return connected_components(g, directed=False)


def fix_winding(faces: np.ndarray, face_pairs: np.ndarray, same_dir: np.ndarray) -> tuple[np.ndarray, int]:
    """Flip faces so that every joined pair traverses its shared edge in opposite directions
    (breadth-first over each component; a non-orientable component keeps its conflicts)."""
    if not same_dir.any():
        return faces, 0
    n_f = len(faces)
    # weight 1 = consistent, 2 = one of the two must flip
    w = 1 + same_dir.astype(np.int8)
    g = sp.coo_matrix((w, (face_pairs[:, 0], face_pairs[:, 1])), shape=(n_f, n_f)).tocsr()
    g = (g + g.T).tocsr()
    n_comp, label = connected_components(g, directed=False)
    flip = np.zeros(n_f, dtype=bool)
    seen = np.zeros(n_comp, dtype=bool)
    for root in range(n_f):
        if seen[label[root]]:
            continue
        seen[label[root]] = True
        order, pred = breadth_first_order(g, root, directed=False, return_predecessors=True)
        if len(order) < 2:
            continue
        child = order[1:]
        rel = np.asarray(g[pred[child], child]).ravel() == 2
        o, p, r = order.tolist(), pred.tolist(), dict(zip(child.tolist(), rel.tolist()))
        fl = flip
        for x in o[1:]:
            fl[x] = fl[p[x]] ^ r[x]
    out = faces.copy()
    out[flip] = out[flip][:, ::-1]
    return out, int(flip.sum())


def signed_volumes(vertices, faces, label: np.ndarray, n_comp: int) -> np.ndarray:
    """[n_comp] signed volume per face component (divergence theorem)."""
    t = vertices[faces]
    v6 = np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2]))
    return np.bincount(label, weights=v6, minlength=n_comp) / 6.0


def boundary_loops(faces: np.ndarray, n_vertices: int) -> list[list[int]]:
    """Boundary loops as vertex lists [l0, l1, ...] whose half-edges l_i -> l_{i+1} belong to faces."""
    edges = group_edges(faces, n_vertices)
    single = edges.order[edges.start[edges.count == 1]]
    if len(single) == 0:
        return []
    nxt: dict[int, int] = {}
    for a, b in zip(edges.u[single].tolist(), edges.v[single].tolist()):
        nxt.setdefault(a, b)
    loops, visited = [], set()
    for s in list(nxt):
        if s in visited:
            continue
        loop, x = [], s
        while x in nxt and x not in visited:
            visited.add(x)
            loop.append(x)
            x = nxt[x]
        if x == s and len(loop) >= 3:
            loops.append(loop)
        elif x in loop and len(loop) - loop.index(x) >= 3:  # a tail joined an earlier part
            loops.append(loop[loop.index(x) :])
    return loops


def _patch(loop: list[int], n_next_vertex: int, diagonal_02_shorter: bool = True) -> tuple[list[tuple[int, int, int]], list[tuple[int, float]], int]:
    """Triangulate a hole: concentric rings shrinking towards a centre, zipped together.

    Returns (faces, new_vertices as (ring param source, shrink t) placeholders, n_new). The
    faces use the reversed loop so they traverse each boundary edge opposite to its face.
    New vertex positions are decided later by fairing; only the topology is built here.
    """
    outer = list(reversed(loop))
    n = len(outer)
    faces: list[tuple[int, int, int]] = []
    if n == 3:
        return [(outer[0], outer[1], outer[2])], [], 0
    if n == 4:  # split along the shorter diagonal (restores a removed pair of triangles)
        if diagonal_02_shorter:
            return [(outer[0], outer[1], outer[2]), (outer[0], outer[2], outer[3])], [], 0
        return [(outer[1], outer[2], outer[3]), (outer[1], outer[3], outer[0])], [], 0
    n_rings = max(1, round(n / (2 * math.pi)))
    new_info: list[tuple[float, float]] = []  # (parameter along loop in [0,1), shrink t)
    nid = n_next_vertex
    ring, ring_param = outer, [i / n for i in range(n)]
    for k in range(1, n_rings + 1):
        m = round(n * (1 - k / (n_rings + 1)))
        if m < 3 or k == n_rings:
            break
        inner = list(range(nid, nid + m))
        inner_param = [j / m for j in range(m)]
        new_info += [(p, k / (n_rings + 1)) for p in inner_param]
        nid += m
        faces += _zip(ring, inner)
        ring, ring_param = inner, inner_param
    centre = nid
    new_info.append((0.0, 1.0))
    nid += 1
    faces += [(ring[i], ring[(i + 1) % len(ring)], centre) for i in range(len(ring))]
    return faces, new_info, nid - n_next_vertex


def _zip(outer: list[int], inner: list[int]) -> list[tuple[int, int, int]]:
    """Triangle strip between two rings walked in the same direction (params i/m and j/p)."""
    m, p = len(outer), len(inner)
    i = j = 0
    out = []
    while i < m or j < p:
        if j >= p or (i < m and (i + 1) / m <= (j + 1) / p):
            out.append((outer[i % m], outer[(i + 1) % m], inner[j % p]))
            i += 1
        else:
            out.append((outer[i % m], inner[(j + 1) % p], inner[j % p]))
            j += 1
    return out


def fill_holes(vertices, faces, colors):
    """Close every boundary loop (any size) with a ring patch, then place the patch vertices by
    solving the bi-Laplacian L^2 x = 0 with the rest of the mesh fixed (Kobbelt 1998: a smooth,
    curvature-continuous cap). Colours of new vertices are solved the same way.
    Returns (vertices, faces, colors, n_holes, n_patch_faces)."""
    loops = boundary_loops(faces, len(vertices))
    if not loops:
        return vertices, faces, colors, 0, 0
    n_v = len(vertices)
    new_faces: list[tuple[int, int, int]] = []
    new_pos: list[np.ndarray] = []
    nid = n_v
    for loop in loops:
        quad_02 = True
        if len(loop) == 4:
            o = vertices[loop[::-1]]
            quad_02 = np.linalg.norm(o[0] - o[2]) <= np.linalg.norm(o[1] - o[3])
        f, info, n_new = _patch(loop, nid, quad_02)
        if n_new:
            pts = vertices[loop[::-1]]  # outer ring order used by _patch
            centroid = pts.mean(axis=0)
            n = len(pts)
            for param, t in info:
                x = param * n
                i0 = int(math.floor(x)) % n
                i1 = (i0 + 1) % n
                on_loop = pts[i0] * (1 - (x - math.floor(x))) + pts[i1] * (x - math.floor(x))
                new_pos.append((1 - t) * on_loop + t * centroid)
        new_faces += f
        nid += n_new
    n_new_total = nid - n_v
    all_faces = np.concatenate([faces, np.asarray(new_faces, dtype=np.int64).reshape(-1, 3)])
    if n_new_total == 0:
        return vertices, all_faces, colors, len(loops), len(new_faces)
    vertices = np.concatenate([vertices, np.asarray(new_pos)])
    if colors is not None:
        colors = np.concatenate([colors, np.zeros((n_new_total, colors.shape[1]), dtype=colors.dtype)])
    vertices, colors = _fair_new_vertices(vertices, all_faces, colors, n_v, len(faces))
    return vertices, all_faces, colors, len(loops), len(new_faces)


def _fair_new_vertices(vertices, faces, colors, first_new: int, first_patch_face: int):
    """Solve L^2 x = 0 for vertices >= first_new (uniform-weight Laplacian, local region)."""
    patch = faces[first_patch_face:]
    patch_verts = np.unique(patch)
    old_ring = np.isin(faces[:first_patch_face], patch_verts).any(axis=1)
    local = np.concatenate([faces[:first_patch_face][old_ring], patch])  # faces that touch the patch
    ids = np.unique(local)
    remap = np.full(len(vertices), -1, dtype=np.int64)
    remap[ids] = np.arange(len(ids))
    lf = remap[local]
    i = np.concatenate([lf[:, 0], lf[:, 1], lf[:, 2], lf[:, 1], lf[:, 2], lf[:, 0]])
    j = np.concatenate([lf[:, 1], lf[:, 2], lf[:, 0], lf[:, 0], lf[:, 1], lf[:, 2]])
    adj = sp.coo_matrix((np.ones(len(i)), (i, j)), shape=(len(ids), len(ids))).tocsr()
    adj.data[:] = 1.0  # duplicate entries summed: reset to a 0/1 adjacency
    deg = np.asarray(adj.sum(axis=1)).ravel()
    lap = sp.eye(len(ids)) - sp.diags(1.0 / np.maximum(deg, 1)) @ adj
    # rows of L^2 are only complete where the whole 2-ring is in the local region: the new vertices
    bil = (lap @ lap).tocsr()
    unknown = remap[np.arange(first_new, len(vertices))]
    known = np.setdiff1d(np.arange(len(ids)), unknown)
    a = bil[unknown][:, unknown].tocsc()
    b = bil[unknown][:, known]
    from scipy.sparse.linalg import splu

    solve = splu(a).solve
    vertices = vertices.copy()
    vertices[first_new:] = solve(-(b @ vertices[ids[known]]))
    if colors is not None:
        c = solve(-(b @ colors[ids[known]].astype(np.float64)))
        colors = colors.copy()
        lo, hi = (0, 255) if colors.dtype == np.uint8 else (0.0, 1.0)
        colors[first_new:] = np.clip(np.round(c) if colors.dtype == np.uint8 else c, lo, hi)
    return vertices, colors
