"""Soft rasterizer: the binned renderer against the dense reference, gradcheck, a sphere's silhouette."""

from __future__ import annotations

import math

import pytest
import torch

from meshfusion.cameras import Cameras
from meshfusion.render.soft_rasterizer import (
    SoftRasterSettings,
    SoftRasterizer,
    edge_neighbours,
    soft_rasterize,
    soft_rasterize_reference,
)

CAMS = Cameras.from_lists([30.0, 200.0], [20.0, -5.0], [2.3, 2.1])


def three_triangles(dtype=torch.float64):
    """Three overlapping triangles in front of the origin, with random per-vertex colours."""
    g = torch.Generator().manual_seed(1)
    verts = (torch.rand(9, 3, generator=g, dtype=dtype) - 0.5) * 1.2
    faces = torch.arange(9).reshape(3, 3)
    colours = torch.rand(9, 3, generator=g, dtype=dtype)
    return verts, faces, colours


@pytest.mark.parametrize("aggregation", ["alpha", "softras"])
@pytest.mark.parametrize("cull", [False, True])
@pytest.mark.parametrize("sigma", [1e-4, 3e-3])
@pytest.mark.parametrize("silhouette", ["union", "nearest"])
def test_binned_matches_dense_reference(aggregation, cull, sigma, silhouette):
    verts, faces, colours = three_triangles()
    s = SoftRasterSettings(image_size=16, sigma=sigma, gamma=1e-2, aggregation=aggregation, cull_backfaces=cull,
                           silhouette=silhouette)
    bg = torch.tensor([0.2, 0.3, 0.4], dtype=torch.float64)
    fast = soft_rasterize(verts, faces, colours, CAMS, s, background=bg)
    ref = soft_rasterize_reference(verts, faces, colours, CAMS, s, background=bg)
    assert fast.image.shape == (2, 16, 16, 3) and fast.mask.shape == (2, 16, 16) and fast.depth.shape == (2, 16, 16)
    assert ref.mask.sum() > 5, "the triangles are on screen"
    torch.testing.assert_close(fast.mask, ref.mask, rtol=0, atol=1e-12)
    torch.testing.assert_close(fast.image, ref.image, rtol=0, atol=1e-12)
    torch.testing.assert_close(fast.depth, ref.depth, rtol=0, atol=1e-10)
    assert torch.all((fast.mask >= 0) & (fast.mask <= 1))


def test_nearest_silhouette_is_the_largest_single_triangle_coverage():
    verts, faces, colours = three_triangles()
    s = SoftRasterSettings(image_size=16, sigma=3e-3, gamma=1e-2, silhouette="nearest")
    alone = torch.stack([soft_rasterize(verts, faces[i : i + 1], colours, CAMS, s).mask for i in range(3)])
    both = soft_rasterize(verts, faces, colours, CAMS, s).mask
    union = soft_rasterize(verts, faces, colours, CAMS, SoftRasterSettings(image_size=16, sigma=3e-3, gamma=1e-2)).mask
    torch.testing.assert_close(both, alone.amax(0), rtol=0, atol=1e-12)
    # The union 1 − Π(1 − D) covers more wherever two triangles both reach a pixel partly.
    partly = ((alone > 0.05) & (alone < 0.95)).sum(0) >= 2
    assert partly.any() and torch.all(union[partly] > both[partly] + 1e-3)


@pytest.mark.parametrize("render", [soft_rasterize, soft_rasterize_reference])
@pytest.mark.parametrize("bad", [{"silhouette": "widest"}, {"aggregation": "sum"}])
def test_unknown_silhouette_or_aggregation_is_refused_by_both_renderers(render, bad):
    verts, faces, colours = three_triangles()
    with pytest.raises(ValueError, match="unknown"):
        render(verts, faces, colours, CAMS, SoftRasterSettings(image_size=8, **bad))


def octahedron(dtype=torch.float64):
    """A closed octahedron (6 vertices, 8 counter-clockwise faces), slightly irregular so that no
    edge projects onto a pixel centre by accident, with random per-vertex colours."""
    verts = torch.tensor([[0.45, 0, 0], [-0.4, 0, 0], [0, 0.5, 0], [0, -0.42, 0], [0, 0, 0.47], [0, 0, -0.38]], dtype=dtype)
    faces = torch.tensor([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    colours = torch.rand(6, 3, generator=torch.Generator().manual_seed(2), dtype=dtype)
    return verts, faces, colours


@pytest.mark.parametrize("contour_only", [True, False])
@pytest.mark.parametrize("cull", [False, True])
@pytest.mark.parametrize("silhouette", ["union", "nearest"])
def test_closed_mesh_binned_matches_dense_reference(contour_only, cull, silhouette):
    verts, faces, colours = octahedron()
    s = SoftRasterSettings(image_size=16, sigma=3e-3, gamma=1e-2, cull_backfaces=cull, contour_only=contour_only,
                           silhouette=silhouette)
    fast = soft_rasterize(verts, faces, colours, CAMS, s, background=0.3)
    ref = soft_rasterize_reference(verts, faces, colours, CAMS, s, background=0.3)
    torch.testing.assert_close(fast.mask, ref.mask, rtol=0, atol=1e-12)
    torch.testing.assert_close(fast.image, ref.image, rtol=0, atol=1e-12)
    torch.testing.assert_close(fast.depth, ref.depth, rtol=0, atol=1e-10)


def test_edge_neighbours_of_a_closed_an_open_and_a_non_manifold_mesh():
    _, faces, _ = octahedron()
    nbr = edge_neighbours(faces)
    assert nbr.shape == (8, 3) and (nbr >= 0).all()
    for f in range(8):
        for k in range(3):
            g = int(nbr[f, k])
            edge = {int(faces[f, k]), int(faces[f, (k + 1) % 3])}
            assert g != f and edge <= set(faces[g].tolist()), "the face across shares the edge"
    assert edge_neighbours(torch.tensor([[0, 1, 2]])).tolist() == [[-1, -1, -1]]
    # Three faces on edge (0, 1): non-manifold, so no neighbour there; edge (1, 2) of the first
    # two is shared by exactly two.
    fan = edge_neighbours(torch.tensor([[0, 1, 2], [1, 0, 3], [0, 1, 4], [2, 1, 5]]))
    assert fan[:3, 0].tolist() == [-1, -1, -1]
    assert fan[0, 1] == 3 and fan[3, 0] == 0


def _square():
    """Two triangles that make the square [-0.5, 0.5]² at z = 0 in clip space (identity camera),
    counter-clockwise; their shared diagonal y = x runs through pixel centres of an 8 px image."""
    verts = torch.tensor([[-0.5, -0.5, 0.0], [0.5, -0.5, 0.0], [0.5, 0.5, 0.0], [-0.5, 0.5, 0.0]], dtype=torch.float64)
    return verts, torch.tensor([[0, 1, 2], [0, 2, 3]])


@pytest.mark.parametrize("cull", [False, True])
def test_no_seam_along_an_edge_two_front_faces_share(cull):
    verts, faces = _square()
    camera = torch.eye(4, dtype=torch.float64)  # clip = (x, y, 0, 1): NDC = world xy
    diagonal = [(i, 7 - i) for i in range(2, 6)]  # rows from the top: y = 1 - (i + 0.5) / 4
    literal = soft_rasterize(verts, faces, torch.ones(4, 1), camera,
                             SoftRasterSettings(image_size=8, sigma=1e-3, cull_backfaces=cull, contour_only=False))
    contour = soft_rasterize(verts, faces, torch.ones(4, 1), camera,
                             SoftRasterSettings(image_size=8, sigma=1e-3, cull_backfaces=cull, contour_only=True))
    for i, j in diagonal:
        assert literal.mask[0, i, j].item() == pytest.approx(0.75, abs=1e-9), "SoftRas: D = 0.5 from both"
        assert contour.mask[0, i, j].item() == pytest.approx(1.0, abs=1e-9)
    # The outline stays soft, as in SoftRas: a pixel centre 0.125 (half a pixel) outside the left edge.
    wide = [soft_rasterize(verts, faces, torch.ones(4, 1), camera,
                           SoftRasterSettings(image_size=8, sigma=3e-2, cull_backfaces=cull, contour_only=c)).mask for c in (False, True)]
    assert 0.2 < wide[1][0, 3, 1].item() < 0.5
    torch.testing.assert_close(wide[1][0, 3, 1], wide[0][0, 3, 1])


def test_a_dense_closed_mesh_is_opaque_inside_whatever_its_tessellation():
    # 20k faces at 64 px: most pixel centres lie near some edge, so SoftRas's seams (A = 0.75 on a
    # shared edge) make the interior part transparent; contour edges only leave it covered.
    verts, faces = icosphere(0.5, 5)
    cams = Cameras.from_lists([10.0, 130.0], [15.0, -30.0], [2.3, 2.3])
    interior = None
    means = {}
    for contour_only in (False, True):
        s = SoftRasterSettings(image_size=64, sigma=3e-5, cull_backfaces=True, contour_only=contour_only)
        mask = soft_rasterize(verts, faces, torch.ones_like(verts), cams, s).mask
        if interior is None:
            hard = soft_rasterize(verts, faces, torch.ones_like(verts), cams, SoftRasterSettings(image_size=64, sigma=1e-9, cull_backfaces=True)).mask
            interior = -torch.nn.functional.max_pool2d(-(hard > 0.5).float()[:, None], 3, 1, 1)[:, 0] > 0.5
        means[contour_only] = mask[interior].mean().item()
    assert interior.sum() > 1000
    assert means[True] > 0.999
    assert means[False] < 0.97


def test_per_view_attributes_and_background_per_view():
    verts, faces, colours = three_triangles()
    per_view = torch.stack([colours, 1 - colours])  # [B, V, C]
    bg = torch.tensor([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]], dtype=torch.float64)
    s = SoftRasterSettings(image_size=12, sigma=1e-3, gamma=1e-2)
    fast = soft_rasterize(verts, faces, per_view, CAMS, s, background=bg)
    ref = soft_rasterize_reference(verts, faces, per_view, CAMS, s, background=bg)
    torch.testing.assert_close(fast.image, ref.image, rtol=0, atol=1e-12)
    far = fast.mask < 1e-9  # untouched pixels show their view's background
    assert far.any()
    assert torch.all(fast.image[0][far[0]] == 0) and torch.all(fast.image[1][far[1]] == 1)


@pytest.mark.parametrize("mesh, cull", [(three_triangles, False), (octahedron, True)], ids=["open triangles", "closed, contour edges"])
def test_gradcheck_vertices_and_attributes(mesh, cull):
    verts, faces, colours = mesh()
    s = SoftRasterSettings(image_size=8, sigma=2e-2, gamma=5e-2, cull_backfaces=cull)
    cams = Cameras.from_lists([30.0], [20.0], [2.3])

    def f(v, c):
        out = soft_rasterize(v, faces, c, cams, s, background=0.5)
        return out.image, out.mask, out.depth

    assert torch.autograd.gradcheck(f, (verts.clone().requires_grad_(True), colours.clone().requires_grad_(True)),
                                    eps=1e-6, atol=1e-5)


def test_gradcheck_softras_aggregation():
    verts, faces, colours = three_triangles()
    s = SoftRasterSettings(image_size=8, sigma=2e-2, gamma=5e-2, aggregation="softras", background_eps=0.5)
    cams = Cameras.from_lists([200.0], [-5.0], [2.1])

    def f(v, c):
        return soft_rasterize(v, faces, c, cams, s, background=0.5).image

    assert torch.autograd.gradcheck(f, (verts.clone().requires_grad_(True), colours.clone().requires_grad_(True)),
                                    eps=1e-6, atol=1e-5)


def icosphere(radius: float, subdivisions: int):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return torch.tensor(m.vertices, dtype=torch.float32), torch.tensor(m.faces, dtype=torch.int64)


@pytest.mark.parametrize("cull", [False, True])
def test_sphere_mask_area_matches_the_analytic_projection(cull):
    r, d, size = 0.5, 2.3, 64
    verts, faces = icosphere(r, 4)
    cams = Cameras.from_lists([0.0], [0.0], [d])
    s = SoftRasterSettings(image_size=size, sigma=3e-6, cull_backfaces=cull)
    out = soft_rasterize(verts, faces, torch.ones_like(verts), cams, s)
    # A sphere seen from distance d subtends a cone of half-angle asin(r/d): a disc on the image
    # of radius tan(asin(r/d)) / tan(fov/2) in NDC.
    radius_px = math.tan(math.asin(r / d)) / math.tan(math.radians(20.0)) * size / 2
    assert out.mask.sum().item() == pytest.approx(math.pi * radius_px**2, rel=0.03)
    assert out.mask[0, size // 2, size // 2] > 0.999 and out.mask[0, 0, 0] == 0
    assert out.depth[0, size // 2, size // 2].item() == pytest.approx(d - r, abs=0.01)
    img = out.image[0, size // 2, size // 2]
    torch.testing.assert_close(img, torch.ones(3))


def test_image_row_zero_is_the_top_and_depth_order_wins():
    # Two triangles facing +z: red nearer the camera (on +z), green behind; both in the upper half.
    verts = torch.tensor([[-0.5, 0.1, 0.2], [0.5, 0.1, 0.2], [0.0, 0.6, 0.2],
                          [-0.6, 0.05, -0.2], [0.6, 0.05, -0.2], [0.0, 0.7, -0.2]])
    faces = torch.tensor([[0, 1, 2], [3, 4, 5]])
    colours = torch.tensor([[1.0, 0, 0]] * 3 + [[0, 1.0, 0]] * 3)
    cams = Cameras.from_lists([0.0], [0.0], [2.3])
    render = SoftRasterizer(SoftRasterSettings(image_size=32))
    out = render(verts, faces, colours, cams, background=0.0)
    assert out.mask[0, :16].sum() > 20 and out.mask[0, 17:].sum() == 0
    red_only = render(verts, faces[:1], colours, cams).mask[0] > 0.99
    green_only = (render(verts, faces[1:], colours, cams).mask[0] > 0.99) & ~red_only
    assert red_only.sum() > 10 and green_only.sum() > 10
    assert torch.all(out.image[0][red_only][:, 0] > 0.99), "the nearer (red) triangle shows"
    assert torch.all(out.image[0][green_only][:, 1] > 0.99)


def test_triangles_behind_the_near_plane_are_dropped():
    verts = torch.tensor([[-0.5, -0.5, 2.5], [0.5, -0.5, 2.5], [0.0, 0.5, 2.5]])  # behind a camera at z = 2.3
    cams = Cameras.from_lists([0.0], [0.0], [2.3])
    out = soft_rasterize(verts, torch.tensor([[0, 1, 2]]), torch.ones(3, 1), cams)
    assert out.mask.abs().sum() == 0 and torch.isfinite(out.image).all()


def test_offscreen_faces_change_nothing():
    # Off-screen faces are dropped by the bounding-box binning: the image is unchanged.
    verts, faces, colours = three_triangles(torch.float32)
    off = torch.tensor([[50.0, 50.0, 0.0], [51.0, 50.0, 0.0], [50.0, 51.0, 0.0]]).repeat(1000, 1)
    all_verts = torch.cat([verts, off])
    all_faces = torch.cat([faces, torch.arange(3000).reshape(1000, 3) + 9])
    all_cols = torch.cat([colours, torch.rand(3000, 3)])
    s = SoftRasterSettings(image_size=16, sigma=1e-3)
    a = soft_rasterize(verts, faces, colours, CAMS, s)
    b = soft_rasterize(all_verts, all_faces, all_cols, CAMS, s)
    torch.testing.assert_close(a.image, b.image)
    torch.testing.assert_close(a.mask, b.mask)
