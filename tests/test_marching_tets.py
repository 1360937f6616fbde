"""Marching tetrahedra: every sign pattern on one tet, a sphere and a torus on a Kuhn grid, gradients."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from meshfusion.geometry.marching_tets import marching_tets
from meshfusion.geometry.tetgrid import TET_EDGE_PAIRS, regular_tet_grid, tetgrid_from_arrays

# Two positively oriented tets: the corner tet and a sheared, scaled, moved one.
TETS = {
    "corner": np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float64),
    "sheared": np.array([[0.2, -0.1, 0.3], [1.5, 0.4, 0.1], [0.3, 1.2, -0.2], [0.6, 0.5, 1.4]], dtype=np.float64),
}


def one_tet(points: np.ndarray, sdf: list[float]):
    grid = tetgrid_from_arrays(points, np.array([[0, 1, 2, 3]]))
    t = lambda a: torch.from_numpy(np.asarray(a))  # noqa: E731
    return marching_tets(t(grid.vertices).double(), torch.tensor(sdf, dtype=torch.float64), t(grid.tets),
                         t(grid.edges), t(grid.tet_edges), return_edge_index=True), grid


@pytest.mark.parametrize("name", list(TETS))
@pytest.mark.parametrize("case", range(16))
def test_one_tet_every_sign_pattern(name, case):
    points = TETS[name]
    values = [-0.3, -1.0, -0.6, -0.2]
    sdf = [values[i] if (case >> i) & 1 else 0.4 + 0.2 * i for i in range(4)]  # bit i = vertex i inside
    (mv, faces, edge_index), grid = one_tet(points, sdf)
    points = grid.vertices.astype(np.float64)  # the float32 grid the extraction used
    n_in = bin(case).count("1")
    assert faces.shape == ({0: 0, 1: 1, 2: 2, 3: 1, 4: 0}[n_in], 3)
    assert mv.shape == ({0: 0, 1: 3, 2: 4, 3: 3, 4: 0}[n_in], 3)
    if n_in in (0, 4):
        return
    inside = [i for i in range(4) if (case >> i) & 1]
    outside = [i for i in range(4) if not (case >> i) & 1]
    out_dir = points[outside].mean(0) - points[inside].mean(0)
    v = mv.numpy()
    for tri in faces.numpy():
        normal = np.cross(v[tri[1]] - v[tri[0]], v[tri[2]] - v[tri[0]])
        assert np.dot(normal, out_dir) > 0, "triangle not wound outward (sdf < 0 inside)"
    assert sorted(np.unique(faces.numpy())) == list(range(len(v))), "unused or missing vertices"
    # Each vertex is the zero of the SDF's linear interpolation along its grid edge.
    s = np.array(sdf)
    for p, e in zip(v, edge_index.numpy()):
        a, b = grid.edges[e]
        assert (s[a] < 0) != (s[b] < 0)
        t = np.linalg.norm(p - points[a]) / np.linalg.norm(points[b] - points[a])
        assert s[a] + t * (s[b] - s[a]) == pytest.approx(0.0, abs=1e-9)


def grid_tensors(res: int, lo: float, hi: float):
    g = regular_tet_grid(res, (lo,) * 3, (hi,) * 3)
    t = torch.from_numpy
    return t(g.vertices), t(g.tets), t(g.edges), t(g.tet_edges)


def to_trimesh(mv, faces):
    import trimesh

    return trimesh.Trimesh(mv.detach().numpy(), faces.numpy(), process=False)


def test_sphere_is_watertight_with_euler_two_and_the_right_area():
    v, tets, edges, tet_edges = grid_tensors(28, -0.71, 0.69)  # no grid vertex exactly on the sphere
    r = 0.5
    mv, faces = marching_tets(v, v.norm(dim=-1) - r, tets, edges, tet_edges)
    m = to_trimesh(mv, faces)
    assert m.is_watertight and m.is_winding_consistent
    assert m.euler_number == 2
    assert m.area == pytest.approx(4 * math.pi * r**2, rel=0.02)
    assert m.volume == pytest.approx(4 / 3 * math.pi * r**3, rel=0.02)  # positive: normals point out
    assert len(np.unique(m.vertices.round(7), axis=0)) == len(m.vertices), "duplicated vertices"


def test_torus_has_genus_one():
    v, tets, edges, tet_edges = grid_tensors(32, -0.6, 0.6)
    R, r = 0.35, 0.15  # toy-world torus, axis along z
    q = torch.sqrt(v[:, 0] ** 2 + v[:, 1] ** 2) - R
    mv, faces = marching_tets(v, torch.sqrt(q**2 + v[:, 2] ** 2) - r, tets, edges, tet_edges)
    m = to_trimesh(mv, faces)
    assert m.is_watertight and m.is_winding_consistent and m.volume > 0
    assert m.euler_number == 0


def test_gradients_match_finite_differences():
    v, tets, edges, tet_edges = grid_tensors(2, -1.0, 1.0)
    v = v.double()
    sdf0 = v.norm(dim=-1) - 0.9 + 0.05 * torch.sin(7 * v[:, 0])  # no grid vertex exactly on the surface
    weights = torch.randn(200, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))

    def f(verts, sdf):
        mv, faces = marching_tets(verts, sdf, tets, edges, tet_edges)
        area = torch.linalg.cross(mv[faces[:, 1]] - mv[faces[:, 0]], mv[faces[:, 2]] - mv[faces[:, 0]]).norm(dim=-1)
        return (mv * weights[: mv.shape[0]]).sum(), area.sum()

    torch.autograd.gradcheck(f, (v.clone().requires_grad_(True), sdf0.clone().requires_grad_(True)))


def test_vertex_moves_along_edge_as_sdf_changes():
    (mv, faces, _), _ = one_tet(TETS["corner"], [-1.0, 1.0, 1.0, 1.0])
    # crossing at t = 1/2 on edges 0-1, 0-2, 0-3
    np.testing.assert_allclose(np.sort(mv.numpy().max(1)), [0.5, 0.5, 0.5])
    sdf = torch.tensor([-1.0, 3.0, 1.0, 1.0], dtype=torch.float64, requires_grad=True)
    g = regular_tet_grid(1)  # unused; keeps the import honest
    assert g.num_tets == 6
    grid = tetgrid_from_arrays(TETS["corner"], np.array([[0, 1, 2, 3]]))
    t = torch.from_numpy
    mv, _ = marching_tets(t(grid.vertices).double(), sdf, t(grid.tets), t(grid.edges), t(grid.tet_edges))
    x = mv[:, 0].max()  # the vertex on edge 0-1: t = 1 / (1 + 3) = 0.25
    assert float(x.detach()) == pytest.approx(0.25)
    x.backward()
    # t = -s0 / (s1 - s0): dt/ds1 = s0 / (s1 - s0)² = -1/16
    assert float(sdf.grad[1]) == pytest.approx(-1 / 16)
    assert TET_EDGE_PAIRS[0] == (0, 1)
