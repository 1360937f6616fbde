"""Refitting a simplified mesh's vertices to the dense surface (meshfusion.mesh.refit), on hand-made
cases with known answers: an inscribed polyhedron of a sphere, a cylinder whose caps must stay flat,
a cube's corner and edge vertices, and clean_mesh with and without it."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import trimesh

from meshfusion.mesh.distance import chamfer_l1, hausdorff
from meshfusion.mesh.pipeline import clean_mesh, is_closed_oriented_manifold, planar_settings
from meshfusion.mesh.refit import _vertex_bases, mean_distance, refit_to_surface

sys.path.insert(0, str(Path(__file__).parent))
from mesh_corpus import marching_cubes_mesh  # noqa: E402


def _sphere_distance(mesh: trimesh.Trimesh, n: int = 20000) -> float:
    """Mean distance of surface samples to the unit sphere (exact: | |p| - 1 |)."""
    pts, _ = trimesh.sample.sample_surface(mesh, n, seed=0)
    return float(np.abs(np.linalg.norm(pts, axis=1) - 1.0).mean())


def test_an_inscribed_polyhedron_is_moved_out_onto_the_sphere():
    dense = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    coarse = trimesh.creation.icosphere(subdivisions=1, radius=1.0)  # 80 faces, its vertices on the sphere
    fit = refit_to_surface(coarse.vertices, coarse.faces, dense.vertices, dense.faces)
    radii = np.linalg.norm(fit.vertices, axis=1)
    # the faces were chords, wholly inside: the best fit straddles the sphere, so every vertex goes out
    assert (radii > 1.0).all()
    assert fit.mean_distance_after < 0.6 * fit.mean_distance_before
    refitted = trimesh.Trimesh(fit.vertices, coarse.faces, process=False)
    assert _sphere_distance(refitted) < 0.6 * _sphere_distance(coarse)
    assert np.isclose(fit.mean_distance_after, mean_distance(fit.vertices, coarse.faces, dense.vertices, dense.faces))


def test_vertices_not_movable_stay_and_the_others_move():
    dense = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    coarse = trimesh.creation.icosphere(subdivisions=1, radius=1.0)
    movable = np.ones(len(coarse.vertices), dtype=bool)
    movable[:12] = False  # the icosahedron's own corners
    fit = refit_to_surface(coarse.vertices, coarse.faces, dense.vertices, dense.faces, movable=movable)
    assert np.array_equal(fit.vertices[:12], coarse.vertices[:12])
    assert (np.linalg.norm(fit.vertices[12:] - coarse.vertices[12:], axis=1) > 1e-4).all()


def test_a_cylinder_s_cap_vertices_stay_on_their_planes():
    dense = trimesh.creation.cylinder(radius=1.0, height=1.0, sections=96)
    coarse = trimesh.creation.cylinder(radius=1.0, height=1.0, sections=8)  # its sides inside the dense ones
    planes = np.array([[0, 0, 1, 0.5], [0, 0, -1, 0.5]], dtype=np.float64)
    fit = refit_to_surface(coarse.vertices, coarse.faces, dense.vertices, dense.faces, planes=planes)
    z0, z1 = coarse.vertices[:, 2], fit.vertices[:, 2]
    on_cap = np.isclose(np.abs(z0), 0.5)
    assert on_cap.sum() >= 16
    assert np.allclose(z1[on_cap], z0[on_cap], atol=1e-9)  # moved within the caps only
    rim = on_cap & (np.hypot(coarse.vertices[:, 0], coarse.vertices[:, 1]) > 0.5)
    assert (np.hypot(fit.vertices[rim, 0], fit.vertices[rim, 1]) > 1.0).all()  # and outwards, onto the side
    assert fit.mean_distance_after < fit.mean_distance_before


def test_directions_a_vertex_may_move_in_on_none_one_two_and_three_planes():
    planes = np.array([[1, 0, 0, 1], [0, 1, 0, 1], [0, 0, 1, 1]], dtype=np.float64)  # x = 1, y = 1, z = 1
    v = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 1.0], [1.0, 1.0, 1.0]])
    bases = _vertex_bases(v, planes, np.ones(4, dtype=bool), tol=1e-9)
    assert [b.shape[1] for b in bases] == [3, 2, 1, 0]
    assert np.allclose(np.abs(bases[2][:, 0]), [1, 0, 0])  # on y = 1 and z = 1: along x only
    assert np.allclose(bases[1][2], 0)  # on z = 1: no z component
    assert _vertex_bases(v, planes, np.zeros(4, dtype=bool), tol=1e-9)[0].shape == (3, 0)


def test_clean_mesh_refit_brings_a_simplified_sphere_nearer_the_truth():
    dense = trimesh.creation.icosphere(subdivisions=5, radius=1.0)  # 20k faces
    plain = clean_mesh(dense, max_error=0.01, planar=planar_settings(True, 20.0, 0.05, True))
    refit = clean_mesh(dense, max_error=0.01, planar=planar_settings(True, 20.0, 0.05, True), refit=True)
    assert "refit" not in plain.report
    assert refit.report["refit"]["accepted"], refit.report["refit"]
    assert len(refit.mesh.faces) == len(plain.mesh.faces)
    assert np.array_equal(refit.mesh.faces, plain.mesh.faces)
    assert is_closed_oriented_manifold(np.asarray(refit.mesh.vertices), np.asarray(refit.mesh.faces))
    # half the move here: the whole one would take a vertex beyond the search's aim (85% of the bound)
    assert refit.report["refit"]["share"] == 0.5
    assert _sphere_distance(refit.mesh) < 0.8 * _sphere_distance(plain.mesh)
    diag = refit.report["bbox_diagonal"]
    assert hausdorff(refit.mesh, dense, n=100000) <= 0.01 * diag  # measured apart from the refit's own probe
    moved = np.linalg.norm(np.asarray(refit.mesh.vertices) - np.asarray(plain.mesh.vertices), axis=1).max()
    assert np.isclose(refit.report["refit"]["max_move"], moved)


def _cylinder_sdf(p: np.ndarray) -> np.ndarray:
    """p [..., 3] -> signed distance [...] to a cylinder of radius 0.5 and height 0.9 along z."""
    q, h = np.hypot(p[..., 0], p[..., 1]) - 0.5, np.abs(p[..., 2]) - 0.45
    return np.minimum(np.maximum(q, h), 0) + np.hypot(np.maximum(q, 0), np.maximum(h, 0))


def test_clean_mesh_refit_keeps_a_flattened_cylinder_s_caps_flat():
    dense = marching_cubes_mesh(_cylinder_sdf, 64)  # rounded rims, as SDS gives them
    settings = planar_settings(True, 20.0, 0.05, False)  # no polyhedron: the flattened path
    plain = clean_mesh(dense, max_error=0.005, planar=settings)
    refit = clean_mesh(dense, max_error=0.005, planar=settings, refit=True)
    assert plain.report["planar"]["regions"] == 2 and refit.report["refit"]["accepted"], refit.report["refit"]
    assert np.array_equal(refit.mesh.faces, plain.mesh.faces)
    z0, z1 = np.asarray(plain.mesh.vertices)[:, 2], np.asarray(refit.mesh.vertices)[:, 2]
    top, bottom = np.median(z0[z0 > 0.4]), np.median(z0[z0 < -0.4])  # the flattened (and levelled) caps
    on_cap = np.isclose(z0, top, atol=2e-4) | np.isclose(z0, bottom, atol=2e-4)  # within PLANE_TOLERANCE of the diagonal
    assert on_cap.sum() >= 8
    assert np.allclose(z1[on_cap], z0[on_cap], atol=1e-9)
    assert chamfer_l1(refit.mesh, dense) < chamfer_l1(plain.mesh, dense)


def test_clean_mesh_leaves_a_box_s_polyhedron_as_it_is():
    dense = trimesh.creation.box(extents=(1, 1, 1)).subdivide().subdivide().subdivide()
    out = clean_mesh(dense, max_error=0.01, planar=planar_settings(True, 20.0, 0.05, True), refit=True)
    assert out.report["polyhedron"]["accepted"]
    assert "refit" not in out.report
    assert len(out.mesh.faces) == 12


def _cylinder_with_a_sagging_base_sdf(p: np.ndarray) -> np.ndarray:
    """As _cylinder_sdf, with the base sagging 0.012 below z = −0.45 at the axis (a shallow dome, as
    stage 2 leaves a cone's or a cylinder's base), which flattening puts onto one plane."""
    r2 = p[..., 0] ** 2 + p[..., 1] ** 2
    sag = 0.012 * np.clip(1 - r2 / 0.25, 0, 1)
    q, top, bottom = np.sqrt(r2) - 0.5, p[..., 2] - 0.45, -p[..., 2] - 0.45 - sag
    return np.maximum(q, np.maximum(top, bottom))


def test_clean_mesh_reports_the_flattened_mesh_s_own_distance_to_the_cleaned_one():
    """The flattened path used to report the first simplification's Hausdorff distance, which
    flattening no longer keeps: here flattening moves the base by more than the 0.2% bound
    (0.0034), and the report must say so, as a measurement made apart from it does."""
    dense = marching_cubes_mesh(_cylinder_with_a_sagging_base_sdf, 64)
    for refit in (False, True):
        out = clean_mesh(dense, max_error=0.002, planar=planar_settings(True, 20.0, 0.05, False), refit=refit)
        assert out.report["planar"]["regions"] == 2
        diag, reported = out.report["bbox_diagonal"], out.report["hausdorff_vs_cleaned"]
        measured = hausdorff(out.mesh, out.cleaned, n=100000)
        assert reported > 0.002 * diag
        assert abs(reported - measured) <= 0.1 * measured, (reported, measured)
        assert np.isclose(out.report["hausdorff_vs_cleaned_relative"], reported / diag)
