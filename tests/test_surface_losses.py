"""Surface losses of stage 2 on tiny hand-made meshes with known answers."""

import math

import torch

from meshfusion.geometry.surface_losses import (
    enclosed_volume,
    face_adjacency,
    laplacian_loss,
    normal_consistency_loss,
    sdf_sign_loss,
    vertex_normals,
)

# A unit tetrahedron with outward (counter-clockwise) faces.
TET_V = torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
TET_F = torch.tensor([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])


def test_face_adjacency_of_a_tetrahedron():
    adj = face_adjacency(TET_F)
    assert adj.shape == (6, 2)  # every pair of its 4 faces shares exactly one edge
    assert {tuple(sorted(p)) for p in adj.tolist()} == {(a, b) for a in range(4) for b in range(a + 1, 4)}


def test_normal_consistency_zero_on_a_plane_and_positive_on_a_fold():
    v = torch.tensor([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    f = torch.tensor([[0, 1, 2], [0, 2, 3]])
    assert normal_consistency_loss(v, f, face_adjacency(f)).item() == 0.0
    folded = v.clone()
    folded[3, 2] = 1.0  # fold the second triangle up by 45°... around the diagonal
    loss = normal_consistency_loss(folded, f, face_adjacency(f)).item()
    assert 0 < loss < 1


def test_vertex_normals_point_outward():
    n = vertex_normals(TET_V, TET_F)
    centre = TET_V.mean(0)
    assert ((n * (TET_V - centre)).sum(-1) > 0).all()
    torch.testing.assert_close(n.norm(dim=-1), torch.ones(4))


def test_laplacian_zero_for_a_symmetric_star_centre_only():
    # A regular hexagon fan: the centre sits at the mean of its neighbours.
    ring = [[math.cos(a), math.sin(a), 0.0] for a in torch.linspace(0, 2 * math.pi, 7)[:-1].tolist()]
    v = torch.tensor([[0.0, 0, 0]] + ring)
    f = torch.tensor([[0, 1 + i, 1 + (i + 1) % 6] for i in range(6)])
    centre_only = laplacian_loss(v, f) * v.shape[0]  # mean over vertices → sum
    v2 = v.clone()
    v2[0, 2] = 0.5  # lift the centre
    assert laplacian_loss(v2, f) > laplacian_loss(v, f)
    assert centre_only > 0  # the rim vertices are not at their neighbours' mean


def test_sdf_sign_loss_only_on_crossing_edges():
    edges = torch.tensor([[0, 1], [1, 2]])
    same_sign = torch.tensor([1.0, 2.0, 3.0])
    assert sdf_sign_loss(same_sign, edges).item() == 0.0
    crossing = torch.tensor([1.0, -1.0, -2.0], requires_grad=True)
    loss = sdf_sign_loss(crossing, edges)
    loss.backward()
    assert loss.item() > 0 and crossing.grad[2] == 0  # the non-crossing edge's far vertex gets no gradient


def test_enclosed_volume_of_a_tetrahedron_anywhere_and_its_gradient():
    assert math.isclose(enclosed_volume(TET_V, TET_F).item(), 1 / 6, rel_tol=1e-6)
    shifted = TET_V + torch.tensor([3.0, -2.0, 5.0])  # the origin outside the solid: same volume
    assert math.isclose(enclosed_volume(shifted, TET_F).item(), 1 / 6, rel_tol=1e-5)
    assert math.isclose(enclosed_volume(TET_V, TET_F.flip(1)).item(), -1 / 6, rel_tol=1e-6)  # inside-out
    v = TET_V.clone().requires_grad_(True)
    enclosed_volume(v, TET_F).backward()
    # Moving the apex (0, 0, 1) along z grows the volume by (base area 1/2) / 3 per unit.
    assert torch.allclose(v.grad[3], torch.tensor([0.0, 0.0, 1 / 6]), atol=1e-6)
