"""Vertex colours fitted over a simplified surface, and edge splits along colour boundaries (hand-made meshes)."""

import numpy as np
import pytest

from meshfusion.mesh.colour_fit import _edges_to_split, fit_vertex_colours, refine_colour_boundaries, split_edges

RED, WHITE = np.array([0.8, 0.1, 0.1]), np.array([0.9, 0.9, 0.9])


def _box(h: float = 0.4) -> tuple[np.ndarray, np.ndarray]:
    """The 12-triangle cube [-h, h]^3, wound counter-clockwise from outside."""
    import trimesh

    m = trimesh.creation.box(extents=(2 * h, 2 * h, 2 * h))
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def _red_front(points: np.ndarray) -> np.ndarray:
    """A white cube with a red front: red where z is within 1e-6 of the front side (+z)."""
    return np.where((points[:, 2] > 0.4 - 1e-6)[:, None], RED, WHITE)


def _closed_manifold(f: np.ndarray) -> bool:
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    return bool((counts == 2).all()) and len(np.unique(directed, axis=0)) == len(directed)


def _signed_volume(v: np.ndarray, f: np.ndarray) -> float:
    return float(np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6.0)


def test_a_linear_colour_is_fitted_exactly():
    v, f = _box()
    ramp = lambda p: np.clip(0.5 + p[:, [0, 1, 2]] * np.array([1.0, 0.5, -0.25]), 0, 1)  # linear on every face
    colours, residual, contrast = fit_vertex_colours(v, f, ramp)
    np.testing.assert_allclose(colours, ramp(v), atol=1e-6)
    assert residual.max() < 1e-6
    assert contrast.max() > 0.3  # the ramp spans 0.8 over a side


def test_the_fit_weighs_samples_by_area():
    """Two triangles of areas 1/2 and 1/200 sharing an edge, each with its own constant colour: the
    fit equals a dense least-squares solve whose rows are weighted by each face's area."""
    from meshfusion.mesh.colour_fit import _BARY

    v = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.5, -0.01, 0.0]])
    f = np.array([[0, 1, 2], [0, 3, 1]])
    big = lambda p: np.where((p[:, 1] >= 0)[:, None], np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 0.0, 1.0]]))
    colours, _, _ = fit_vertex_colours(v, f, big)
    rows, rhs = [], []
    for fi, area in ((0, 0.5), (1, 0.005)):
        for b in _BARY:
            row = np.zeros(len(v))
            row[f[fi]] = b
            p = b @ v[f[fi]]
            rows.append(row * np.sqrt(area / len(_BARY)))
            rhs.append(big(p[None])[0] * np.sqrt(area / len(_BARY)))
    expected = np.clip(np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)[0], 0, 1)
    np.testing.assert_allclose(colours, expected, atol=1e-6)
    # by area the big red face wins the shared edge's corners; unweighted they would be half blue
    assert colours[0, 2] < 0.05 and colours[1, 2] < 0.05


def test_split_edges_keeps_the_surface_closed_and_the_winding():
    v, f = _box()
    edge = np.array([[f[0, 0], f[0, 1]]])  # one edge of the first triangle
    v2, f2 = split_edges(v, f, edge)
    assert len(v2) == len(v) + 1 and len(f2) == len(f) + 2
    np.testing.assert_allclose(v2[-1], v[edge[0]].mean(axis=0))
    assert _closed_manifold(f2)
    assert _signed_volume(v2, f2) == pytest.approx(_signed_volume(v, f))  # same surface, same orientation
    with pytest.raises(ValueError):
        split_edges(v, f, np.array([[f[0, 0], f[0, 1]], [f[0, 1], f[0, 2]]]))  # two edges of one face


def test_edges_to_split_never_gives_a_face_two_edges():
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=2)
    v, f = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    residual = np.linspace(0.0, 1.0, len(f))
    edges = _edges_to_split(v, f, np.ones(len(f), dtype=bool), residual, 0.0)
    assert len(edges) > len(f) // 6  # a good share of the faces is split in one round
    v2, f2 = split_edges(v, f, edges)  # raises if some face touches two of the edges
    assert _closed_manifold(f2) and len(f2) == len(f) + 2 * len(edges)


def test_a_red_front_survives_on_the_12_triangle_cube():
    v, f = _box()
    before, _, _ = fit_vertex_colours(v, f, _red_front)
    # every corner also lies on two white sides, so no choice of 8 vertex colours makes the front red
    assert not np.allclose(before[v[:, 2] > 0], RED, atol=0.2)
    fit = refine_colour_boundaries(v, f, _red_front, tol=0.05, min_contrast=0.3, min_edge=0.02)
    assert fit.split_edges > 0 and _closed_manifold(fit.faces)
    assert _signed_volume(fit.vertices, fit.faces) == pytest.approx(_signed_volume(v, f))
    # the front is red except for a band along its rim, much narrower than the side
    front = fit.faces[(fit.vertices[fit.faces][:, :, 2] > 0.4 - 1e-6).all(axis=1)]
    centre = fit.vertices[front].mean(axis=1)  # [n, 3] centroids of the front's faces
    inner = np.abs(centre[:, :2]).max(axis=1) < 0.3
    assert inner.any()
    assert np.abs(fit.colours[front[inner]].mean(axis=1) - RED).max() < 0.15
    # the back stays white
    back = fit.faces[(fit.vertices[fit.faces][:, :, 2] < -0.4 + 1e-6).all(axis=1)]
    assert np.abs(fit.colours[back].mean(axis=1) - WHITE).max() < 0.05


def test_an_evenly_coloured_cube_is_not_split_and_max_faces_holds():
    v, f = _box()
    noisy = lambda p: WHITE + 0.05 * np.sin(37.0 * p[:, :1])  # noise below the contrast
    plain = refine_colour_boundaries(v, f, noisy, tol=0.01, min_contrast=0.3, min_edge=0.02)
    assert plain.split_edges == 0 and len(plain.faces) == len(f)
    capped = refine_colour_boundaries(v, f, _red_front, tol=0.05, min_contrast=0.3, min_edge=0.02, max_faces=16)
    assert len(capped.faces) <= 16 and capped.split_edges == 2


def test_clean_mesh_keeps_a_red_front_that_flattening_would_blend_away():
    import trimesh

    from meshfusion.eval.metrics import surface_colours
    from meshfusion.mesh.pipeline import PlanarSettings, clean_mesh

    dense = trimesh.creation.box(extents=(0.8, 0.8, 0.8)).subdivide().subdivide().subdivide()  # 768 faces
    rgb = np.where((np.asarray(dense.vertices)[:, 2] > 0.4 - 1e-6)[:, None], RED, WHITE)
    dense.visual.vertex_colors = np.concatenate([np.round(rgb * 255), np.full((len(rgb), 1), 255)], axis=1).astype(np.uint8)
    res = clean_mesh(dense, max_error=0.01, planar=PlanarSettings())
    assert res.report["colours"]["split_edges"] > 0 and res.mesh.is_watertight
    assert len(res.mesh.faces) < 200  # still a low-poly cube
    _, normals, cols = surface_colours(res.mesh, 20000)
    red = np.abs(cols - RED).max(axis=1) < 0.2
    assert red[normals[:, 2] > 0.9].mean() > 0.8  # the front is red
    assert red[normals[:, 2] < 0.5].mean() < 0.05  # the other sides are not


def test_fit_colours_keeps_alpha_and_reports_faces_and_leaves_colourless_meshes_alone():
    import trimesh

    from meshfusion.mesh.pipeline import clean_mesh, manifold_round_trip

    dense = trimesh.creation.box(extents=(0.8, 0.8, 0.8)).subdivide().subdivide()
    rgba = np.tile(np.array([[200, 40, 40, 128]], dtype=np.uint8), (len(dense.vertices), 1))
    front = np.asarray(dense.vertices)[:, 2] > 0.4 - 1e-6
    rgba[~front, :3] = 230
    dense.visual.vertex_colors = rgba
    res = clean_mesh(dense, max_error=0.01)
    out = np.asarray(res.mesh.visual.vertex_colors)
    assert (out[:, 3] == 128).all()  # the source's alpha, not a made-up 255
    assert res.report["faces_out"] == len(res.mesh.faces) and res.report["vertices_out"] == len(res.mesh.vertices)
    assert res.report["colours"]["split_edges"] > 0
    _, _, status = manifold_round_trip(np.asarray(res.mesh.vertices), np.asarray(res.mesh.faces), union=False)
    assert status == "NoError"
    plain = clean_mesh(trimesh.creation.box(extents=(0.8, 0.8, 0.8)).subdivide(), max_error=0.01)
    assert "colours" not in plain.report
