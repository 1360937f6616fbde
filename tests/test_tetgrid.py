"""Tet grids: the Kuhn grid's invariants, the adaptive (fTetWild) grid, checkpoint round trip."""

from __future__ import annotations

import sys
from collections import Counter

import numpy as np
import pytest
import torch

from meshfusion.geometry.tetgrid import (
    TET_EDGE_PAIRS,
    adaptive_tet_grid,
    bounded_deformation,
    edges_from_tets,
    neighbour_mean_operator,
    regular_tet_grid,
    smooth_on_edges,
    tetgrid_from_tensors,
    tetgrid_to_tensors,
    _import_pytetwild,
    _surface_distance,
)


def tet_faces(tets: np.ndarray) -> np.ndarray:  # [4T, 3] sorted vertex triples
    return np.sort(np.concatenate([tets[:, [1, 2, 3]], tets[:, [0, 2, 3]], tets[:, [0, 1, 3]], tets[:, [0, 1, 2]]]), axis=1)


@pytest.mark.parametrize("res", [1, 2, 5])
def test_kuhn_grid_counts_volume_and_faces(res):
    lo, hi = np.array([-0.5, 0.0, 1.0]), np.array([0.5, 2.0, 1.5])
    g = regular_tet_grid(res, lo, hi)
    assert g.vertices.shape == ((res + 1) ** 3, 3) and g.vertices.dtype == np.float32
    assert g.tets.shape == (6 * res**3, 4) and g.tets.dtype == np.int64
    vol = g.tet_volumes()
    assert np.all(vol > 0), "every tet positively oriented"
    np.testing.assert_allclose(vol, np.prod(hi - lo) / (6 * res**3), rtol=1e-5)  # Kuhn tets are congruent
    assert vol.sum() == pytest.approx(np.prod(hi - lo), rel=1e-6)
    uses = Counter(map(tuple, tet_faces(g.tets)))
    assert max(uses.values()) <= 2, "a face shared by more than two tets"
    assert sum(1 for c in uses.values() if c == 1) == 12 * res**2  # 6 sides x res² squares x 2 triangles
    np.testing.assert_allclose(g.vertices.min(0), lo, atol=1e-6)
    np.testing.assert_allclose(g.vertices.max(0), hi, atol=1e-6)


def test_kuhn_grid_edges_unique_and_consistent():
    g = regular_tet_grid(3)
    assert np.all(g.edges[:, 0] < g.edges[:, 1])
    assert len(np.unique(g.edges, axis=0)) == len(g.edges)
    for k, (a, b) in enumerate(TET_EDGE_PAIRS):
        expect = np.sort(g.tets[:, [a, b]], axis=1)
        np.testing.assert_array_equal(g.edges[g.tet_edges[:, k]], expect)
    generic, _ = edges_from_tets(g.tets, g.num_vertices)
    assert len(generic) == len(g.edges)  # no edge the tets do not use, none missing
    # 1 + 3 + 3 + 1: every edge of a cube's Kuhn split is an axis, face or main diagonal
    assert g.edge_lengths().max() == pytest.approx(np.sqrt(3) * 2 / 3, rel=1e-5)
    assert np.all(g.local_size == pytest.approx(2 / 3))


def test_kuhn_grid_rejects_bad_arguments():
    with pytest.raises(ValueError):
        regular_tet_grid(0)
    with pytest.raises(ValueError):
        regular_tet_grid(2, (0, 0, 0), (1, -1, 1))


def test_bounded_deformation_stays_within_fraction():
    g = regular_tet_grid(2)
    raw = torch.randn(g.num_vertices, 3) * 100
    off = bounded_deformation(raw, g.local_size, 0.5)
    assert off.shape == raw.shape
    assert off.abs().max() <= 0.5 * float(g.local_size.max()) + 1e-6
    assert off.abs().max() > 0.49 * float(g.local_size.max())


def test_smooth_on_edges_known_answers():
    chain = torch.tensor([[0, 1], [1, 2]])  # 0 - 1 - 2
    alternating = torch.tensor([[1.0], [-1.0], [1.0]])
    # every neighbour mean is the opposite value, so one step at weight 1 cancels it exactly
    assert torch.allclose(smooth_on_edges(alternating, chain, 1), torch.zeros(3, 1))
    ramp = torch.tensor([[0.0, 5.0], [1.0, 5.0], [2.0, 5.0]])
    out = smooth_on_edges(ramp, chain, 1)
    assert torch.allclose(out, torch.tensor([[0.5, 5.0], [1.0, 5.0], [1.5, 5.0]]))  # constants kept, ends pulled in
    assert smooth_on_edges(ramp, chain, 0) is ramp
    g = regular_tet_grid(3)
    edges = torch.from_numpy(g.edges)
    noise = torch.randn(g.num_vertices, 3, generator=torch.Generator().manual_seed(0))
    smooth = smooth_on_edges(noise, edges, 5)
    rough = lambda x: float(((x[edges[:, 0]] - x[edges[:, 1]]) ** 2).mean())  # noqa: E731
    assert rough(smooth) < 0.2 * rough(noise)


def test_neighbour_mean_operator_on_a_star_and_reused_by_smoothing():
    # vertex 0 joined to 1, 2, 3; vertex 4 has no edges
    star = torch.tensor([[0, 1], [2, 0], [0, 3]])
    mean = neighbour_mean_operator(star, 5)
    x = torch.tensor([[0.0], [3.0], [6.0], [9.0], [7.0]])
    assert torch.allclose(mean @ x, torch.tensor([[6.0], [0.0], [0.0], [0.0], [0.0]]))
    g = regular_tet_grid(3)
    edges = torch.from_numpy(g.edges)
    noise = torch.randn(g.num_vertices, 4, generator=torch.Generator().manual_seed(1))
    reused = smooth_on_edges(noise, edges, 3, operator=neighbour_mean_operator(edges, g.num_vertices))
    assert torch.allclose(reused, smooth_on_edges(noise, edges, 3))
    # the same as three explicit Jacobi steps with index_add
    x = noise
    for _ in range(3):
        total = torch.zeros_like(x).index_add_(0, edges[:, 0], x[edges[:, 1]]).index_add_(0, edges[:, 1], x[edges[:, 0]])
        degree = torch.zeros(len(x)).index_add_(0, edges.reshape(-1), torch.ones(edges.numel()))
        x = (x + total / degree[:, None]) / 2
    assert torch.allclose(reused, x, atol=1e-6)


def test_checkpoint_round_trip(tmp_path):
    from safetensors.torch import load_file, save_file

    g = regular_tet_grid(2)
    save_file(tetgrid_to_tensors(g), str(tmp_path / "grid.safetensors"))
    back = tetgrid_from_tensors(load_file(str(tmp_path / "grid.safetensors")))
    for name in ("vertices", "tets", "edges", "tet_edges", "local_size"):
        np.testing.assert_array_equal(getattr(back, name), getattr(g, name))
        assert getattr(back, name).dtype == getattr(g, name).dtype
    broken = tetgrid_to_tensors(g)
    del broken["tetgrid.edges"]
    with pytest.raises(KeyError, match="tetgrid.edges"):
        tetgrid_from_tensors(broken)


def test_pytetwild_import_leaves_no_fake_pyvista():
    mod = _import_pytetwild()
    assert hasattr(mod, "tetrahedralize")
    fake = sys.modules.get("pyvista")
    assert fake is None or hasattr(fake, "__version__"), "a stand-in pyvista leaked into sys.modules"


def _icosphere(radius: float):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=3, radius=radius)
    return np.asarray(m.vertices), np.asarray(m.faces)


def test_surface_distance_of_a_sphere():
    v, f = _icosphere(0.5)
    pts = np.array([[0.0, 0.0, 0.0], [0.9, 0.0, 0.0], [0.0, 0.5, 0.0]])
    np.testing.assert_allclose(_surface_distance(pts, v, f), [0.5, 0.4, 0.0], atol=0.02)


def test_adaptive_grid_is_valid_and_finer_near_the_surface(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    v, f = _icosphere(0.5)
    g = adaptive_tet_grid(v, f, (-0.8,) * 3, (0.8,) * 3, fine_edge=0.08, coarse_edge=0.3)
    assert list(tmp_path.iterdir()) == [], "fTetWild wrote into the working folder"
    vol = g.tet_volumes()
    assert np.all(vol > 0)
    assert vol.sum() == pytest.approx(1.6**3, rel=1e-3), "the grid fills the box"
    uses = Counter(map(tuple, tet_faces(g.tets)))
    assert max(uses.values()) <= 2
    for k, (a, b) in enumerate(TET_EDGE_PAIRS):
        np.testing.assert_array_equal(g.edges[g.tet_edges[:, k]], np.sort(g.tets[:, [a, b]], axis=1))
    mid = 0.5 * (g.vertices[g.edges[:, 0]] + g.vertices[g.edges[:, 1]])
    dist = np.abs(np.linalg.norm(mid, axis=1) - 0.5)
    length = g.edge_lengths()
    near, far = length[dist < 0.05].mean(), length[dist > 0.25].mean()
    assert near < 0.7 * far, (near, far)
    assert near < 1.6 * 0.08
    with pytest.raises(ValueError):
        adaptive_tet_grid(v, f, fine_edge=0.2, coarse_edge=0.1)
