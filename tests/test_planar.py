"""Planar regions: a bumpy cube's sides are found and flattened, curved surfaces are left alone."""

import numpy as np
import trimesh

from meshfusion.mesh.pipeline import PlanarSettings, clean_mesh
from meshfusion.mesh.planar import (SOFT_RIM_DEG, collapse_short_edges, edge_adjacent_faces, faces_rings_out, find_planar_regions, flatten_onto_planes, folded_faces, level_planes,
                                    plane_of_uncovered_surface, planes_opposite_unpaired_sides, polyhedron_of_planes, project_to_planes, relax_within_planes, rim_angle_deg, settle_soft_rimmed_planes, spread_moves,
                                    smoothed_normals, solidity)


def _bumpy(mesh: trimesh.Trimesh, amplitude: float, seed: int = 0) -> trimesh.Trimesh:
    """The mesh with every vertex moved along its normal by up to ±amplitude."""
    v = np.asarray(mesh.vertices, dtype=np.float64)
    bumps = np.random.default_rng(seed).uniform(-amplitude, amplitude, (len(v), 1))
    return trimesh.Trimesh(v + mesh.vertex_normals * bumps, mesh.faces, process=False)


def _cube(subdivisions: int = 4) -> trimesh.Trimesh:
    m = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    for _ in range(subdivisions):
        m = m.subdivide()
    return m


def _distance_to_cube_sides(v: np.ndarray) -> np.ndarray:
    return np.abs(np.abs(v).max(axis=1) - 0.5)


def test_edge_adjacent_faces_of_a_square():
    f = np.array([[0, 1, 2], [0, 2, 3]])
    indptr, neighbours = edge_adjacent_faces(f)
    assert indptr.tolist() == [0, 1, 2]
    assert neighbours.tolist() == [1, 0]


def test_solidity_of_a_square_and_a_ring():
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=np.float64)
    assert abs(solidity(v, np.array([[0, 1, 2], [0, 2, 3]]), np.array([0.0, 0.0, 1.0])) - 1.0) < 1e-9
    inner = 0.8 * (v - 0.5) + 0.5  # a thin frame: 1 - 0.64 of the hull's area
    ring_v = np.concatenate([inner, v])
    ring = np.array([[i, (i + 1) % 4, 4 + i] for i in range(4)] + [[(i + 1) % 4, 4 + (i + 1) % 4, 4 + i] for i in range(4)])
    assert abs(solidity(ring_v, ring, np.array([0.0, 0.0, 1.0])) - 0.36) < 1e-9


def test_projection_onto_one_two_and_three_planes():
    # three faces, one per region, around vertex 0; vertex 1 is shared by regions 0 and 1 only
    v = np.array([[0.1, 0.2, 0.3], [0.05, 0.3, 0.6], [0.5, 0.5, 0.5], [0.9, 0.1, 0.2], [0.2, 0.8, 0.1]])
    f = np.array([[0, 1, 2], [0, 3, 1], [0, 4, 3]])
    planes = np.array([[1.0, 0, 0, 0.0], [0, 1.0, 0, 0.0], [0, 0, 1.0, 0.0]])  # x = 0, y = 0, z = 0
    out = project_to_planes(v, f, np.array([0, 1, 2]), planes)
    np.testing.assert_allclose(out[0], [0, 0, 0], atol=1e-5)  # on all three: the corner
    np.testing.assert_allclose(out[1], [0, 0, 0.6], atol=1e-5)  # on x = 0 and y = 0: the z axis
    np.testing.assert_allclose(out[2], [0, 0.5, 0.5], atol=1e-12)  # region 0 only: x = 0
    np.testing.assert_allclose(out[4], [0.2, 0.8, 0], atol=1e-12)  # region 2 only: z = 0


def _flat_grid(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A n×n grid of vertices in z = 0 (vertices [n², 3], faces [2(n − 1)², 3] facing +z) and its
    face regions [2(n − 1)²]: 0 for the cells inside the outer ring of cells, −1 for the ring."""
    xs, ys = np.meshgrid(np.arange(float(n)), np.arange(float(n)), indexing="ij")
    v = np.stack([xs.ravel(), ys.ravel(), np.zeros(n * n)], axis=1)
    f, region = [], []
    for i in range(n - 1):
        for j in range(n - 1):
            a, b, c, d = n * i + j, n * (i + 1) + j, n * (i + 1) + j + 1, n * i + j + 1
            f += [[a, b, c], [a, c, d]]
            region += [0 if 1 <= i <= n - 3 and 1 <= j <= n - 3 else -1] * 2
    return v, np.array(f), np.array(region)


def test_relaxing_unfolds_a_flipped_triangle_in_its_plane():
    # a 5x5 grid of vertices in z = 0; the 2x2 cells in the middle are the region, the ring of cells
    # around them is not; the centre vertex (the region's only interior one) was pushed past its
    # neighbours, so some of its triangles turned over
    n = 5
    v, f, region = _flat_grid(n)
    centre = n * 2 + 2
    v[centre] = [3.6, 2.0, 0.0]

    def turned_over(vv):
        normal = np.cross(vv[f[:, 1]] - vv[f[:, 0]], vv[f[:, 2]] - vv[f[:, 0]])
        return int((normal[:, 2] < 0).sum())

    assert turned_over(v) > 0
    out = relax_within_planes(v, v, f, region, np.array([[0.0, 0.0, 1.0, 0.0]]))
    assert turned_over(out) == 0
    np.testing.assert_allclose(out[centre], [2.0, 2.0, 0.0], atol=1e-6)  # the mean of its neighbours
    np.testing.assert_array_equal(np.delete(out, centre, axis=0), np.delete(v, centre, axis=0))  # the rest stays


def test_relaxing_moves_only_the_vertices_of_folded_faces():
    # a 7x7 grid of vertices in z = 0, its inner 4x4 cells the region; one interior vertex pushed
    # past its neighbour folds its faces. Only that fold's vertices move; the region's other
    # interior vertices, which smoothing would also have pulled about, stay where they are.
    n = 7
    v, f, region = _flat_grid(n)
    v[:, :2] += np.random.default_rng(0).uniform(-0.2, 0.2, (n * n, 2))  # not a regular grid: smoothing would move every vertex
    plane = np.array([[0.0, 0.0, 1.0, 0.0]])
    np.testing.assert_array_equal(relax_within_planes(v, v, f, region, plane), v)  # nothing folded: nothing moves
    pushed = v.copy()
    pushed[n * 2 + 2, 0] += 1.6  # past the vertex at (3, 2)
    folded = folded_faces(pushed, pushed, f, region, plane)
    assert folded.any()
    out = relax_within_planes(pushed, pushed, f, region, plane)
    normal = np.cross(out[f[:, 1]] - out[f[:, 0]], out[f[:, 2]] - out[f[:, 0]])
    assert (normal[:, 2] > 0).all()
    in_a_fold = np.unique(f[folded].ravel())
    still = np.setdiff1d(np.arange(n * n), in_a_fold)
    np.testing.assert_array_equal(out[still], pushed[still])
    assert not np.allclose(out[n * 2 + 2], pushed[n * 2 + 2])


def _grid_with_a_bump(lift: float, push: float, n: int = 5):
    """A n×n grid of vertices in z = 0 (faces facing +z), its inner cells a region of the plane
    z = 0, and its centre vertex lifted by `lift` and pushed by `push` along x (the next vertex is
    1 away). Lifted 1 and pushed 1.6, two of its faces lean back (their normals point to −z) and
    projection turns them over; lifted 3 and pushed 0.9, two stand steep and projection leaves them
    2–3% of their area, the right way up."""
    v, f, region = _flat_grid(n)
    centre = n * (n // 2) + n // 2
    v[centre] += [push, 0.0, lift]
    return v, f, region, centre, np.array([[0.0, 0.0, 1.0, 0.0]])


def test_folded_faces_are_the_turned_over_and_the_squashed_ones():
    for lift, push, turned_over in ((1.0, 1.6, True), (3.0, 0.9, False)):
        v, f, region, centre, plane = _grid_with_a_bump(lift, push)
        projected = project_to_planes(v, f, region, plane)
        folded = folded_faces(projected, v, f, region, plane)
        area_before = np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
        up = np.cross(projected[f[:, 1]] - projected[f[:, 0]], projected[f[:, 2]] - projected[f[:, 0]])[:, 2]
        assert (up < 0).any() == turned_over
        expected = (region >= 0) & (up <= 0.1 * area_before)
        assert expected.sum() == 2, expected.sum()
        np.testing.assert_array_equal(folded, expected)
        assert (f[folded] == centre).any(axis=1).all()


def test_flattening_keeps_an_unfolded_bump_on_its_plane():
    """The fold's faces leaned back before (their normals against the plane's): unfolded, they face
    along it. That is not a face turned over, so the vertex stays on the plane."""
    v, f, region, centre, plane = _grid_with_a_bump(1.0, 1.6)
    res = flatten_onto_planes(v, f, region, plane, max_move=10.0)
    np.testing.assert_allclose(res.vertices[centre], [2.0, 2.0, 0.0], atol=1e-6)
    up = np.cross(res.vertices[f[:, 1]] - res.vertices[f[:, 0]], res.vertices[f[:, 2]] - res.vertices[f[:, 0]])[:, 2]
    assert (up > 0).all()


def test_clean_mesh_flattens_a_cylinder_s_caps_without_pulling_their_rims_in():
    """Smoothing every interior vertex of a simplified cap pulled its rim vertices up to 5% of the
    diagonal inwards (the flattening's cap): at a 0.2% bound the result was 1.7% from the cleaned
    mesh with 572 faces. Relaxing only the folds, the largest move is 1% and the result has 170
    faces."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from mesh_corpus import marching_cubes_mesh

    def cylinder_sdf(p):
        q, h = np.hypot(p[..., 0], p[..., 1]) - 0.5, np.abs(p[..., 2]) - 0.45
        return np.minimum(np.maximum(q, h), 0) + np.hypot(np.maximum(q, 0), np.maximum(h, 0))

    out = clean_mesh(marching_cubes_mesh(cylinder_sdf, 64), max_error=0.002, planar=PlanarSettings(polyhedron=False))
    r = out.report
    assert r["planar"]["regions"] == 2
    assert r["planar"]["max_move_relative"] < 0.02
    # each simplification within the bound of its input, and the flattening's move between them
    assert r["hausdorff_vs_cleaned_relative"] < 2 * 0.002 + r["planar"]["max_move_relative"]
    assert len(out.mesh.faces) < 250


def test_collapse_short_edges_merges_an_edge_flattened_to_a_point():
    # a fan of 4 triangles around vertex 0 on a square; vertex 5 was projected onto vertex 1's corner
    v = np.array([[0.5, 0.5, 0], [0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [1e-9, 0, 0]], dtype=np.float64)
    f = np.array([[0, 5, 2], [0, 2, 3], [0, 3, 4], [0, 4, 1], [0, 1, 5]])
    out, n = collapse_short_edges(v, f, 1e-6)
    assert n == 1
    assert out.tolist() == [[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 1]]  # 5 became 1; the sliver [0, 1, 5] is gone
    same, none = collapse_short_edges(v, f, 1e-12)
    assert none == 0 and same is f


def test_faces_rings_out_of_one_face_of_a_strip():
    # a strip of 6 triangles, each sharing an edge with the next
    f = np.array([[i, i + 1, i + 2] for i in range(6)])
    assert faces_rings_out(f, np.array([2]), 1).tolist() == [1, 3]
    assert faces_rings_out(f, np.array([2]), 2).tolist() == [0, 4]
    assert faces_rings_out(f, np.array([0, 1]), 3).tolist() == [4]


def _bottom_region(mesh: trimesh.Trimesh, max_angle_deg: float = 20.0) -> np.ndarray:
    """face_region [F]: 0 for the faces whose normal is within max_angle_deg of −y, else −1."""
    down = mesh.face_normals @ np.array([0.0, -1.0, 0.0]) > np.cos(np.radians(max_angle_deg))
    return np.where(down, 0, -1)


def test_a_domes_bottom_has_a_soft_rim_and_settles_inward_a_boxs_bottom_does_not():
    for mesh, soft in ((trimesh.creation.icosphere(subdivisions=4, radius=0.5), True), (_bumpy(_cube(), 0.01), False)):
        v, f = np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)
        region = _bottom_region(mesh)
        members = np.flatnonzero(region == 0)
        heights = v[np.unique(f[members].ravel())] @ np.array([0.0, -1.0, 0.0])
        plane = np.array([[0.0, -1.0, 0.0, float(heights.mean())]])
        normals = smoothed_normals(v, f)
        angle = rim_angle_deg(f, members, plane[0, :3], normals, mesh.area_faces)
        assert (angle < SOFT_RIM_DEG) == soft, angle
        settled, moved = settle_soft_rimmed_planes(v, f, region, plane, normals)
        assert moved == int(soft)
        if soft:  # the sphere's cap spans heights 0.47–0.5: the plane moves up towards the cap's rim
            assert abs(settled[0, 3] - np.quantile(heights, 0.05)) < 1e-12 and settled[0, 3] < plane[0, 3] - 0.005
        else:
            assert abs(angle - 90) < 5
            np.testing.assert_array_equal(settled, plane)


def test_clean_mesh_raises_a_domes_flat_bottom_to_its_soft_rim():
    """A sphere cut flat at y = −0.45: its base fades into the sphere (a soft rim), so stage 3 puts
    the base's plane at its region's inward 5% quantile, higher than the least-squares plane."""
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.5)
    v = np.asarray(sphere.vertices).copy()
    v[:, 1] = np.maximum(v[:, 1], -0.45)
    dome = trimesh.Trimesh(v, sphere.faces, process=False)
    settled = clean_mesh(dome, 0.01, planar=PlanarSettings())
    least_squares = clean_mesh(dome, 0.01, planar=PlanarSettings(settle_soft_rims=False))
    assert settled.report["planar"]["regions"] == 1 and settled.report["planar"]["soft_rimmed_regions"] == 1
    assert least_squares.report["planar"]["soft_rimmed_regions"] == 0
    base = lambda r: float(np.asarray(r.mesh.vertices)[:, 1].min())  # noqa: E731
    assert base(settled) > base(least_squares) + 0.005


def test_level_planes_levels_only_the_nearly_level_ones_at_their_height():
    """Three one-triangle regions: a base tilted 3° (levelled at its centre's height), one tilted 10°
    and a vertical side (both kept)."""
    v = np.array([[-1, 0, -1], [1, 0, -1], [0, 0, 1], [0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float64)
    f = np.array([[0, 1, 2], [3, 4, 5], [6, 7, 8]])
    tilt = lambda deg: np.array([0.0, -np.cos(np.radians(deg)), np.sin(np.radians(deg))])  # noqa: E731
    planes = np.array([np.append(tilt(3), 0.5), np.append(tilt(10), 0.5), [1.0, 0.0, 0.0, 0.2]])
    levelled, count = level_planes(v, f, np.arange(3), planes, 5.0)
    assert count == 1
    centre = v[:3].mean(axis=0)
    on_old = centre - (centre @ planes[0, :3] - planes[0, 3]) * planes[0, :3]  # the old plane under the centre
    assert np.allclose(levelled[0], [0.0, -1.0, 0.0, -on_old[1]])
    assert np.allclose(levelled[1:], planes[1:])


def test_clean_mesh_levels_a_cylinders_slightly_tilted_base():
    """A cylinder whose bottom cap leans 3° (0.042 across its 0.8 diameter): stage 3 flattens it level,
    every bottom vertex at one height; with levelling off the cap keeps its slope."""
    cyl = trimesh.creation.cylinder(radius=0.4, height=0.9, sections=48).subdivide().subdivide().subdivide()
    v = np.asarray(cyl.vertices, dtype=np.float64).copy()
    v[:, 1], v[:, 2] = v[:, 2], -v[:, 1]  # trimesh's axis is z; toyworld's up is y
    v[:, 1] += np.tan(np.radians(3.0)) * v[:, 2] * np.clip((-v[:, 1] - 0.2) / 0.25, 0.0, 1.0)  # the side bends into the cap's slope
    tilted = trimesh.Trimesh(v, cyl.faces, process=False)
    spread = lambda r: float(np.ptp(np.asarray(r.mesh.vertices)[np.asarray(r.mesh.vertices)[:, 1] < -0.4, 1]))  # noqa: E731
    level = clean_mesh(tilted, 0.01, planar=PlanarSettings())
    kept = clean_mesh(tilted, 0.01, planar=PlanarSettings(level_within_deg=0.0))
    assert level.report["planar"]["levelled_regions"] >= 1 and kept.report["planar"]["levelled_regions"] == 0
    assert spread(level) < 1e-6
    assert spread(kept) > 0.03


def test_spread_moves_reach_keeps_far_vertices_in_place():
    """A strip of triangles along x, 0.1 apart: its two vertices at x = 0 move up by 0.1. Without a
    reach the move spreads along the strip; with a reach of 0.15 the vertices from x = 0.2 on stay."""
    n = 8
    v = np.array([[0.1 * i, y, 0.0] for i in range(n) for y in (0.0, 0.1)])
    f = np.array([t for i in range(n - 1) for t in ([2 * i, 2 * i + 2, 2 * i + 1], [2 * i + 1, 2 * i + 2, 2 * i + 3])])
    fixed = v[:, 0] == 0.0
    moved = v + np.where(fixed[:, None], [0.0, 0.0, 0.1], 0.0)
    spread = spread_moves(v, f, moved, fixed)
    reached = spread_moves(v, f, moved, fixed, reach=0.15)
    far = v[:, 0] >= 0.2
    assert (spread[far, 2] > 1e-4).any()
    assert np.array_equal(reached[far], v[far])
    assert np.allclose(reached[fixed], moved[fixed]) and (reached[(v[:, 0] == 0.1), 2] > 0.01).all()


def test_bumpy_cube_has_six_sides():
    m = _bumpy(_cube(), 0.01)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    region, planes = find_planar_regions(v, f, 20.0, 0.05, 0.015 * np.sqrt(3))
    assert len(planes) == 6
    axes = np.sort(np.round(np.abs(planes[:, :3]).argmax(axis=1) * 2 + (planes[:, :3].sum(axis=1) > 0)))
    assert axes.tolist() == [0, 1, 2, 3, 4, 5]  # -x, +x, -y, +y, -z, +z once each
    np.testing.assert_allclose(planes[:, 3], 0.5, atol=0.005)
    assert (region >= 0).mean() > 0.9


def test_sphere_and_torus_have_no_planar_regions():
    for m in (trimesh.creation.icosphere(subdivisions=4, radius=0.5), trimesh.creation.torus(0.35, 0.15, 64, 32)):
        m = _bumpy(m, 0.005)
        v, f = np.asarray(m.vertices), np.asarray(m.faces)
        diag = float(np.linalg.norm(m.extents))
        _, planes = find_planar_regions(v, f, 20.0, 0.05, 0.015 * diag)
        assert len(planes) == 0


def test_flattening_never_makes_the_surface_cross_itself():
    m = _bumpy(_cube(3), 0.02, seed=3)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    region, planes = find_planar_regions(v, f, 20.0, 0.05, 0.03)
    res = flatten_onto_planes(v, f, region, planes, max_move=0.05)
    from meshfusion.mesh.intersect import self_intersecting_pairs

    assert not res.gave_up
    assert len(self_intersecting_pairs(res.vertices, f)) == 0
    assert np.linalg.norm(res.vertices - v, axis=1).max() <= 0.05 + 1e-9


def test_clean_mesh_makes_a_bumpy_cube_a_few_triangles():
    m = _bumpy(_cube(), 0.01)
    plain = clean_mesh(m, max_error=0.005)
    flat = clean_mesh(m, max_error=0.005, planar=PlanarSettings(polyhedron=False))
    assert len(plain.mesh.faces) > 200  # the bumps (±0.01) exceed the bound (0.0087): it cannot merge them
    assert len(flat.mesh.faces) <= 24  # a cube needs 12
    assert flat.mesh.is_watertight
    assert _distance_to_cube_sides(np.asarray(flat.mesh.vertices)).max() < 0.015
    assert flat.report["planar"]["regions"] == 6
    assert flat.report["faces_before_flattening"] == len(plain.mesh.faces)


def test_clean_mesh_leaves_a_sphere_as_it_was():
    m = _bumpy(trimesh.creation.icosphere(subdivisions=4, radius=0.5), 0.005)
    plain = clean_mesh(m, max_error=0.005)
    flat = clean_mesh(m, max_error=0.005, planar=PlanarSettings())
    assert flat.report["planar"]["regions"] == 0
    assert flat.report["polyhedron"] == {"planes": 0, "accepted": False, "reason": "fewer than four flat sides"}
    np.testing.assert_array_equal(flat.mesh.faces, plain.mesh.faces)
    np.testing.assert_allclose(flat.mesh.vertices, plain.mesh.vertices)


_CUBE_PLANES = np.array([[1, 0, 0, 0.5], [-1, 0, 0, 0.5], [0, 1, 0, 0.5], [0, -1, 0, 0.5], [0, 0, 1, 0.5], [0, 0, -1, 0.5]], dtype=float)


def test_polyhedron_of_a_cubes_six_planes_and_of_none_with_a_side_missing():
    v, f = polyhedron_of_planes(_CUBE_PLANES, np.zeros(3), merge=0.01)
    cube = trimesh.Trimesh(v, f, process=False)
    assert len(v) == 8 and len(f) == 12
    assert cube.is_volume and abs(cube.volume - 1.0) < 1e-9
    np.testing.assert_allclose(np.sort(np.abs(v).ravel()), 0.5)
    assert polyhedron_of_planes(_CUBE_PLANES[[0, 1, 2, 4, 5]], np.zeros(3), merge=0.01) is None  # open at the bottom
    assert polyhedron_of_planes(_CUBE_PLANES, np.array([0.6, 0.0, 0.0]), merge=0.01) is None  # not inside


def _pyramid_planes(apex_jitter: float) -> np.ndarray:
    """The toy pyramid (base y = −0.4, side 0.8, apex (0, 0.4, 0)); one side plane pushed out by apex_jitter."""
    planes = [[0.0, -1.0, 0.0, 0.4]]
    for sx, sz in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        n = np.array([sx * 0.8, 0.4, sz * 0.8])  # through (±0.4, −0.4, ·) and the apex
        n /= np.linalg.norm(n)
        planes.append([*n, float(n @ [0.0, 0.4, 0.0])])
    planes = np.array(planes)
    planes[1, 3] += apex_jitter
    return planes


def test_polyhedron_merges_corners_where_planes_nearly_meet():
    exact = polyhedron_of_planes(_pyramid_planes(0.0), np.zeros(3), merge=0.02)
    assert len(exact[0]) == 5 and len(exact[1]) == 6
    split = polyhedron_of_planes(_pyramid_planes(0.004), np.zeros(3), merge=1e-6)
    merged = polyhedron_of_planes(_pyramid_planes(0.004), np.zeros(3), merge=0.02)
    assert len(split[0]) > 5  # four side planes that miss one point make a tiny ridge at the apex
    assert len(merged[0]) == 5 and len(merged[1]) == 6
    assert abs(trimesh.Trimesh(*merged).volume - 0.8**2 * 0.8 / 3) < 0.005


def test_clean_mesh_closes_a_bumpy_cube_into_twelve_triangles():
    m = _bumpy(_cube(), 0.01)
    m.visual.vertex_colors = np.tile([200, 30, 30, 255], (len(m.vertices), 1)).astype(np.uint8)
    closed = clean_mesh(m, max_error=0.005, planar=PlanarSettings())
    assert closed.report["polyhedron"]["accepted"] and closed.report["polyhedron"]["planes"] == 6
    assert len(closed.mesh.faces) == 12 and closed.mesh.is_watertight and closed.mesh.is_winding_consistent
    assert _distance_to_cube_sides(np.asarray(closed.mesh.vertices)).max() < 0.01
    assert closed.report["polyhedron"]["mean_distance_relative"] < 0.005
    np.testing.assert_array_equal(np.asarray(closed.mesh.visual.vertex_colors)[:, :3], np.tile([200, 30, 30], (8, 1)))
    assert closed.report["hausdorff_vs_cleaned_relative"] == closed.report["polyhedron"]["hausdorff_relative"]
    budget = clean_mesh(m, max_error=0.005, max_faces=10, planar=PlanarSettings())  # 12 faces are over the budget
    assert not budget.report["polyhedron"]["accepted"] and len(budget.mesh.faces) <= 10


def test_clean_mesh_keeps_a_concave_block_whose_planes_close_too_far_from_it():
    """An L-shaped block has eight flat sides; the convex polyhedron of all their half-spaces is the
    small box where both arms overlap, far from the block, so flattening gives the result."""
    import manifold3d

    block = manifold3d.Manifold.cube([1.0, 0.4, 0.4]) + manifold3d.Manifold.cube([0.4, 1.0, 0.4])
    mesh = block.to_mesh()
    m = trimesh.Trimesh(np.asarray(mesh.vert_properties)[:, :3] - 0.5, np.asarray(mesh.tri_verts), process=False)
    m = trimesh.Trimesh(*trimesh.remesh.subdivide_to_size(m.vertices, m.faces, 0.03), process=False)
    m = _bumpy(m, 0.003)
    result = clean_mesh(m, max_error=0.005, planar=PlanarSettings())
    assert result.report["planar"]["regions"] >= 6
    assert not result.report["polyhedron"]["accepted"]
    assert len(result.mesh.faces) > 12 and abs(result.mesh.volume - m.volume) < 0.02 * m.volume


def test_plane_of_the_uncovered_surface_of_a_box_and_of_none_for_a_band():
    cube = _cube(2)
    v, f = np.asarray(cube.vertices, dtype=np.float64), np.asarray(cube.faces, dtype=np.int64)
    bottom = cube.face_normals[:, 1] < -0.9
    plane = plane_of_uncovered_surface(v, f, np.where(bottom, -1, 0))
    np.testing.assert_allclose(plane, [0.0, -1.0, 0.0, 0.5], atol=1e-9)
    band = np.abs(cube.face_normals[:, 1]) < 0.1  # the four sides: their normals cancel
    assert plane_of_uncovered_surface(v, f, np.where(band, -1, 0)) is None
    assert plane_of_uncovered_surface(v, f, np.zeros(len(f), dtype=np.int64)) is None


def test_clean_mesh_closes_a_cube_with_a_rounded_bottom():
    """A box whose bottom bulges 0.1 down (not flat enough to be a flat side, even by the
    polyhedron's looser bound): five sides are found, the bulge gives the sixth plane, and the box
    still ends with 12 triangles."""
    m = _cube()
    v = np.asarray(m.vertices, dtype=np.float64).copy()
    low = v[:, 1] < -0.499
    v[low, 1] -= 0.1 * (1 - 4 * np.maximum(v[low, 0] ** 2, v[low, 2] ** 2))
    m = _bumpy(trimesh.Trimesh(v, m.faces, process=False), 0.005)
    closed = clean_mesh(m, max_error=0.01, planar=PlanarSettings())
    assert closed.report["planar"]["regions"] == 5
    assert closed.report["polyhedron"]["accepted"] and closed.report["polyhedron"]["added_planes"] == 1
    assert len(closed.mesh.faces) == 12 and closed.mesh.is_watertight
    bottom = float(np.asarray(closed.mesh.vertices)[:, 1].min())
    assert -0.6 < bottom < -0.5  # between the bulge's rim and its lowest point


def test_planes_opposite_a_box_s_unpaired_sides():
    """A cube with its bottom and its front uncovered: one plane through all the uncovered faces
    tilts between them; the planes opposite the top and the back are the missing sides. The
    sides that have their opposite (left, right) give none, and neither does a too small patch."""
    cube = _cube(2)
    v, f, n = np.asarray(cube.vertices, dtype=np.float64), np.asarray(cube.faces, dtype=np.int64), cube.face_normals
    axis = np.argmax(np.abs(n), axis=1) * 2 + (n[np.arange(len(n)), np.argmax(np.abs(n), axis=1)] < 0)  # 0 +x, 1 -x, 2 +y ...
    found = np.array([[1, 0, 0, 0.5], [-1, 0, 0, 0.5], [0, 1, 0, 0.5], [0, 0, -1, 0.5]], dtype=float)
    region = np.select([axis == 0, axis == 1, axis == 2, axis == 5], [0, 1, 2, 3], -1)
    tilted = plane_of_uncovered_surface(v, f, region)
    np.testing.assert_allclose(tilted[:3], [0.0, -np.sqrt(0.5), np.sqrt(0.5)], atol=1e-9)
    planes = planes_opposite_unpaired_sides(v, f, region, found)
    np.testing.assert_allclose(planes, [[0, -1, 0, 0.5], [0, 0, 1, 0.5]], atol=1e-9)
    only_a_corner = np.where((region < 0) & (v[f].mean(axis=1)[:, 0] > 0.3), -1, np.maximum(region, 0))
    assert planes_opposite_unpaired_sides(v, f, only_a_corner, found).shape == (0, 4)


def test_clean_mesh_closes_a_cube_rounded_at_the_bottom_and_the_front():
    """Two sides bulge out 0.1 (SDS rounds a marked cube's bottom and the front under its mark):
    four flat sides are found, and the planes opposite two of them close the box in 12 triangles."""
    m = _cube()
    v = np.asarray(m.vertices, dtype=np.float64).copy()
    for axis, sign in ((1, -1), (2, 1)):
        side = sign * v[:, axis] > 0.499
        others = [a for a in range(3) if a != axis]
        v[side, axis] += sign * 0.1 * (1 - 4 * np.maximum(v[side, others[0]] ** 2, v[side, others[1]] ** 2))
    m = _bumpy(trimesh.Trimesh(v, m.faces, process=False), 0.005)
    closed = clean_mesh(m, max_error=0.01, planar=PlanarSettings())
    assert closed.report["polyhedron"]["planes"] == 4
    assert closed.report["polyhedron"]["accepted"] and closed.report["polyhedron"]["added_planes"] == 2
    assert len(closed.mesh.faces) == 12 and closed.mesh.is_watertight
    lo, hi = np.asarray(closed.mesh.vertices).min(axis=0), np.asarray(closed.mesh.vertices).max(axis=0)
    assert -0.6 < lo[1] < -0.5 and 0.5 < hi[2] < 0.6  # between each bulge's rim and its farthest point


def test_clean_mesh_closes_a_pyramid_whose_sides_bow_out_with_the_looser_bound():
    """The toy pyramid with its four sides bowed up to 0.025 outward (1.8% of its diagonal, as SDS
    leaves them): too curved for flattening's bound (1.2%), inside the polyhedron's (3%); it
    ends as the 6-triangle pyramid."""
    apex, base = np.array([0.0, 0.4, 0.0]), [(-0.4, -0.4), (0.4, -0.4), (0.4, 0.4), (-0.4, 0.4)]
    corners = np.array([[x, -0.4, z] for x, z in base] + [apex])
    pyramid = trimesh.convex.convex_hull(corners)
    v, f = trimesh.remesh.subdivide_to_size(pyramid.vertices, pyramid.faces, 0.04)
    m = trimesh.Trimesh(v, f, process=True)
    v = np.asarray(m.vertices, dtype=np.float64).copy()
    side = v[:, 1] > -0.399
    for sx, sz in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        n = np.array([sx * 0.8, 0.4, sz * 0.8]) / np.linalg.norm([sx * 0.8, 0.4, sz * 0.8])
        on = side & (np.abs(v @ n - n @ apex) < 1e-6)
        # a bump that is 0 on the side's edges: the product of the distances to its three edges
        u = v[on] @ np.array([sz, 0.0, -sx]) if sx else v[on] @ np.array([1.0, 0.0, 0.0])
        h = (v[on, 1] + 0.4) / 0.8  # 0 at the base, 1 at the apex
        half = 0.4 * (1 - h)
        bump = np.clip((half - np.abs(u)) / 0.4, 0, None) * h * (1 - h) * 4
        v[on] += 0.05 * bump[:, None] * n
    m = trimesh.Trimesh(v, m.faces, process=False)
    strict = clean_mesh(m, max_error=0.01, planar=PlanarSettings(polyhedron_max_deviation=0.012))
    loose = clean_mesh(m, max_error=0.01, planar=PlanarSettings())
    assert strict.report["planar"]["regions"] < 5 and not strict.report["polyhedron"]["accepted"]
    assert loose.report["polyhedron"]["accepted"] and loose.report["polyhedron"]["planes"] == 5
    assert len(loose.mesh.faces) == 6 and loose.mesh.is_watertight
    assert np.linalg.norm(np.asarray(loose.mesh.vertices) - apex, axis=1).min() < 0.03


def _flat_sides_of(mesh: trimesh.Trimesh, planes: np.ndarray, least_squares_planes: np.ndarray | None = None):
    """A CleanResult of `mesh` (its own cleaned mesh) and FlatSides with the given planes: a face
    belongs to the plane whose normal it shares, to none (-1) where no plane has its normal."""
    from meshfusion.mesh.pipeline import CleanResult, FlatSides

    v, f = np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)
    agree = mesh.face_normals @ planes[:, :3].T  # [F, R]
    region = np.where(agree.max(axis=1) > 0.999, agree.argmax(axis=1), -1)
    sides = FlatSides(v, f, float(np.linalg.norm(mesh.extents)), region, planes, {}, least_squares_planes)
    return CleanResult(mesh=mesh, cleaned=mesh), sides


def _cube_flat_sides(planes: np.ndarray, least_squares_planes: np.ndarray | None = None):
    """The unit cube's CleanResult and FlatSides with the given planes (see _flat_sides_of)."""
    return _flat_sides_of(_cube(2), planes, least_squares_planes)


def test_polyhedron_falls_back_to_least_squares_planes_where_the_settled_bottom_cuts_the_box():
    """A rounded cube bottom can count as soft-rimmed, and its plane settles inward: here 0.15 into
    the box, whose polyhedron is then too far from the mesh. The least-squares planes close the box."""
    from meshfusion.mesh.pipeline import polyhedron_of_flat_sides

    settled = _CUBE_PLANES.copy()
    settled[3, 3] = 0.35  # the bottom (-y) moved up by 0.15
    first, sides = _cube_flat_sides(settled, least_squares_planes=_CUBE_PLANES)
    poly, report = polyhedron_of_flat_sides(first, sides, max_error=0.01, max_distance=0.1, max_faces=None)
    assert report["accepted"] and report["soft_rims_settled"] is False
    assert len(poly.faces) == 12 and _distance_to_cube_sides(np.asarray(poly.vertices)).max() < 1e-9
    first, sides = _cube_flat_sides(settled)  # without the least-squares planes: refused
    poly, report = polyhedron_of_flat_sides(first, sides, max_error=0.01, max_distance=0.1, max_faces=None)
    assert poly is None and report["reason"] == "too far from the mesh" and "soft_rims_settled" not in report
    right = _CUBE_PLANES.copy()
    first, sides = _cube_flat_sides(right, least_squares_planes=_CUBE_PLANES + [0, 0, 0, 0.001])
    _, report = polyhedron_of_flat_sides(first, sides, max_error=0.01, max_distance=0.1, max_faces=None)
    assert report["accepted"] and report["soft_rims_settled"] is True  # settled planes first


def test_polyhedron_without_a_wrong_side_where_that_side_keeps_it_off_the_mesh():
    """Five sides of the cube and, instead of the bottom, a bevel along its bottom edge (a region
    grown along SDS's rounded edge): it slopes the bottom up by 0.27 at x = -0.5, too far from the
    mesh. Without the bevel, the plane through the uncovered bottom closes the box."""
    from meshfusion.mesh.pipeline import polyhedron_of_flat_sides

    n = np.array([-0.264, -0.964, 0.0]) / np.linalg.norm([-0.264, -0.964, 0.0])
    bevel = np.append(n, n @ [0.5, -0.5, 0.0])  # through the bottom's +x edge
    planes = np.vstack([_CUBE_PLANES[[0, 1, 2, 4, 5]], bevel])
    first, sides = _cube_flat_sides(planes)
    assert (sides.face_region == -1).sum() == len(sides.faces) // 6  # the bottom: no plane has its normal
    poly, report = polyhedron_of_flat_sides(first, sides, max_error=0.01, max_distance=0.1, max_faces=None)
    assert report["accepted"] and report["dropped_plane"] == 5 and report["added_planes"] == 1
    assert len(poly.faces) == 12 and _distance_to_cube_sides(np.asarray(poly.vertices)).max() < 1e-6
    first, sides = _cube_flat_sides(planes[:5])  # the five right sides alone close the same box
    _, report = polyhedron_of_flat_sides(first, sides, max_error=0.01, max_distance=0.1, max_faces=None)
    assert report["accepted"] and "dropped_plane" not in report


def test_a_tight_bound_still_closes_a_bumpy_cube_within_one_percent():
    """The polyhedron's mean-distance bound is never under 1% of the diagonal: at a simplification
    bound of 0.1% (tighter than the bumps' mean distance from the box) the box still closes."""
    m = _bumpy(_cube(), 0.01)
    closed = clean_mesh(m, max_error=0.001, planar=PlanarSettings())
    assert closed.report["polyhedron"]["accepted"] and len(closed.mesh.faces) == 12
    assert 0.001 < closed.report["polyhedron"]["mean_distance_relative"] <= 0.01


def _pyramid_flat_sides(planes: np.ndarray):
    """The polyhedron of `planes` (its corners kept apart), subdivided, as a CleanResult, and FlatSides
    with those planes (see _flat_sides_of)."""
    v, f = polyhedron_of_planes(planes, np.zeros(3), merge=1e-9)
    return _flat_sides_of(trimesh.Trimesh(*trimesh.remesh.subdivide_to_size(v, f, 0.05), process=True), planes)


def test_polyhedron_merges_a_short_ridge_at_the_apex_where_that_stays_near_the_mesh():
    """Four side planes that miss one apex by a ridge of 0.017 (1.2% of the diagonal, as the
    thirty-fifth session's yellow pyramid had): over the 1% merge of max_error, so the corner merge
    (3%) closes it into the 6-triangle pyramid, which is within the bounds. Where the bounds are too
    tight for the merged apex, the ridge stays."""
    from meshfusion.mesh.pipeline import polyhedron_of_flat_sides

    planes = _pyramid_planes(0.015)
    ridge = polyhedron_of_planes(planes, np.zeros(3), merge=0.01 * 1.386)
    assert len(ridge[0]) == 6  # the merge of max_error keeps the ridge's two ends
    first, sides = _pyramid_flat_sides(planes)
    poly, report = polyhedron_of_flat_sides(first, sides, max_error=0.01, max_distance=0.1, max_faces=None)
    assert report["accepted"] and len(poly.vertices) == 5 and len(poly.faces) == 6
    apex = np.asarray(poly.vertices)[np.asarray(poly.vertices)[:, 1].argmax()]
    np.testing.assert_allclose(apex, [0.0084, 0.4084, 0.0], atol=2e-4)  # nearest to the four side planes
    assert apex[1] > ridge[0][:, 1].max()  # above the ridge, where the mean of its two ends would be
    poly, report = polyhedron_of_flat_sides(first, sides, max_error=0.01, max_distance=0.004, max_faces=None)
    assert report["accepted"] and len(poly.vertices) == 6  # the merged apex is 0.008 of the diagonal off
