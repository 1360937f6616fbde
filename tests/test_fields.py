"""VoxelField (interpolation, blob, occupancy, growing, checkpoints) and marching-cubes extraction."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from meshfusion.cameras import Cameras, four_views
from meshfusion.checkpoint import load_checkpoint, load_state_strict, save_checkpoint
from meshfusion.fields.extract import extract_mesh, extraction_level, silhouette_level
from meshfusion.fields.voxel_field import (
    VoxelField,
    VoxelFieldConfig,
    gather_corners,
    sphere_density,
    trilinear_corners,
    trilinear_gather,
)
from meshfusion.render.volume import render

torch.set_num_threads(1)


def empty_field(resolution: int = 17, **kw) -> VoxelField:
    return VoxelField(VoxelFieldConfig(resolution=resolution, blob_density=0.0, **kw))


# ---------------------------------------------------------------- interpolation and layout


def test_vertices_hold_set_values_and_interpolation_is_trilinear_in_raw():
    field = empty_field(5)  # vertices at -0.75, -0.375, 0, 0.375, 0.75
    # σ = exp(a·x + b·y + c·z): raw is linear, so trilinear interpolation reproduces it exactly.
    fn = lambda x: torch.exp(2.0 * x[..., 0] - 1.0 * x[..., 1] + 0.5 * x[..., 2])  # noqa: E731
    field.set_density_(fn)
    x = torch.rand(50, 3, generator=torch.Generator().manual_seed(0)) * 1.5 - 0.75
    assert torch.allclose(field.density_at(x), fn(x), rtol=1e-5)
    # Storage is [z, y, x]: vertex (i=4, j=0, k=0) is the world point (0.75, -0.75, -0.75).
    assert field.density_grid()[0, 0, 4].item() == pytest.approx(fn(torch.tensor([0.75, -0.75, -0.75])).item(), rel=1e-5)
    # Normals of that field: −∇σ/‖∇σ‖ = −(2, −1, 0.5)/‖·‖ everywhere inside.
    n = field.normals_at(torch.zeros(1, 3))[0]
    assert torch.allclose(n, -torch.tensor([2.0, -1.0, 0.5]) / math.sqrt(5.25), atol=1e-5)


def test_trilinear_corners_of_hand_made_points_and_their_selection():
    # A grid of D=2, H=3, W=4 vertices; flat index x + 4·(y + 3·z).
    ux, uy, uz = torch.tensor([0.25, 3.0, -1.0]), torch.tensor([1.5, 2.0, 0.0]), torch.tensor([0.0, 1.0, 0.5])
    c = trilinear_corners(ux, uy, uz, (2, 3, 4))
    assert c.index.shape == c.weight.shape == (8, 3)
    assert torch.allclose(c.weight.sum(0), torch.ones(3))
    # Point 0 at (0.25, 1.5, 0): the cell with low corner (0, 1, 0); corners ordered (dz, dy, dx).
    assert c.index[:, 0].tolist() == [4, 5, 8, 9, 16, 17, 20, 21]
    assert torch.allclose(c.weight[:, 0], torch.tensor([0.375, 0.125, 0.375, 0.125, 0, 0, 0, 0]))
    # Point 1 on the top corner (3, 2, 1) stays in the last cell, all its weight on the last vertex (23).
    assert c.index[7, 1].item() == 23 and c.weight[7, 1].item() == 1.0
    # Point 2 lies outside (x = −1): clamped to the border x = 0, half way between z = 0 and z = 1.
    assert torch.allclose(c.weight[:, 2], torch.tensor([0.5, 0, 0, 0, 0.5, 0, 0, 0]))
    # Values: a grid holding its own flat index interpolates to x + 4·(y + 3·z).
    grid = torch.arange(24, dtype=torch.float32).view(1, 1, 2, 3, 4)
    assert torch.allclose(gather_corners(grid, c)[0], torch.tensor([0.25 + 6.0, 3.0 + 4 * 5.0, 0.0 + 4 * 1.5]))
    kept = c.select(torch.tensor([2, 0]))
    assert torch.equal(kept.index, c.index[:, [2, 0]]) and torch.equal(kept.weight, c.weight[:, [2, 0]])


def test_trilinear_gather_is_grid_sample_with_border_padding_values_and_grid_gradient():
    # A non-cubic [1, 2, D=3, H=4, W=5] grid; points inside, on the top faces (x = y = z = 1 exactly)
    # and outside the box (border padding clamps them to the nearest face).
    gen = torch.Generator().manual_seed(0)
    grid = torch.randn(1, 2, 3, 4, 5, dtype=torch.float64, generator=gen, requires_grad=True)
    g = torch.cat([torch.rand(40, 3, generator=gen, dtype=torch.float64) * 2 - 1,
                   torch.tensor([[1.0, 1.0, 1.0], [-1.0, 1.0, -1.0], [1.7, -0.2, 0.3], [-3.0, 2.0, -1.5]], dtype=torch.float64)])
    ref = torch.nn.functional.grid_sample(grid, g.view(1, 1, 1, -1, 3), mode="bilinear", padding_mode="border",
                                          align_corners=True).view(2, -1)
    out = trilinear_gather(grid, g)
    assert torch.allclose(out, ref, atol=1e-12)
    # The corner (1, 1, 1) is the last stored vertex of each channel.
    assert torch.allclose(out[:, 40], grid[0, :, -1, -1, -1])
    weights = torch.randn(2, g.shape[0], dtype=torch.float64, generator=gen)
    (g_ref,) = torch.autograd.grad((ref * weights).sum(), grid)
    (g_out,) = torch.autograd.grad((out * weights).sum(), grid)
    assert torch.allclose(g_out, g_ref, atol=1e-12)
    assert torch.autograd.gradcheck(lambda t: trilinear_gather(t, g[:6]), (grid,))


def test_albedo_set_and_read_back():
    field = empty_field(9)
    colour = lambda x: torch.stack([0.5 + 0.4 * x[..., 0], 0.2 + 0.1 * x[..., 1], torch.full_like(x[..., 0], 0.7)], -1)  # noqa: E731
    field.set_albedo_(colour)
    v = field.vertex_positions()[3, 5, 7]  # a vertex: exact
    assert torch.allclose(field.albedo_at(v[None])[0], colour(v[None])[0], atol=1e-5)
    x = torch.rand(20, 3, generator=torch.Generator().manual_seed(1)) * 1.5 - 0.75
    a = field.albedo_at(x)
    assert a.shape == (20, 3) and bool(((a > 0) & (a < 1)).all())
    assert torch.allclose(a, colour(x), atol=5e-3)  # sigmoid of interpolated logits ≈ the linear colour


def test_fill_cavities_closes_a_hidden_pocket_but_keeps_a_torus_hole():
    level = 1.0
    # A hollow ball: dense shell 0.3 < r < 0.6, a pocket of low density inside it.
    shell = empty_field(33)
    shell.set_density_(lambda x: torch.where((x.norm(dim=-1) > 0.3) & (x.norm(dim=-1) < 0.6), 10.0, 0.01))
    outside_before = shell.density_at(torch.tensor([[0.9, 0.0, 0.0]]))
    filled = shell.fill_cavities_(level)
    assert filled > 0
    assert shell.density_at(torch.zeros(1, 3)).item() >= level  # the pocket is solid now
    assert torch.equal(shell.density_at(torch.tensor([[0.9, 0.0, 0.0]])), outside_before)  # outside untouched
    mesh = extract_mesh(shell, level=level)
    assert _components(mesh) == 1  # no inner shell left
    # A torus (axis z): its hole reaches the box's border, so it is not a cavity.
    torus = empty_field(33)
    ring = lambda x: torch.sqrt((torch.sqrt(x[..., 0] ** 2 + x[..., 1] ** 2) - 0.45) ** 2 + x[..., 2] ** 2)  # noqa: E731
    torus.set_density_(lambda x: torch.where(ring(x) < 0.2, 10.0, 0.01))
    assert torus.fill_cavities_(level) == 0
    assert torus.density_at(torch.zeros(1, 3)).item() < level


def _genus(mesh) -> int:
    import trimesh

    from meshfusion.eval.metrics import genus

    m = trimesh.Trimesh(mesh.vertices, mesh.faces, process=True)
    assert len(m.split(only_watertight=False)) == 1
    return genus(m)


def test_close_tunnels_fills_a_narrow_tunnel_but_keeps_the_torus_hole():
    level = 1.0
    # A cube |x| < 0.4 drilled along z by a tunnel of radius 0.05 (about one voxel at 33³).
    drilled = empty_field(33)
    drilled.set_density_(lambda x: torch.where((x.abs().amax(-1) < 0.4) & (x[..., :2].norm(dim=-1) > 0.05), 10.0, 0.01))
    assert _genus(extract_mesh(drilled, level=level)) == 1
    outside_before = drilled.density_at(torch.tensor([[0.7, 0.0, 0.0]]))
    assert drilled.close_tunnels_(level, 2) > 0
    assert drilled.density_at(torch.zeros(1, 3)).item() >= level  # the tunnel is solid now
    assert torch.equal(drilled.density_at(torch.tensor([[0.7, 0.0, 0.0]])), outside_before)
    assert _genus(extract_mesh(drilled, level=level)) == 0
    # The toy world's torus (major radius 0.35, tube 0.15, axis z): its hole is 0.4 across and stays open.
    torus = empty_field(33)
    ring = lambda x: torch.sqrt((torch.sqrt(x[..., 0] ** 2 + x[..., 1] ** 2) - 0.35) ** 2 + x[..., 2] ** 2)  # noqa: E731
    torus.set_density_(lambda x: torch.where(ring(x) < 0.15, 10.0, 0.01))
    torus.close_tunnels_(level, 2)
    assert torus.density_at(torch.zeros(1, 3)).item() < level
    assert _genus(extract_mesh(torus, level=level)) == 1
    assert torus.close_tunnels_(level, 0) == 0


def _components(mesh) -> int:
    import trimesh

    return len(trimesh.Trimesh(mesh.vertices, mesh.faces, process=True).split(only_watertight=False))


def test_density_blob_initialisation_is_centred_and_decreasing():
    field = VoxelField(VoxelFieldConfig(resolution=17, blob_density=5.0, blob_radius=0.5))
    r = torch.linspace(0.0, 0.75, 7)
    for axis in range(3):
        x = torch.zeros(7, 3)
        x[:, axis] = r
        sigma = field.density_at(x)
        assert bool((sigma[1:] < sigma[:-1]).all())
        assert sigma[0].item() == pytest.approx(math.exp(5.0), rel=1e-4)  # exp(λ) at the centre
    # raw = λ(1 − ‖x‖/r): σ = 1 at ‖x‖ = r.
    assert field.density_at(torch.tensor([[0.0, 0.5, 0.0]]))[0].item() == pytest.approx(1.0, rel=1e-4)


def test_softplus_activation_round_trips():
    field = empty_field(9, density_activation="softplus", density_shift=-2.0)
    field.set_density_(sphere_density(0.4, sigma_max=50.0, softness=0.1))
    v = field.vertex_positions()
    assert torch.allclose(field.density_grid(), sphere_density(0.4, 50.0, 0.1)(v), rtol=1e-4, atol=1e-4)


# ---------------------------------------------------------------- occupancy


def test_occupancy_is_conservative_and_exact_at_cell_level():
    g = torch.Generator().manual_seed(0)
    field = empty_field(9, occupancy_threshold=1.0)
    with torch.no_grad():
        field.density.normal_(-3.0, 1.5, generator=g)
    frac = field.update_occupancy()
    assert 0.05 < frac < 0.95
    # Every point with σ ≥ threshold lies in an occupied cell.
    x = torch.rand(20000, 3, generator=g) * 1.5 - 0.75
    sigma = field.density_at(x)
    occ = field.occupied_at_normalized(x / field.bound)
    assert bool(occ[sigma >= 1.0].all())
    # The renderer's per-axis lookup agrees with the point lookup.
    u = (x / field.bound + 1.0) * 0.5 * (field.resolution - 1)
    assert torch.equal(field.occupied_cells_xyz(u[:, 0], u[:, 1], u[:, 2]), occ)
    # An empty cell is one whose 8 corners are all below the threshold.
    raw = field.density.detach()[0, 0]
    k, j, i = (~field.occupancy).nonzero()[0].tolist()
    assert raw[k : k + 2, j : j + 2, i : i + 2].max().item() < 0.0  # exp(raw) < 1


def test_empty_field_uses_no_parameters_and_one_cell_uses_its_corners():
    field = empty_field(9)
    field.set_density_(lambda x: torch.full(x.shape[:-1], 1e-6))
    assert field.occupancy.sum() == 0 and field.parameters_in_use() == 0
    assert field.parameter_count() == 4 * 9**3
    with torch.no_grad():
        field.density[0, 0, 4, 4, 4] = 5.0  # one vertex dense: its 8 surrounding cells are occupied
    field.update_occupancy()
    assert field.occupancy.sum() == 8
    assert field.parameters_in_use() == 4 * 27  # the 3×3×3 vertices of those cells, 4 channels each


def test_maybe_update_occupancy_follows_the_step():
    field = empty_field(9)
    field.set_density_(lambda x: torch.full(x.shape[:-1], 1e-6))
    with torch.no_grad():
        field.density[0, 0, 4, 4, 4] = 5.0
    field.maybe_update_occupancy(step=3, every=16)
    assert field.occupancy.sum() == 0
    field.maybe_update_occupancy(step=32, every=16)
    assert field.occupancy.sum() == 8


# ---------------------------------------------------------------- growing


def test_upsample_by_a_factor_of_two_is_exact():
    g = torch.Generator().manual_seed(2)
    field = empty_field(9)
    with torch.no_grad():
        field.density.normal_(0.0, 1.0, generator=g)
        field.albedo.normal_(0.0, 1.0, generator=g)
    x = torch.rand(500, 3, generator=g) * 1.5 - 0.75
    before = field.density_at(x), field.albedo_at(x)
    old_params = [id(p) for p in field.parameters()]
    field.upsample(17)
    assert field.resolution == 17 and field.config.resolution == 17
    assert field.density.shape == (1, 1, 17, 17, 17) and field.occupancy.shape == (16, 16, 16)
    assert all(id(p) not in old_params for p in field.parameters())  # the optimiser must be rebuilt
    assert torch.allclose(field.density_at(x), before[0], rtol=1e-5)
    assert torch.allclose(field.albedo_at(x), before[1], atol=1e-6)


def test_upsample_preserves_the_rendered_image():
    field = VoxelField(VoxelFieldConfig(resolution=17, blob_density=0.0))
    field.set_density_(sphere_density(0.4, sigma_max=100.0, softness=0.06))
    field.set_albedo_(lambda x: 0.5 + 0.4 * torch.tanh(2 * x))
    cams = four_views()
    with torch.no_grad():
        ref = render(field, cams, 24, 48, shading="lambertian", background=0.5)["image"]
        field.upsample(33)  # exact refinement
        exact = render(field, cams, 24, 48, shading="lambertian", background=0.5)["image"]
        field.upsample(48)  # not a refinement: resampled
        resampled = render(field, cams, 24, 48, shading="lambertian", background=0.5)["image"]
    # Lambertian uses the difference-grid normals, which are resolution dependent: compare closely, not exactly.
    assert (exact - ref).abs().mean() < 3e-3 and (exact - ref).abs().max() < 0.05
    assert (resampled - ref).abs().mean() < 5e-3 and (resampled - ref).abs().max() < 0.08
    with torch.no_grad():
        field2 = VoxelField(VoxelFieldConfig(resolution=17, blob_density=0.0))
        field2.set_density_(sphere_density(0.4, sigma_max=100.0, softness=0.06))
        a = render(field2, cams, 24, 48, shading="albedo", skip_empty=False)
        field2.upsample(33)
        b = render(field2, cams, 24, 48, shading="albedo", skip_empty=False)
    # Without skipping (the finer occupancy grid skips a little more sub-threshold fog),
    # alpha and albedo renders are the same function: exact up to rounding.
    assert (a["alpha"] - b["alpha"]).abs().max() < 1e-5
    assert (a["image"] - b["image"]).abs().max() < 1e-5


# ---------------------------------------------------------------- checkpoints


def test_state_round_trips_through_a_checkpoint_including_a_grown_grid(tmp_path):
    g = torch.Generator().manual_seed(3)
    field = VoxelField(VoxelFieldConfig(resolution=9))
    with torch.no_grad():
        field.albedo.normal_(generator=g)
    field.upsample(17)
    path = tmp_path / "ckpt_00000001.safetensors"
    save_checkpoint(path, {f"field.{k}": v for k, v in field.state_dict().items()}, {"step": 1})
    tensors, _ = load_checkpoint(path)
    state = {k[6:]: v for k, v in tensors.items()}
    fresh = VoxelField(VoxelFieldConfig(resolution=9))
    load_state_strict(fresh, state, "field")
    assert fresh.resolution == 17
    for k, v in field.state_dict().items():
        assert torch.equal(fresh.state_dict()[k], v), k


# ---------------------------------------------------------------- mesh extraction


def test_marching_cubes_of_a_sphere_has_the_right_radius_and_winding():
    field = VoxelField(VoxelFieldConfig(resolution=33, blob_density=0.0))
    field.set_density_(sphere_density(0.5, sigma_max=200.0, softness=0.03))
    mesh = extract_mesh(field, level=100.0)  # σ = sigma_max / 2 exactly on the sphere
    r = np.linalg.norm(mesh.vertices, axis=1)
    assert abs(r.mean() - 0.5) < field.voxel_size / 4 and r.std() < field.voxel_size / 4
    assert mesh.vertices.dtype == np.float32 and mesh.faces.dtype == np.int64
    assert mesh.colours.shape == mesh.vertices.shape
    # Outward winding: face normals point away from the centre, enclosed volume ≈ 4/3 π r³.
    a, b, c = (mesh.vertices[mesh.faces[:, i]] for i in range(3))
    normals = np.cross(b - a, c - a)
    assert (np.einsum("ij,ij->i", normals, (a + b + c) / 3) > 0).mean() > 0.99
    import trimesh

    tm = trimesh.Trimesh(mesh.vertices, mesh.faces, process=True)
    assert tm.is_watertight and tm.is_winding_consistent
    assert tm.volume == pytest.approx(4 / 3 * math.pi * 0.5**3, rel=0.03)
    assert tm.euler_number == 2


def test_extracted_mesh_is_in_the_toy_world_frame_with_albedo_colours():
    field = VoxelField(VoxelFieldConfig(resolution=33, blob_density=0.0))
    centre = torch.tensor([0.2, -0.1, 0.15])  # off-centre along every axis: catches swapped axes
    field.set_density_(lambda x: 200.0 * torch.sigmoid((0.3 - (x - centre).norm(dim=-1)) / 0.03))
    # Red front (+z) half, blue back half: the toy world's "front" convention.
    red, blue = torch.tensor([0.8, 0.1, 0.1]), torch.tensor([0.15, 0.3, 0.85])
    field.set_albedo_(lambda x: torch.where((x[..., 2:3] > centre[2]), red, blue))
    mesh = extract_mesh(field, level=100.0)
    c = mesh.vertices.mean(axis=0)
    assert np.allclose(c, centre.numpy(), atol=0.01)
    front = mesh.vertices[:, 2] > centre[2].item() + 0.1
    back = mesh.vertices[:, 2] < centre[2].item() - 0.1
    assert np.allclose(mesh.colours[front], red.numpy(), atol=0.05)
    assert np.allclose(mesh.colours[back], blue.numpy(), atol=0.05)


def test_step_level_rule_and_clamp():
    field = VoxelField(VoxelFieldConfig(resolution=17, blob_density=0.0))
    field.set_density_(sphere_density(0.4, sigma_max=500.0, softness=0.05))
    assert extraction_level(field, 64, rule="step") == pytest.approx(math.log(2) / (1.5 / 64), rel=1e-6)
    assert extraction_level(field, 128, rule="step") == pytest.approx(math.log(2) / (1.5 / 128), rel=1e-6)
    # A faint field never reaches ln 2 / δ: the level is clamped inside its range, a mesh still comes out.
    field.set_density_(sphere_density(0.4, sigma_max=10.0, softness=0.05))
    level = extraction_level(field, 64, rule="step")
    assert 0.0 < level < 10.0 and level == pytest.approx(0.95 * field.density_grid().max().item(), rel=1e-3)
    assert len(extract_mesh(field, n_samples=64, rule="step").faces) > 100
    # A field with no surface at all gives an empty mesh, not an exception.
    field.set_density_(lambda x: torch.full(x.shape[:-1], 3.0))
    assert len(extract_mesh(field, level=100.0).faces) == 0


def test_silhouette_level_falls_back_when_nothing_is_opaque():
    field = VoxelField(VoxelFieldConfig(resolution=17, blob_density=0.0))
    field.set_density_(sphere_density(0.3, sigma_max=0.5, softness=0.05))  # a faint haze: α < 0.5 everywhere
    assert silhouette_level(field) is None
    assert extraction_level(field, 64) == extraction_level(field, 64, rule="step")


def test_a_few_very_dense_vertices_do_not_raise_the_silhouette_level():
    """SDS can leave a few vertices thousands of times denser than the surface. The level is the
    silhouette's, not lifted to 0.1 % of that span (which meshed only the dense core: a pyramid of
    genus 34 in the twenty-ninth session's coverage)."""
    field = VoxelField(VoxelFieldConfig(resolution=33, blob_density=0.0))
    field.set_density_(sphere_density(0.4, sigma_max=40.0, softness=0.02))
    r_plain = float(np.linalg.norm(extract_mesh(field, n_samples=64).vertices, axis=1).mean())
    with torch.no_grad():
        field.density[0, 0, 16, 16, 16] += 12.0  # σ about e^12 · 40 ≈ 6.5 million at the centre
    field.update_occupancy()
    assert field.density_grid().max().item() > 1e6
    level = extraction_level(field, 64)
    assert level == pytest.approx(silhouette_level(field, 64))
    assert level < 40.0
    r_mesh = float(np.linalg.norm(extract_mesh(field, level=level).vertices, axis=1).mean())
    assert abs(r_mesh - r_plain) < 0.25 * field.voxel_size, (r_mesh, r_plain)


def test_the_silhouette_tolerance_takes_a_lower_level_that_moves_the_surface_less_than_a_voxel():
    field = VoxelField(VoxelFieldConfig(resolution=33, blob_density=0.0))
    field.set_density_(sphere_density(0.45, sigma_max=100.0, softness=0.04))
    exact = silhouette_level(field, 64, tolerance=0.0)
    loose = silhouette_level(field, 64)
    assert loose < exact
    r_exact = float(np.linalg.norm(extract_mesh(field, level=exact).vertices, axis=1).mean())
    r_loose = float(np.linalg.norm(extract_mesh(field, level=loose).vertices, axis=1).mean())
    assert 0.0 < r_loose - r_exact < field.voxel_size, (r_exact, r_loose)


def silhouette_radius(alpha: torch.Tensor, distance: float, fov_deg: float = 40.0) -> float:
    """Radius of the sphere whose projection covers as many pixels with α > 0.5 as ``alpha``."""
    size = alpha.shape[-1]
    area = (alpha > 0.5).float().sum().item() / size**2 * (2 * math.tan(math.radians(fov_deg) / 2)) ** 2
    tan_half = math.sqrt(area / math.pi)  # tan of the angular radius of the disc
    return distance * math.sin(math.atan(tan_half))


@pytest.mark.parametrize("sigma_max,softness", [(400.0, 0.01), (100.0, 0.04)])
def test_automatic_level_reproduces_the_rendered_silhouette(sigma_max, softness):
    """The chosen level set has the silhouette the renderer draws (within half a voxel), for sharp
    and soft edges; the fixed one-step level (ln 2 / δ) only manages that for a sharp edge."""
    field = VoxelField(VoxelFieldConfig(resolution=33, blob_density=0.0))
    field.set_density_(sphere_density(0.45, sigma_max=sigma_max, softness=softness))
    distance = 2.2
    with torch.no_grad():  # a view that is not among the level cameras
        alpha = render(field, Cameras.from_lists([20.0], [5.0], [distance]), 128, 64)["alpha"][0]
    r_silhouette = silhouette_radius(alpha, distance)
    mesh = extract_mesh(field, n_samples=64)
    r_mesh = float(np.linalg.norm(mesh.vertices, axis=1).mean())
    assert abs(r_mesh - r_silhouette) < 0.5 * field.voxel_size, (r_mesh, r_silhouette)
    r_step = float(np.linalg.norm(extract_mesh(field, n_samples=64, rule="step").vertices, axis=1).mean())
    if softness < 0.02:
        assert abs(r_step - r_silhouette) < field.voxel_size
    else:
        assert abs(r_step - r_silhouette) > 2 * field.voxel_size  # why the silhouette rule is the default


def test_trilinear_corners_index_exactly_on_grids_beyond_float32_integers():
    # 2^24 + 1 is the first integer float32 cannot hold; on a 300³ grid the vertex (1, 0, 298)
    # has flat index 1 + 300·300·298 = 26,820,001.
    c = trilinear_corners(torch.tensor([1.0]), torch.tensor([0.0]), torch.tensor([298.0]), (300, 300, 300))
    assert c.index[0, 0].item() == 26_820_001
    assert c.weight[0, 0].item() == 1.0
