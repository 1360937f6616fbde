"""Bilateral normal filtering: flat faces get flat, creases and radii are kept, nothing folds."""

import numpy as np
import pytest
import trimesh

from meshfusion.mesh.denoise import (bilateral_filtered_normals, denoise_surface, face_normals_areas_centroids, faces_sharing_a_vertex,
                                     fit_vertices_to_normals)
from meshfusion.mesh.intersect import self_intersecting_pairs


def _cube(subdivisions: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """A unit cube centred at the origin, each face split into 2 · 4^subdivisions triangles."""
    m = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    for _ in range(subdivisions):
        m = m.subdivide()
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def _jitter_along_normals(v: np.ndarray, f: np.ndarray, amplitude: float, seed: int) -> np.ndarray:
    normals = trimesh.Trimesh(v, f, process=False).vertex_normals
    return v + normals * np.random.default_rng(seed).uniform(-amplitude, amplitude, (len(v), 1))


def _distance_to_cube_faces(v: np.ndarray) -> np.ndarray:
    """Each vertex's distance to the nearest of the unit cube's six face planes (for points near its surface)."""
    return np.abs(np.abs(v).max(axis=1) - 0.5)


def test_neighbours_of_a_single_quad():
    # two triangles sharing an edge, and a third touching one vertex only
    f = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 2]])
    i, j = faces_sharing_a_vertex(f, 6)
    assert sorted(zip(i.tolist(), j.tolist())) == [(0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1)]


def test_exact_cube_is_left_as_it_is():
    v, f = _cube()
    normals = bilateral_filtered_normals(v, f, iterations=20, sigma_normal=0.2)
    np.testing.assert_allclose(normals, face_normals_areas_centroids(v, f)[0], atol=1e-6)
    result = denoise_surface(v, f)
    assert np.abs(result.vertices - v).max() < 1e-6
    assert (result.reverted_vertices, result.gave_up) == (0, False)


def test_noisy_cube_faces_get_flat_and_its_edges_stay():
    v, f = _cube()
    noisy = _jitter_along_normals(v, f, 0.02, seed=0)
    before = _distance_to_cube_faces(noisy).mean()
    result = denoise_surface(noisy, f, iterations=20, sigma_normal=0.2)
    after = _distance_to_cube_faces(result.vertices).mean()
    assert after < before / 3, (before, after)
    # the creases are kept: the box stays a unit cube, corners included
    extents = result.vertices.max(axis=0) - result.vertices.min(axis=0)
    np.testing.assert_allclose(extents, 1.0, atol=0.02)
    assert len(self_intersecting_pairs(result.vertices, f)) == 0


def test_noisy_sphere_stays_a_sphere_of_the_same_radius():
    m = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    noisy = _jitter_along_normals(v, f, 0.01, seed=1)
    r_before = np.linalg.norm(noisy, axis=1)
    result = denoise_surface(noisy, f, iterations=20, sigma_normal=0.2)
    r_after = np.linalg.norm(result.vertices, axis=1)
    assert r_after.std() < r_before.std() / 2, (r_before.std(), r_after.std())
    assert abs(r_after.mean() - 0.5) < 0.005


def test_zero_iterations_is_the_identity():
    v, f = _cube(1)
    noisy = _jitter_along_normals(v, f, 0.02, seed=2)
    result = denoise_surface(noisy, f, iterations=0)
    np.testing.assert_array_equal(result.vertices, noisy)


@pytest.mark.parametrize("sigma", [0.5, 1.0])
def test_vertices_that_would_fold_the_surface_are_put_back(sigma):
    # a thin noisy slab: the bare vertex update makes its two sides cross (checked below);
    # putting those vertices back keeps the result free of self-intersections
    m = trimesh.creation.box(extents=(1.0, 1.0, 0.04))
    for _ in range(3):
        m = m.subdivide()
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    noisy = _jitter_along_normals(v, f, 0.006, seed=3)
    assert len(self_intersecting_pairs(noisy, f)) == 0
    bare = fit_vertices_to_normals(noisy, f, bilateral_filtered_normals(noisy, f, 20, sigma), 20)
    assert len(self_intersecting_pairs(bare, f)) > 0
    result = denoise_surface(noisy, f, iterations=20, sigma_normal=sigma)
    assert len(self_intersecting_pairs(result.vertices, f)) == 0
    assert result.reverted_vertices > 0 and not result.gave_up
    moved = np.linalg.norm(result.vertices - noisy, axis=1) > 1e-12
    assert moved.sum() >= len(v) - result.reverted_vertices - 10  # the others were smoothed
