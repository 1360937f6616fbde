"""Tiny hand-made mesh cases with known answers: distances, hole filling, non-manifold
splitting, winding, self-intersections, quality metrics, colours, the face cap."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from meshfusion.mesh import repair
from meshfusion.mesh.distance import SurfaceQuery, _bisect_long_triangles, chamfer_l1, closest_point_on_triangles, face_areas, hausdorff
from meshfusion.mesh.intersect import self_intersecting_pairs
from meshfusion.mesh.io import MeshInputError
from meshfusion.mesh.pipeline import clean_mesh, is_closed_oriented_manifold
from meshfusion.mesh.quality import aspect_ratios, quality_report

TRI = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])


@pytest.mark.parametrize(
    "p,q",
    [
        ((0.2, 0.2, 1.0), (0.2, 0.2, 0)),  # above the interior
        ((-1.0, -1.0, 0.5), (0, 0, 0)),  # beyond vertex a
        ((2.0, -0.5, 0.0), (1, 0, 0)),  # beyond vertex b
        ((0.5, -1.0, 0.0), (0.5, 0, 0)),  # beyond edge ab
        ((1.0, 1.0, 0.0), (0.5, 0.5, 0)),  # beyond edge bc
        ((-2.0, 0.3, 0.0), (0, 0.3, 0)),  # beyond edge ca
    ],
)
def test_closest_point_on_triangle_regions(p, q):
    p = np.asarray([p])
    c, bary = closest_point_on_triangles(p, TRI[None, 0], TRI[None, 1], TRI[None, 2])
    assert np.allclose(c[0], q)
    assert np.allclose(bary.sum(), 1) and (bary >= -1e-12).all()


def test_surface_query_matches_brute_force_on_mixed_triangle_sizes():
    # a coarse cube whose faces are split unevenly: big and tiny triangles side by side
    m = trimesh.creation.box(extents=(1, 1, 1))
    m = trimesh.Trimesh(*trimesh.remesh.subdivide(m.vertices, m.faces, face_index=np.arange(4)))
    m = trimesh.Trimesh(*trimesh.remesh.subdivide(m.vertices, m.faces, face_index=np.arange(8)))
    m = trimesh.Trimesh(*trimesh.remesh.subdivide(m.vertices, m.faces, face_index=np.arange(16)))
    assert len(m.faces) > 64  # past the brute-force size, so the k-d tree path runs
    pts = np.random.default_rng(0).normal(size=(3000, 3)) * 0.7
    q = SurfaceQuery(m.vertices, m.faces)
    _, ref_d, _ = trimesh.proximity.closest_point(m, pts)
    d, fid, bary = q.closest(pts)
    assert np.allclose(d, ref_d, atol=1e-6)
    assert np.isclose(q.max_distance(pts), ref_d.max(), atol=1e-6)


def test_surface_query_of_long_slivers_is_exact():
    # A cylinder of 72 sections (radius 0.4, height 0.9): its sides are 144 slivers of length 0.9
    # and width 0.035. Points near a rim have the cap's centroids as their nearest; before the
    # slivers were split by the diagonal, the mesh was 0.008 from itself in Chamfer-L1.
    m = trimesh.creation.cylinder(radius=0.4, height=0.9, sections=72)
    assert chamfer_l1(m, m.copy(), n=20000) < 1e-4
    pts = np.random.default_rng(1).uniform(-0.6, 0.6, size=(4000, 3))
    _, ref_d, _ = trimesh.proximity.closest_point(m, pts)
    d = SurfaceQuery(m.vertices, m.faces).distances(pts)
    assert (d >= ref_d - 1e-6).all()  # an upper bound
    assert (d - ref_d).mean() < 1e-5 and (d - ref_d).max() < 0.01


def test_bisecting_long_triangles_keeps_the_surface():
    tri = np.array([[[0.0, 0, 0], [1, 0, 0], [0, 0.05, 0]], [[0, 0, 0], [0, 0, 0.1], [0.1, 0, 0]]], dtype=np.float32)
    sub, parent = _bisect_long_triangles(tri, np.arange(2), 0.2)
    edges = np.linalg.norm(sub - np.roll(sub, 1, axis=1), axis=2)  # [F', 3]
    assert edges.max() <= 0.2 + 1e-6
    assert parent[-1] == 0 and np.array_equal(sub[parent == 1], tri[1:])  # the small one is left as it is
    flat = sub.reshape(-1, 3)
    faces = np.arange(len(flat)).reshape(-1, 3)
    assert np.isclose(face_areas(flat, faces)[parent == 0].sum(), 0.025)  # half of 1 × 0.05
    normals = np.cross(sub[:, 1] - sub[:, 0], sub[:, 2] - sub[:, 0])
    assert (normals[parent == 0, 2] > 0).all()  # wound as the parent (+z)
    assert len(_bisect_long_triangles(tri[:1], np.arange(1), 1e-6, max_passes=3)[0]) == 8  # at most 2^passes pieces


def test_hausdorff_and_chamfer_of_concentric_spheres():
    a = trimesh.creation.icosphere(subdivisions=4, radius=0.5)
    b = trimesh.creation.icosphere(subdivisions=4, radius=0.6)
    assert hausdorff(a, a, n=2000) < 1e-6  # float32 distance kernel
    assert abs(hausdorff(a, b, n=5000) - 0.1) < 2e-3
    assert abs(chamfer_l1(a, b, n=5000) - 0.1) < 2e-3


def test_fill_square_hole_of_a_cube():
    m = trimesh.creation.box(extents=(1, 1, 1))
    v, f, c, n_holes, n_patch = repair.fill_holes(np.asarray(m.vertices), np.asarray(m.faces)[2:], None)
    assert (n_holes, n_patch, len(v)) == (1, 2, 8)
    assert is_closed_oriented_manifold(v, f)
    assert np.isclose(trimesh.Trimesh(v, f).volume, 1.0)


def test_fill_big_hole_in_a_sphere_is_smooth_and_closed():
    s = trimesh.creation.icosphere(subdivisions=3, radius=1.0)  # 1280 faces
    keep = s.triangles_center[:, 2] < 0.8  # a polar cap hole
    v, f, _ = repair.compact(np.asarray(s.vertices), np.asarray(s.faces)[keep], None)
    assert len(repair.boundary_loops(f, len(v))) == 1
    v2, f2, _, n_holes, n_patch = repair.fill_holes(v, f, None)
    assert n_holes == 1 and n_patch > 10
    assert is_closed_oriented_manifold(v2, f2)
    r = np.linalg.norm(v2[len(v):], axis=1)  # new vertices: near the unit sphere, not flat
    assert r.min() > 0.97 and r.max() < 1.02


def test_split_nonmanifold_vertex_of_two_tetrahedra():
    t = trimesh.creation.box(extents=(1, 1, 1))
    a = np.asarray(t.vertices)
    b = a + 1.0  # corner (0.5,0.5,0.5) of a touches corner of b
    v = np.concatenate([a, b])
    f = np.concatenate([t.faces, t.faces + 8])
    v, f, _ = repair.merge_vertices(v, f, None, tol=1e-9)
    assert len(v) == 15
    v2, f2, _, n_edges, n_new, pairs, same = repair.split_nonmanifold(v, f, None)
    assert (n_edges, n_new, len(v2)) == (0, 1, 16)
    assert is_closed_oriented_manifold(v2, f2)


def test_split_nonmanifold_edge_keeps_each_box_closed():
    t = trimesh.creation.box(extents=(1, 1, 1))
    a = np.asarray(t.vertices)
    b = a + [1.0, 1.0, 0.0]  # shares the vertical edge x = y = 0.5
    v, f, _ = repair.merge_vertices(np.concatenate([a, b]), np.concatenate([t.faces, t.faces + 8]), None, tol=1e-9)
    assert len(v) == 14
    e = repair.group_edges(f, len(v))
    assert (e.count == 4).sum() == 1
    v2, f2, _, n_edges, n_new, pairs, same = repair.split_nonmanifold(v, f, None)
    assert (n_edges, n_new) == (1, 2)
    n_comp, _ = repair.face_components(len(f2), pairs)
    assert n_comp == 2  # the wedge pairing kept the boxes apart
    assert is_closed_oriented_manifold(v2, f2)


def test_fix_winding_of_a_flipped_face():
    t = trimesh.creation.box(extents=(1, 1, 1))
    f = np.asarray(t.faces).copy()
    f[3] = f[3, ::-1]
    _, f, _, _, _, pairs, same = repair.split_nonmanifold(np.asarray(t.vertices), f, None)
    f2, n = repair.fix_winding(f, pairs, same)
    assert n in (1, 11)  # the one face, or the other eleven (orientation fixed outward later)
    assert is_closed_oriented_manifold(np.asarray(t.vertices), f2)


def test_self_intersections_known_answers():
    crossing = np.array([[0, 0, -1], [1, 0, 1], [0, 1, 1], [-1, -1, 0], [2, -1, 0], [-1, 2, 0]], float)
    assert len(self_intersecting_pairs(crossing, np.array([[0, 1, 2], [3, 4, 5]]))) == 1
    touching = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 0.0], [1, 0, 0], [0, 0, 1]], float)  # share an edge in space
    assert len(self_intersecting_pairs(touching, np.array([[0, 1, 2], [3, 4, 5]]))) == 0
    s = trimesh.creation.icosphere(subdivisions=3)
    assert len(self_intersecting_pairs(s.vertices, s.faces)) == 0
    s2 = s.copy()
    s2.apply_translation((0.8, 0, 0))
    both = trimesh.util.concatenate([s, s2])
    assert len(self_intersecting_pairs(both.vertices, both.faces)) > 10


def test_quality_report_of_a_unit_cube():
    q = quality_report(trimesh.creation.box(extents=(1, 1, 1)))
    assert (q["faces"], q["vertices"], q["euler"], q["genus"], q["components"]) == (12, 8, 2, 0, 1)
    assert q["watertight"] and q["winding_consistent"] and q["manifold3d"] == "NoError"
    assert q["self_intersections"] == 0
    assert np.isclose(q["min_angle_deg"], 45.0)
    assert np.isclose(q["aspect_ratio"]["max"], (np.sqrt(2) / 2) / (2 - np.sqrt(2)))  # right isosceles


def test_quality_report_of_a_torus_and_an_open_mesh():
    q = quality_report(trimesh.creation.torus(0.35, 0.15, major_sections=32, minor_sections=16))
    assert q["genus"] == 1 and q["euler"] == 0
    box = trimesh.creation.box(extents=(1, 1, 1))
    q = quality_report(trimesh.Trimesh(box.vertices, box.faces[1:], process=False))
    assert not q["watertight"] and q["manifold3d"] != "NoError" and q["boundary_edges"] == 3


def test_equilateral_aspect_ratio_is_one():
    v = np.array([[0, 0, 0], [1, 0, 0], [0.5, np.sqrt(3) / 2, 0]])
    assert np.isclose(aspect_ratios(v, np.array([[0, 1, 2]]))[0], 1.0)


def test_vertex_colours_follow_the_surface():
    s = trimesh.creation.icosphere(subdivisions=4, radius=0.5)
    c = np.where(s.vertices[:, :1] > 0, [[230, 20, 20, 255]], [[20, 20, 230, 255]]).astype(np.uint8)
    s.visual.vertex_colors = c
    res = clean_mesh(s, max_error=0.01)
    assert len(res.mesh.faces) < len(s.faces) / 4
    out_c = np.asarray(res.mesh.visual.vertex_colors)
    x = res.mesh.vertices[:, 0]
    assert (out_c[x > 0.1, 0] > 200).all() and (out_c[x < -0.1, 2] > 200).all()


def test_max_faces_caps_and_zero_error_keeps():
    s = trimesh.creation.icosphere(subdivisions=4, radius=0.5)
    res = clean_mesh(s, max_error=0.005, max_faces=200)
    assert len(res.mesh.faces) <= 200
    assert quality_report(res.mesh)["manifold3d"] == "NoError"
    assert len(clean_mesh(s, max_error=0.0).mesh.faces) == len(s.faces)


def test_clean_mesh_rejects_what_cannot_be_a_surface():
    with pytest.raises(MeshInputError):
        clean_mesh(trimesh.Trimesh(np.zeros((3, 3)), [[0, 1, 2]], process=False))
    with pytest.raises(MeshInputError):
        clean_mesh(trimesh.Trimesh(np.eye(3), [[0, 0, 1]], process=False))


def test_duplicate_faces_keep_one_and_back_to_back_pairs_cancel():
    f = np.array([[0, 1, 2], [1, 2, 0], [3, 4, 5], [5, 4, 3], [6, 7, 8], [8, 7, 6], [7, 6, 8], [0, 0, 1]])
    out, n_deg, n_dup = repair.drop_degenerate_and_duplicate_faces(f)
    assert n_deg == 1
    assert out.tolist() == [[0, 1, 2], [8, 7, 6]]  # one of the pair; the 3-4-5 fin cancels
    assert n_dup == 5
