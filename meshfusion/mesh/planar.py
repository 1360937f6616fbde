"""Planar regions: find the flat parts of a surface and put their vertices exactly on their planes.

SDS leaves flat sides (a cube's, a pyramid's, a cylinder's caps) slightly bumpy, by a few
thousandths to hundredths of a unit. Bumps larger than stage 3's error bound stop the simplifier
from merging the triangles of a flat side, so a cube kept hundreds of faces. Here faces are grown
into regions whose normals stay within an angle of the region's mean normal (from the flattest
faces first); a region that covers enough of the surface, fills most of its convex hull and does
not bow out of its least-squares plane is planar. Its vertices are projected onto its plane: a vertex shared by two planar regions onto
the line where their planes meet, by three or more onto their corner. The simplifier then turns
each plane into a few triangles and the creases between planes become sharp. Curved surfaces
(spheres, tori, a cylinder's side) are left alone: a patch of them whose normals stay within the
angle is either small or far from flat. The idea is that of Blender's planar decimation and of
variational shape approximation (Cohen-Steiner et al. 2004), in a simple greedy form.

Where the flat sides close a convex polyhedron (a box, a pyramid), ``polyhedron_of_planes`` builds
it from their planes alone, with sharp edges and corners; meshfusion.mesh.pipeline keeps it only
when it lies within the error bound of the mesh.
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from dataclasses import dataclass

import numpy as np


# Regions are grown over bilaterally filtered normals (meshfusion.mesh.denoise), so that SDS's
# bumps do not break a flat side into pieces while creases stay.
SMOOTHING_ROUNDS = 10
SMOOTHING_SIGMA = 0.3
# A flat side fills most of its convex hull; a band of similar normals on a torus does not.
MIN_SOLIDITY = 0.6
# Rounds of letting go of the plane the vertices of faces that flattening turned over or made cross.
FREEING_ROUNDS = 5
# A flat side whose surroundings, two rings of faces out, still lean less than this from its normal
# fades into a rounded surface instead of meeting it at an edge (settle_soft_rimmed_planes).
SOFT_RIM_DEG = 35.0
SOFT_RIM_RINGS = 2
SOFT_RIM_QUANTILE = 0.05


@dataclass
class PlanarResult:
    vertices: np.ndarray  # [V, 3] float64, planar regions' vertices on their planes
    face_region: np.ndarray  # [F] int64: the planar region of each face, -1 for none
    planes: np.ndarray  # [R, 4] float64: unit normal n and offset d of each region (n · x = d)
    max_move: float  # the largest distance a vertex moved
    reverted_vertices: int  # vertices put back because their move made the surface cross itself
    gave_up: bool  # crossings remained after the reverts: vertices are the input's


def edge_adjacent_faces(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """CSR lists of the faces that share an edge with each face of faces [F, 3]: (indptr [F+1], indices)."""
    n = len(faces)
    u = faces.ravel()
    w = faces[:, [1, 2, 0]].ravel()
    key = np.minimum(u, w) * np.int64(faces.max() + 1 if n else 1) + np.maximum(u, w)
    order = np.argsort(key, kind="stable")
    same = key[order][1:] == key[order][:-1]
    a, b = order[:-1][same] // 3, order[1:][same] // 3  # faces on both sides of an edge
    i = np.concatenate([a, b])
    j = np.concatenate([b, a])
    by_face = np.argsort(i, kind="stable")
    indptr = np.concatenate([[0], np.cumsum(np.bincount(i, minlength=n))])
    return indptr, j[by_face]


def _normals_areas(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    from meshfusion.mesh.denoise import face_normals_areas_centroids

    normals, areas, _ = face_normals_areas_centroids(vertices, faces)
    return normals, areas


def fit_plane(points: np.ndarray, towards: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane of points [N, 3]: unit normal (turned to agree with `towards` [3]) and offset d."""
    centre = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centre, full_matrices=False)
    normal = vt[-1] if float(vt[-1] @ towards) >= 0 else -vt[-1]
    return normal, float(normal @ centre)


def plane_basis(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors [3] that span the plane with this unit normal [3]."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(normal, helper)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(normal, e1)


def bowing(points: np.ndarray, normal: np.ndarray, offset: float) -> float:
    """How far points [N, 3] bow out of their plane (n · x = d): the sagitta of the best-fitting
    paraboloid h = a u² + b uv + c v² + ... over the patch (the extent that holds 90% of the points)."""
    e1, e2 = plane_basis(normal)
    centred = points - points.mean(axis=0)
    u, v = centred @ e1, centred @ e2
    h = points @ normal - offset
    design = np.stack([u * u, u * v, v * v, u, v, np.ones_like(u)], axis=1)
    coef, *_ = np.linalg.lstsq(design, h, rcond=None)
    extent2 = float(np.percentile(u * u + v * v, 90))
    return 0.5 * abs(float(coef[0] + coef[2])) * extent2


def solidity(vertices: np.ndarray, region_faces: np.ndarray, normal: np.ndarray) -> float:
    """Area of the faces [K, 3] projected onto their plane (unit normal) over the area of their
    convex hull there: about 1 for a convex flat side, much less for a ring or a crescent."""
    from scipy.spatial import ConvexHull

    e1, e2 = plane_basis(normal)
    flat = np.stack([vertices @ e1, vertices @ e2], axis=1)
    tri = flat[region_faces]  # [K, 3, 2]
    a, b = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    area = 0.5 * float(np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]).sum())
    try:
        hull = ConvexHull(flat[np.unique(region_faces)]).volume  # a 2-D hull's "volume" is its area
    except Exception:  # noqa: BLE001 - degenerate (collinear) points: no flat side
        return 0.0
    return area / hull if hull > 0 else 0.0


def smoothed_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Face normals [F, 3] after bilateral filtering (meshfusion.mesh.denoise): what regions grow over."""
    from meshfusion.mesh.denoise import bilateral_filtered_normals

    return bilateral_filtered_normals(vertices, faces, SMOOTHING_ROUNDS, SMOOTHING_SIGMA)


def find_planar_regions(
    vertices: np.ndarray,
    faces: np.ndarray,
    max_angle_deg: float,
    min_area_fraction: float,
    max_deviation: float,
    normals: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Planar regions of a surface (vertices [V, 3], faces [F, 3]): (face_region [F], planes [R, 4]).

    A region grows from a seed face over shared edges, taking a face when its normal is within
    `max_angle_deg` of the region's area-weighted mean normal. Seeds go flattest first (faces whose
    normal agrees best with their neighbours'). A region is kept when its area is at least
    `min_area_fraction` of the whole surface, it fills at least MIN_SOLIDITY of its convex hull
    (``solidity``: a ring or a crescent does not), and it bows out
    of its least-squares plane by at most `max_deviation` (absolute units; ``bowing``). Bumps
    that do not bow the patch as a whole (SDS's noise) do not count against it. `normals` [F, 3]:
    ``smoothed_normals`` of the surface, when the caller has them already.
    """
    _, areas = _normals_areas(vertices, faces)
    normals = smoothed_normals(vertices, faces) if normals is None else normals
    indptr, neighbours = edge_adjacent_faces(faces)
    owner = np.repeat(np.arange(len(faces)), np.diff(indptr))
    neighbour_sum = np.zeros_like(normals)
    np.add.at(neighbour_sum, owner, normals[neighbours] * areas[neighbours, None])
    agreement = np.einsum("ij,ij->i", normals, neighbour_sum) / np.maximum(np.linalg.norm(neighbour_sum, axis=1), 1e-30)
    cos_max = float(np.cos(np.radians(max_angle_deg)))
    min_area = min_area_fraction * float(areas.sum())

    face_region = np.full(len(faces), -1, dtype=np.int64)
    tried = np.zeros(len(faces), dtype=bool)  # faces of a grown region (kept or not): no longer seeds
    planes: list[np.ndarray] = []
    # The growth is a breadth-first search in Python, face by face: on plain lists and floats, not
    # numpy scalars, it is about ten times faster (a 300k-face mesh took 12 s a call on numpy scalars).
    nx, ny, nz = (normals[:, k].tolist() for k in range(3))
    weight = areas.tolist()
    starts, adjacent = indptr.tolist(), neighbours.tolist()
    kept = [False] * len(faces)  # face_region >= 0, as a list
    for seed in np.argsort(-agreement, kind="stable").tolist():
        if tried[seed] or kept[seed]:
            continue
        members = [seed]
        in_region = {seed}
        sx, sy, sz = nx[seed] * weight[seed], ny[seed] * weight[seed], nz[seed] * weight[seed]
        queue = deque([seed])
        while queue:
            f = queue.popleft()
            length = max(math.sqrt(sx * sx + sy * sy + sz * sz), 1e-30)
            mx, my, mz = sx / length, sy / length, sz / length
            for g in adjacent[starts[f] : starts[f + 1]]:
                if g in in_region or kept[g] or nx[g] * mx + ny[g] * my + nz[g] * mz < cos_max:
                    continue
                in_region.add(g)
                members.append(g)
                sx, sy, sz = sx + nx[g] * weight[g], sy + ny[g] * weight[g], sz + nz[g] * weight[g]
                queue.append(g)
        members_arr = np.asarray(members, dtype=np.int64)
        tried[members_arr] = True
        if float(areas[members_arr].sum()) < min_area:
            continue
        region_faces = faces[members_arr]
        points = vertices[np.unique(region_faces.ravel())]
        normal_sum = np.array([sx, sy, sz])
        normal, offset = fit_plane(points, normal_sum)
        if bowing(points, normal, offset) > max_deviation:
            continue  # curved: its best-fitting paraboloid bows out further than the bound
        if solidity(vertices, region_faces, normal) < MIN_SOLIDITY:
            continue  # a crescent or a ring (a strip along a torus's front): not a flat side
        face_region[members_arr] = len(planes)
        for g in members:
            kept[g] = True
        planes.append(np.append(normal, offset))
    return drop_shallow_creases(face_region, np.asarray(planes, dtype=np.float64).reshape(-1, 4), owner, neighbours, 2 * max_angle_deg)


def drop_shallow_creases(
    face_region: np.ndarray, planes: np.ndarray, face_a: np.ndarray, face_b: np.ndarray, min_crease_deg: float
) -> tuple[np.ndarray, np.ndarray]:
    """Regions and planes without the regions that meet a neighbouring region at a shallow crease.

    face_a, face_b [E]: pairs of faces that share an edge. Two planar regions side by side whose
    normals differ by less than `min_crease_deg` are facets of one curved surface (the rounded
    underside SDS gives a cone), not two flat sides, so both are dropped.
    """
    ra, rb = face_region[face_a], face_region[face_b]
    border = (ra >= 0) & (rb >= 0) & (ra != rb)
    ra, rb = ra[border], rb[border]
    shallow = np.einsum("ij,ij->i", planes[ra, :3], planes[rb, :3]) > np.cos(np.radians(min_crease_deg))
    dropped = np.unique(np.concatenate([ra[shallow], rb[shallow]]))
    if len(dropped) == 0:
        return face_region, planes
    keep = np.setdiff1d(np.arange(len(planes)), dropped)
    renumber = np.full(len(planes) + 1, -1, dtype=np.int64)
    renumber[keep] = np.arange(len(keep))
    return renumber[face_region], planes[keep]  # face_region -1 indexes renumber[-1] = -1


def faces_rings_out(faces: np.ndarray, members: np.ndarray, rings: int) -> np.ndarray:
    """Indices of the faces exactly `rings` shared-edge steps away from the faces `members` [K] (faces [F, 3])."""
    indptr, neighbours = edge_adjacent_faces(faces)
    seen = np.zeros(len(faces), dtype=bool)
    seen[members] = True
    frontier = np.asarray(members, dtype=np.int64)
    for _ in range(rings):
        step = np.concatenate([neighbours[indptr[f] : indptr[f + 1]] for f in frontier]) if len(frontier) else frontier
        frontier = np.unique(step[~seen[step]])
        seen[frontier] = True
    return frontier


def rim_angle_deg(faces: np.ndarray, members: np.ndarray, normal: np.ndarray, normals: np.ndarray, areas: np.ndarray,
                  rings: int = SOFT_RIM_RINGS) -> float:
    """Area-weighted mean angle between a region's plane normal [3] and the normals [F, 3] of the faces
    `rings` steps outside it: about 90° around a box's side, 20–35° around the flat bottom of a dome."""
    ring = faces_rings_out(faces, members, rings)
    if len(ring) == 0:
        return 180.0
    mean_cos = float((normals[ring] @ normal * areas[ring]).sum() / max(float(areas[ring].sum()), 1e-30))
    return float(np.degrees(np.arccos(np.clip(mean_cos, -1.0, 1.0))))


def settle_soft_rimmed_planes(
    vertices: np.ndarray, faces: np.ndarray, face_region: np.ndarray, planes: np.ndarray, normals: np.ndarray
) -> tuple[np.ndarray, int]:
    """planes [R, 4] with the offset of each soft-rimmed region moved inward to the SOFT_RIM_QUANTILE
    of its vertices' heights, and how many were moved.

    A flat side with a soft rim (``rim_angle_deg`` < SOFT_RIM_DEG) is the flattened bottom of a
    rounded bulge. SDS under the toy prior leaves such bulges under cones and cylinders: the prior's
    samples reach lower than the object (docs/stage1_experiments.md), and over the default bench's
    stage-2 meshes their least-squares base planes lay 0.04–0.08 below the true base. There the
    least-squares plane would spread the bulge's lowest level over the whole base; the inward
    quantile keeps the base at the top of the bulge's bottom. Only the measured rim angle decides:
    sides that meet their neighbours at an edge (a box's, a cylinder's top) keep their least-squares
    plane, but a rounded cube bottom can qualify too (2 of the 7 default cubes had one)."""
    _, areas = _normals_areas(vertices, faces)
    planes = planes.copy()
    moved = 0
    for r in range(len(planes)):
        members = np.flatnonzero(face_region == r)
        if rim_angle_deg(faces, members, planes[r, :3], normals, areas) >= SOFT_RIM_DEG:
            continue
        heights = vertices[np.unique(faces[members].ravel())] @ planes[r, :3]
        planes[r, 3] = float(np.quantile(heights, SOFT_RIM_QUANTILE))
        moved += 1
    return planes, moved


def level_planes(
    vertices: np.ndarray, faces: np.ndarray, face_region: np.ndarray, planes: np.ndarray, max_tilt_deg: float
) -> tuple[np.ndarray, int]:
    """planes [R, 4] with each normal within `max_tilt_deg` of the up axis (±y) made exactly ±y, and
    how many were levelled. A levelled plane keeps the height of the old plane under its region's
    vertex centroid.

    Objects stand upright (y up, as toyworld.md's frame and every prior's cameras have it), so a
    nearly level flat side is a base or a top. SDS tilts those by a few degrees. Made level, a mesh
    stands flat on a ground plane or a print bed."""
    planes = planes.copy()
    cos_max = float(np.cos(np.radians(max_tilt_deg)))
    levelled = 0
    for r in range(len(planes)):
        normal, offset = planes[r, :3], planes[r, 3]
        if abs(normal[1]) < cos_max or abs(normal[1]) == 1.0:
            continue
        centre = vertices[np.unique(faces[face_region == r].ravel())].mean(axis=0)
        on_plane = centre - (centre @ normal - offset) * normal
        up = np.array([0.0, np.sign(normal[1]), 0.0])
        planes[r] = np.append(up, up @ on_plane)
        levelled += 1
    return planes, levelled


def collapse_short_edges(vertices: np.ndarray, faces: np.ndarray, min_length: float) -> tuple[np.ndarray, int]:
    """faces [F', 3] with every edge shorter than `min_length` collapsed (its ends merged into the
    lower-numbered vertex, the faces it leaves degenerate dropped), and how many edges were collapsed.

    Projection onto two or three planes can put both ends of an edge on the same line or corner.
    Such a zero-length edge made every simplification of one flattened cube leave two faces touching
    there (112 to 450 faces), so the final check kept it unsimplified (540 faces instead of 78)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    short = e[np.linalg.norm(vertices[e[:, 0]] - vertices[e[:, 1]], axis=1) < min_length]
    if len(short) == 0:
        return faces, 0
    n = len(vertices)
    _, label = connected_components(coo_matrix((np.ones(len(short)), (short[:, 0], short[:, 1])), shape=(n, n)), directed=False)
    lowest = np.full(label.max() + 1, n)
    np.minimum.at(lowest, label, np.arange(n))  # each group of merged vertices becomes its lowest-numbered one
    merged = lowest[label][faces]
    keep = (merged[:, 0] != merged[:, 1]) & (merged[:, 1] != merged[:, 2]) & (merged[:, 2] != merged[:, 0])
    return merged[keep], int(len(np.unique(np.sort(short, axis=1), axis=0)))


def absorb_into_regions(
    vertices: np.ndarray,
    faces: np.ndarray,
    face_region: np.ndarray,
    planes: np.ndarray,
    max_angle_deg: float,
    max_distance: float,
    max_rounds: int = 50,
    normals: np.ndarray | None = None,
) -> np.ndarray:
    """face_region [F] with the faces around planar regions taken in, round by round.

    A face outside every region joins a neighbouring region when its normal is within
    `max_angle_deg` of the region's plane normal (the best such neighbour) and its vertices lie
    within `max_distance` of that plane. This takes in the rounded strips along a box's edges,
    which SDS leaves blurred: each half joins the side it leans to, so the edge becomes sharp.
    `normals` [F, 3]: ``smoothed_normals`` of the surface, when the caller has them already.
    """
    normals = smoothed_normals(vertices, faces) if normals is None else normals
    indptr, neighbours = edge_adjacent_faces(faces)
    region = face_region.copy()
    cos_max = float(np.cos(np.radians(max_angle_deg)))
    for _ in range(max_rounds):
        free = np.flatnonzero(region < 0)
        joins = []
        for f in free:
            near = region[neighbours[indptr[f] : indptr[f + 1]]]
            near = np.unique(near[near >= 0])
            if len(near) == 0:
                continue
            dots = planes[near, :3] @ normals[f]
            best = near[int(np.argmax(dots))]
            if dots.max() < cos_max:
                continue
            dist = np.abs(vertices[faces[f]] @ planes[best, :3] - planes[best, 3]).max()
            if dist <= max_distance:
                joins.append((f, best))
        if not joins:
            break
        for f, r in joins:
            region[f] = r
    return region


def project_to_planes(vertices: np.ndarray, faces: np.ndarray, face_region: np.ndarray, planes: np.ndarray) -> np.ndarray:
    """Vertices [V, 3] moved onto the planes [R, 4] of the regions of their faces (face_region [F]).

    One region: the foot of the perpendicular. Several: the point nearest the vertex that lies on
    all of their planes (a line for two, a corner for three), solved as a stiff least-squares
    problem so that near-parallel planes meet halfway instead of far away.
    """
    out = np.array(vertices, dtype=np.float64)
    corner_faces = np.repeat(np.arange(len(faces)), 3)
    corner_vertices = faces.ravel()
    planar = face_region[corner_faces] >= 0
    pairs = np.unique(np.stack([corner_vertices[planar], face_region[corner_faces[planar]]], axis=1), axis=0)
    if len(pairs) == 0:
        return out
    vertex_ids, starts, counts = np.unique(pairs[:, 0], return_index=True, return_counts=True)
    single = counts == 1
    v1, r1 = vertex_ids[single], pairs[starts[single], 1]
    n, d = planes[r1, :3], planes[r1, 3]
    out[v1] -= ((np.einsum("ij,ij->i", out[v1], n) - d)[:, None]) * n
    stiffness = 1e6
    for vid, start, count in zip(vertex_ids[~single], starts[~single], counts[~single]):
        p = planes[pairs[start : start + count, 1]]  # [k, 4]
        lhs = np.eye(3) + stiffness * p[:, :3].T @ p[:, :3]
        rhs = vertices[vid] + stiffness * p[:, :3].T @ p[:, 3]
        out[vid] = np.linalg.solve(lhs, rhs)
    return out


def vertex_adjacency(faces: np.ndarray, num_vertices: int):
    """The symmetric 0/1 matrix [V, V] (scipy CSR) of the vertices that faces [F, 3] join by an edge."""
    import scipy.sparse as sp

    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    adj = sp.csr_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(num_vertices, num_vertices))
    return ((adj + adj.T) > 0).astype(np.float64)


# A face of a region that projection turned over, or squashed to less than this share of its area,
# is folded (relax_within_planes); faces of less than DEGENERATE_SHARE of the largest face's area
# before projection are left out (a sliver's sign after projection is rounding).
FOLD_AREA_SHARE = 0.1
DEGENERATE_SHARE = 1e-9


def _doubled_area_vectors(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """[F, 3] the faces' cross products (b − a) × (c − a): their normals times twice their areas."""
    return np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]])


def folded_faces(projected: np.ndarray, before: np.ndarray, faces: np.ndarray, face_region: np.ndarray, planes: np.ndarray) -> np.ndarray:
    """[F] bool: the faces [F, 3] of a region (face_region [F] ≥ 0) that moving their vertices from
    `before` [V, 3] to `projected` [V, 3] (onto the planes [R, 4], outward normals) left turned
    over against their plane's normal or squashed to less than FOLD_AREA_SHARE of their area."""
    on = face_region >= 0
    area_before = np.linalg.norm(_doubled_area_vectors(before, faces), axis=1)
    along_normal = np.zeros(len(faces))
    along_normal[on] = np.einsum("ij,ij->i", _doubled_area_vectors(projected, faces)[on], planes[face_region[on], :3])
    not_degenerate = area_before > DEGENERATE_SHARE * (area_before.max() if len(faces) else 0.0)
    return on & not_degenerate & (along_normal <= FOLD_AREA_SHARE * area_before)


def relax_within_planes(
    projected: np.ndarray, before: np.ndarray, faces: np.ndarray, face_region: np.ndarray, planes: np.ndarray, rounds: int = 20
) -> np.ndarray:
    """Vertices [V, 3]: `projected` (the vertices `before` [V, 3] put onto their regions' planes)
    with the vertices of folded faces (``folded_faces``) that are interior to their region (all of
    whose faces are in it) moved, round by round, to the mean of their neighbours and back onto
    the region's plane, until no face is folded (at most `rounds` rounds).

    Projecting a bumpy patch onto its plane folds the triangles that stood steeply on a bump
    (flipped or squashed in the plane); umbrella smoothing inside the plane unfolds them, and the
    region's border (its lines and corners) stays where it is. Only the folds' vertices move, and
    only while a fold is left: on a simplified mesh a vertex's neighbours can lie all to one side (a
    cap's rim vertex joined to the cap's far side), and smoothing every interior vertex for all the
    rounds took such rim vertices up to 0.55 units inwards (docs/stage3_flatten.md, forty-third
    session).
    """
    import scipy.sparse as sp

    n = len(projected)
    corner_region = np.repeat(face_region, 3)
    ids = faces.ravel()
    lo = np.full(n, np.iinfo(np.int64).max)
    hi = np.full(n, -2)
    np.minimum.at(lo, ids, corner_region)
    np.maximum.at(hi, ids, corner_region)
    folded = folded_faces(projected, before, faces, face_region, planes)
    in_a_fold = np.zeros(n, dtype=bool)
    in_a_fold[faces[folded].ravel()] = True
    movable = (lo == hi) & (hi >= 0) & in_a_fold
    if not movable.any():
        return projected
    adj = vertex_adjacency(faces, n)
    mean = sp.diags(1.0 / np.maximum(np.asarray(adj.sum(axis=1)).ravel(), 1.0)) @ adj
    out = np.array(projected, dtype=np.float64)
    idx = np.flatnonzero(movable)
    nrm, off = planes[hi[idx], :3], planes[hi[idx], 3]
    for _ in range(rounds):
        p = (mean @ out)[idx]
        out[idx] = p - (np.einsum("ij,ij->i", p, nrm) - off)[:, None] * nrm
        if not (folded_faces(out, before, faces, face_region, planes) & folded).any():  # the first folds are undone
            break
    return out


def spread_moves(vertices: np.ndarray, faces: np.ndarray, moved: np.ndarray, fixed: np.ndarray, decay: float = 0.05,
                 reach: float | None = None) -> np.ndarray:
    """Vertices [V, 3]: the `fixed` [V] bool ones at `moved`, the others moved smoothly with them.

    The others' displacement solves a screened Laplace equation over the mesh's edges
    ((L + decay I) δ = 0 with δ given on the fixed vertices), so it fades over a few edges away from
    the planar regions instead of leaving a step at their border. Edges are counted, not measured,
    so on a simplified mesh a few edges can be long: a cone's apex is one edge from its base. With
    `reach` (absolute units), vertices farther than that from every fixed vertex keep their place.
    """
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla
    from scipy.spatial import cKDTree

    if reach is not None and fixed.any() and not fixed.all():
        distance, _ = cKDTree(vertices[fixed]).query(vertices[~fixed])
        far = np.flatnonzero(~fixed)[distance > reach]
        fixed, moved = fixed.copy(), moved.copy()
        fixed[far], moved[far] = True, vertices[far]
    n = len(vertices)
    free = ~fixed
    if not free.any() or not fixed.any():
        return np.where(fixed[:, None], moved, vertices)
    adj = vertex_adjacency(faces, n)
    lap = sp.diags(np.asarray(adj.sum(axis=1)).ravel() + decay) - adj
    fi, ci = np.flatnonzero(free), np.flatnonzero(fixed)
    delta_fixed = moved[ci] - vertices[ci]
    a_ff = lap[fi][:, fi].tocsc()
    rhs = -(lap[fi][:, ci] @ delta_fixed)
    delta_free = spla.splu(a_ff).solve(rhs)
    out = np.array(vertices, dtype=np.float64)
    out[ci] = moved[ci]
    out[fi] += delta_free
    return out


def regions_of_faces(
    dense_vertices: np.ndarray, dense_faces: np.ndarray, dense_region: np.ndarray, vertices: np.ndarray, faces: np.ndarray
) -> np.ndarray:
    """Regions [F] of the faces [F, 3] of a simplified copy of a dense surface whose faces [G, 3]
    have regions dense_region [G]: each face takes the region of the dense face nearest its centroid."""
    from meshfusion.mesh.distance import SurfaceQuery

    _, nearest, _ = SurfaceQuery(dense_vertices, dense_faces).closest(vertices[faces].mean(axis=1))
    return dense_region[nearest]


def flatten_onto_planes(
    vertices: np.ndarray, faces: np.ndarray, face_region: np.ndarray, planes: np.ndarray, max_move: float
) -> PlanarResult:
    """Vertices of the faces [F, 3] in a region (face_region [F], planes [R, 4]) onto their planes.

    Projection (``project_to_planes``), unfolding inside the planes (``relax_within_planes``), each
    move shortened to at most `max_move`, and the other vertices within `max_move` of the moved ones
    carried along smoothly (``spread_moves``; those farther away keep their place). Where a face
    turned over (a flat side's face against its plane's normal, any other against its input
    normal) or crosses another face, its vertices are let go of their planes and carried along
    with the rest instead (up to ``FREEING_ROUNDS`` rounds);
    vertices of faces that still cross keep their input positions, and if crossings remain after
    that the input is returned with gave_up set.
    """
    from meshfusion.mesh.intersect import revert_self_intersections, self_intersecting_pairs

    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    target = project_to_planes(vertices, faces, face_region, planes)
    target = relax_within_planes(target, vertices, faces, face_region, planes)
    delta = target - vertices
    length = np.linalg.norm(delta, axis=1, keepdims=True)
    target = vertices + delta * np.minimum(1.0, max_move / np.maximum(length, 1e-30))
    fixed = np.zeros(len(vertices), dtype=bool)
    fixed[faces[face_region >= 0].ravel()] = True
    normals_before, _ = _normals_areas(vertices, faces)
    on_a_side = face_region >= 0
    reference = normals_before.copy()  # [F, 3]
    reference[on_a_side] = planes[face_region[on_a_side], :3]
    for _ in range(FREEING_ROUNDS):
        moved = spread_moves(vertices, faces, target, fixed, reach=max_move)
        normals_after, _ = _normals_areas(moved, faces)
        # a flat side's face is turned over where it faces against its plane (unfolding may have
        # turned one that projection folded back against its input normal: that is not a flip);
        # any other face, where it faces against its input normal
        turned = np.flatnonzero(np.einsum("ij,ij->i", reference, normals_after) < 0)
        crossing = np.unique(np.asarray(self_intersecting_pairs(moved, faces)).ravel())
        bad = np.union1d(turned, crossing).astype(np.int64)
        if len(bad) == 0:
            break
        fixed[faces[bad].ravel()] = False
    moved, reverted, ok = revert_self_intersections(vertices, moved, faces)
    if not ok:
        return PlanarResult(vertices.copy(), face_region, planes, 0.0, 0, True)
    return PlanarResult(moved, face_region, planes, float(np.linalg.norm(moved - vertices, axis=1).max()), reverted, False)


def polyhedron_of_planes(planes: np.ndarray, inside: np.ndarray, merge: float) -> tuple[np.ndarray, np.ndarray] | None:
    """The convex polyhedron ∩ {x : n_i · x ≤ d_i} of planes [R, 4] (outward unit normals n_i), as a
    closed triangle mesh (vertices [V, 3], faces [F, 3], outward), or None when it is unbounded, has
    no volume, or ``inside`` [3] is not strictly inside every plane.

    Its corners are the points where three planes meet that lie inside all the others. Corners
    closer than ``merge`` are merged into one, where several planes nearly meet at one point, so
    that no sliver faces are left there: the point nearest to all their planes (least squares),
    or their mean where those planes do not pin a point down. Boundedness: with a large box added
    to the planes, no corner may lie on the box."""
    import trimesh

    n, d = planes[:, :3], planes[:, 3]
    if len(planes) < 4 or np.any(n @ inside >= d):
        return None
    far = 10.0 * (float(np.abs(d - n @ inside).max()) + float(np.abs(inside).max()) + 1.0)
    box = np.concatenate([np.eye(3), -np.eye(3)])
    normals = np.concatenate([n, box])
    offsets = np.concatenate([d, far + box @ inside])
    corners, corner_planes = [], []
    for ijk in itertools.combinations(range(len(normals)), 3):
        a = normals[list(ijk)]
        if abs(np.linalg.det(a)) < 1e-9:
            continue
        x = np.linalg.solve(a, offsets[list(ijk)])
        if np.all(normals @ x <= offsets + 1e-9 * far):
            corners.append(x)
            corner_planes.append(ijk)
    if len(corners) < 4:
        return None
    corners = np.asarray(corners)
    if np.any(np.abs(corners - inside).max(axis=1) > 0.5 * far):
        return None  # a corner on the box: the planes leave the polyhedron open in some direction
    merged: list[list[int]] = []  # indices into corners
    for i, x in enumerate(corners):
        for group in merged:
            if np.linalg.norm(x - corners[group].mean(axis=0)) < merge:
                group.append(i)
                break
        else:
            merged.append([i])
    points = np.asarray([_merged_corner(corners[g], normals, offsets, [corner_planes[i] for i in g]) for g in merged])
    if len(points) < 4:
        return None
    hull = trimesh.convex.convex_hull(points)
    if not hull.is_volume:
        return None
    return np.asarray(hull.vertices, dtype=np.float64), np.asarray(hull.faces, dtype=np.int64)


def _merged_corner(corners: np.ndarray, normals: np.ndarray, offsets: np.ndarray, triples: list[tuple[int, int, int]]) -> np.ndarray:
    """One point for corners [K, 3] that are merged: the least-squares point of the planes that meet
    at them (each corner's three), or their mean where those planes leave it loose along some
    direction (the smallest singular value under 1% of the largest)."""
    if len(corners) == 1:
        return corners[0]
    planes = sorted(set(itertools.chain.from_iterable(triples)))
    a, b = normals[planes], offsets[planes]
    singular = np.linalg.svd(a, compute_uv=False)
    if singular[-1] < 0.01 * singular[0]:
        return corners.mean(axis=0)
    return np.linalg.lstsq(a, b, rcond=None)[0]


def _plane_of_faces(vertices: np.ndarray, faces: np.ndarray, chosen: np.ndarray, min_alignment: float) -> np.ndarray | None:
    """A plane [4] (unit normal n, offset d) through the faces `faces[chosen]`: n is their
    area-weighted mean normal, whose length must be at least ``min_alignment`` of their area, and d
    is the median of n · x over their vertices. None when they do not face one way."""
    if len(chosen) == 0:
        return None
    tri = vertices[faces[chosen]]  # [U, 3, 3]
    weighted = 0.5 * np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # [U, 3] normal · area
    area = float(np.linalg.norm(weighted, axis=1).sum())
    total = weighted.sum(axis=0)
    if area <= 0 or np.linalg.norm(total) < min_alignment * area:
        return None
    n = total / np.linalg.norm(total)
    return np.array([*n, float(np.median(vertices[np.unique(faces[chosen])] @ n))])


def plane_of_uncovered_surface(vertices: np.ndarray, faces: np.ndarray, face_region: np.ndarray,
                               min_alignment: float = 0.5) -> np.ndarray | None:
    """A plane [4] (unit normal n, offset d) for the faces [F, 3] that no flat side covers
    (face_region [F] is −1), when they face one way: n is their area-weighted mean normal, and the
    length of that mean must be at least ``min_alignment`` of their area (a band all round, as
    on a cylinder, has a mean near zero). d is the median of n · x over their vertices, so the
    plane cuts through the middle of a rounded-off side. None when too little faces one way."""
    return _plane_of_faces(vertices, faces, np.flatnonzero(face_region < 0), min_alignment)


def planes_opposite_unpaired_sides(vertices: np.ndarray, faces: np.ndarray, face_region: np.ndarray, planes: np.ndarray,
                                   min_area_fraction: float = 0.05, max_angle_deg: float = 45.0,
                                   paired_angle_deg: float = 20.0) -> np.ndarray:
    """Planes [K, 4] for the sides a box is missing opposite the flat sides it has: for each plane
    of `planes` [R, 4] with no other plane facing within ``paired_angle_deg`` of its opposite, the
    faces [F, 3] that no flat side covers (face_region [F] is −1) and that face within
    ``max_angle_deg`` of that opposite give a plane (as plane_of_uncovered_surface does) when they
    hold at least ``min_area_fraction`` of the surface. SDS rounds off two sides of a box at once
    (its bottom, and the front under a painted mark), where one plane through all the uncovered
    surface would tilt between them. K may be 0."""
    n = planes[:, :3]
    unit, area = _normals_areas(vertices, faces)  # [F, 3], [F]
    uncovered = face_region < 0
    paired_cos = np.cos(np.radians(paired_angle_deg))
    found = []
    for i in range(len(planes)):
        if np.any(n @ -n[i] >= paired_cos):
            continue
        facing = np.flatnonzero(uncovered & (unit @ -n[i] >= np.cos(np.radians(max_angle_deg))))
        if area[facing].sum() < min_area_fraction * area.sum():
            continue
        plane = _plane_of_faces(vertices, faces, facing, 0.5)
        if plane is not None:
            found.append(plane)
    return np.asarray(found, dtype=np.float64).reshape(-1, 4)
