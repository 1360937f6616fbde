"""Stage 2's initial SDF: from stage 1's coarse mesh (exact signed distance) and from a density."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh

from meshfusion.geometry.marching_tets import marching_tets
from meshfusion.geometry.sdf_init import sdf_from_density, sdf_from_mesh
from meshfusion.geometry.tetgrid import regular_tet_grid


def test_sdf_from_mesh_of_a_cube_known_values():
    cube = trimesh.creation.box(extents=(1.0, 1.0, 1.0))  # faces at ±0.5
    points = np.array([[0.0, 0.0, 0.0], [0.7, 0.0, 0.0], [0.0, 0.4, 0.0], [0.6, 0.6, 0.0], [3.0, 0.0, 0.0]])
    inside = np.array([True, False, True, False, False])
    sdf = sdf_from_mesh(points, cube.vertices, cube.faces, inside, scale=1.0)
    expected = [-0.5, 0.2, -0.1, math.hypot(0.1, 0.1), 1.0]  # the last one clamped from 2.5
    np.testing.assert_allclose(sdf, expected, atol=1e-5)
    np.testing.assert_allclose(sdf_from_mesh(points, cube.vertices, cube.faces, inside, scale=0.5)[:3], [-1.0, 0.4, -0.2], atol=1e-5)
    with pytest.raises(ValueError, match="scale"):
        sdf_from_mesh(points, cube.vertices, cube.faces, inside, scale=0.0)


def test_marching_tets_of_the_mesh_sdf_gives_back_the_mesh():
    """A coarse grid (spacing 0.1) cut at the mesh SDF reproduces a 0.6-radius sphere to well
    under a grid spacing, closer than a grid cut at an SDF that is not linear across the surface."""
    from meshfusion.mesh.distance import chamfer_l1

    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.6)
    g = regular_tet_grid(16, (-0.8,) * 3, (0.8,) * 3)
    inside = np.linalg.norm(g.vertices, axis=1) < 0.6
    t = torch.from_numpy
    scale = 2 * float(g.local_size.mean())

    def cut(sdf):
        v, f = marching_tets(t(g.vertices).float(), sdf, t(g.tets), t(g.edges), t(g.tet_edges))
        return trimesh.Trimesh(v.numpy(), f.numpy(), process=False)

    from_mesh = cut(torch.from_numpy(sdf_from_mesh(g.vertices, sphere.vertices, sphere.faces, inside, scale)))
    assert from_mesh.is_watertight and from_mesh.euler_number == 2
    assert chamfer_l1(from_mesh, sphere, n=20000) < 0.004
    # A density exp(-8 r^4) cut at the sphere's level has the same zero set, but log-density is
    # quartic in r, and linear interpolation along the edges moves the crossings.
    r = torch.from_numpy(np.linalg.norm(g.vertices, axis=1)).float()
    from_density = cut(sdf_from_density(torch.exp(-8 * r**4), math.exp(-8 * 0.6**4)))
    assert chamfer_l1(from_density, sphere, n=20000) > 1.5 * chamfer_l1(from_mesh, sphere, n=20000)  # 0.0066 against 0.0028


def test_sdf_from_density_sign_and_clamp():
    sigma = torch.tensor([100.0, 10.0, 1.0, 1e-12])
    sdf = sdf_from_density(sigma, level=10.0)
    assert sdf[0] < 0 and sdf[1] == 0 and sdf[2] > 0
    assert sdf[3] == 1.0 and sdf[0] == pytest.approx(-math.log(10) / 4)
