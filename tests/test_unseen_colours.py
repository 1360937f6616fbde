"""Colours of the surface no camera sees, filled from the seen surface around it (hand-made meshes)."""

import numpy as np
import pytest

from meshfusion.cameras import ELEVATION_RANGE_DEG, coverage_cameras
from meshfusion.mesh.planar import vertex_adjacency as edge_adjacency
from meshfusion.mesh.unseen_colours import (
    fill_unseen_colours,
    fill_unseen_mesh_colours,
    seen_vertices,
    without_margin,
    without_small_islands,
)


def test_seen_vertices_in_front_of_a_camera_only():
    v = np.zeros((4, 3))
    n = np.array([[0, 0, 1.0], [0, 0, -1.0], [1.0, 0, 0], [0, 0.6, 0.8]])  # towards, away, grazing, 37° off
    seen = seen_vertices(v, n, np.array([[0, 0, 2.0]]), min_cos=0.3)
    assert seen.tolist() == [True, False, False, True]
    assert seen_vertices(v, n, np.array([[0, 0, 2.0]]), min_cos=0.9).tolist() == [True, False, False, False]


def test_fill_unseen_colours_is_the_harmonic_interpolation_on_a_strip():
    # A strip of 4 triangles: 0-1 seen at 0, 4-5 seen at 1; 2 and 3 each have 4 neighbours, so
    # 4 x2 = 0 + 0 + x3 + 1 and 4 x3 = 0 + x2 + 1 + 1: x2 = 0.4, x3 = 0.6.
    faces = np.array([[0, 1, 2], [1, 3, 2], [2, 3, 4], [3, 5, 4]])
    colours = np.array([[0.0], [0.0], [9.0], [9.0], [1.0], [1.0]])
    seen = np.array([True, True, False, False, True, True])
    out = fill_unseen_colours(edge_adjacency(faces, 6), colours, seen)
    assert out.filled == 2
    np.testing.assert_allclose(out.colours[:, 0], [0.0, 0.0, 0.4, 0.6, 1.0, 1.0], atol=1e-12)


def test_unseen_part_out_of_reach_keeps_its_colours():
    faces = np.array([[0, 1, 2], [3, 4, 5]])  # two separate triangles
    colours = np.arange(18, dtype=float).reshape(6, 3)
    out = fill_unseen_colours(edge_adjacency(faces, 6), colours, np.array([True] * 3 + [False] * 3))
    assert out.filled == 0
    np.testing.assert_array_equal(out.colours, colours)


def test_small_seen_islands_count_as_unseen():
    faces = np.array([[0, 1, 2], [1, 3, 2], [2, 3, 4], [3, 5, 4], [6, 7, 8]])
    adjacency = edge_adjacency(faces, 9)
    seen = np.array([True, True, True, True, True, True, True, False, False])  # an island of 1: vertex 6
    assert without_small_islands(adjacency, seen, 2 / 9).tolist() == [True] * 6 + [False] * 3
    assert without_small_islands(adjacency, seen, 1 / 9).tolist() == seen.tolist()


def test_the_margin_takes_the_seen_rim_around_the_unseen_part():
    faces = np.array([[0, 1, 2], [1, 3, 2], [2, 3, 4], [3, 5, 4]])  # the strip: 0-1, 2-3, 4-5 in rows
    adjacency = edge_adjacency(faces, 6)
    seen = np.array([True, True, True, True, False, False])
    assert without_margin(adjacency, seen, 0).tolist() == seen.tolist()
    assert without_margin(adjacency, seen, 1).tolist() == [True, True, False, False, False, False]  # 2, 3 touch 4
    assert without_margin(adjacency, seen, 2).tolist() == seen.tolist()  # it would take everything


def test_coverage_cameras_span_the_sampled_distribution():
    cams = coverage_cameras()
    assert len(cams) == 24 * 10 * 2
    assert float(cams.elevation_deg.min()) == pytest.approx(ELEVATION_RANGE_DEG[0])
    assert float(cams.elevation_deg.max()) == pytest.approx(ELEVATION_RANGE_DEG[1])


def test_a_cube_s_bottom_takes_its_sides_colour_and_nothing_else_changes():
    import trimesh

    cube = trimesh.creation.box(extents=(0.8, 0.8, 0.8))
    for _ in range(4):
        cube = cube.subdivide()  # 17 × 17 vertices on each side, 0.05 apart
    v = np.asarray(cube.vertices)
    streak = (v[:, 1] < -0.4 + 1e-9) & (np.abs(v[:, 0]) < 0.2) & (np.abs(v[:, 2]) < 0.2)  # the bottom's middle
    assert streak.sum() == 49
    rgba = np.tile([200, 30, 30, 255], (len(v), 1)).astype(np.uint8)
    rgba[streak] = [40, 220, 40, 255]  # what SDS leaves where no camera looks
    cube.visual.vertex_colors = rgba
    filled = fill_unseen_mesh_colours(cube, coverage_cameras().positions().numpy())
    out = np.asarray(cube.visual.vertex_colors)
    changed = (out != rgba).any(axis=1)
    assert filled >= 49 and (v[changed, 1] < -0.4 + 1e-9).all()  # only the bottom changes
    np.testing.assert_array_equal(out[streak], np.tile([200, 30, 30, 255], (49, 1)))
    np.testing.assert_array_equal(out[~streak], rgba[~streak])
