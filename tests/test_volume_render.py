"""Volume rendering of a VoxelField: geometry, compositing, shading, skipping, regularisers."""

from __future__ import annotations

import math

import pytest
import torch

from meshfusion.cameras import Cameras, four_views
from meshfusion.fields.voxel_field import VoxelField, VoxelFieldConfig, sphere_density
from meshfusion.render.volume import (
    composite_weights,
    frame_fill_excess_loss,
    density_tv_loss,
    entropy_loss,
    opacity_loss,
    orientation_loss,
    ray_box_intersect,
    render,
    render_rays,
    stratified_samples,
)

torch.set_num_threads(1)


def small_field(resolution: int = 17, **kw) -> VoxelField:
    return VoxelField(VoxelFieldConfig(resolution=resolution, blob_density=0.0, **kw))


def smooth_random_field(seed: int = 0, resolution: int = 17) -> VoxelField:
    """A field with density and colour varying smoothly everywhere (no empty space)."""
    g = torch.Generator().manual_seed(seed)
    field = small_field(resolution)
    with torch.no_grad():
        coarse = torch.randn(1, 4, 4, 4, 4, generator=g)
        fine = torch.nn.functional.interpolate(coarse, size=(resolution,) * 3, mode="trilinear", align_corners=True)
        field.density[:] = 1.0 + fine[:, :1]  # σ = exp(raw) ≈ 0.4 .. 7
        field.albedo[:] = 2.0 * fine[:, 1:]
    field.update_occupancy()
    return field


# ---------------------------------------------------------------- ray–box and sampling


def test_ray_box_intersect_hand_made_rays():
    o = torch.tensor([[0.0, 0.0, 2.0], [2.0, 2.0, 2.0], [0.0, 0.0, 0.0], [-2.0, 0.5, 0.0], [0.0, 0.0, 2.0]])
    d = torch.tensor([[0.0, 0.0, -1.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    t0, t1, hit = ray_box_intersect(o, d, 0.75)
    assert hit.tolist() == [True, False, True, True, False]  # last: points away from the box
    assert t0[0].item() == pytest.approx(1.25) and t1[0].item() == pytest.approx(2.75)
    assert t0[2].item() == 0.0 and t1[2].item() == pytest.approx(0.75)  # starts inside
    assert t0[3].item() == pytest.approx(1.25) and t1[3].item() == pytest.approx(2.75)
    # A diagonal ray through the centre crosses the cube corner to corner: length 2·0.75·√3.
    od = torch.tensor([[2.0, 2.0, 2.0]])
    dd = -od / od.norm()
    t0, t1, hit = ray_box_intersect(od, dd, 0.75)
    assert hit.item() and (t1 - t0).item() == pytest.approx(1.5 * math.sqrt(3), rel=1e-5)
    p_in = od + t0[:, None] * dd
    assert torch.allclose(p_in, torch.full((1, 3), 0.75), atol=1e-5)


def test_stratified_samples_lie_in_their_bins_and_are_deterministic():
    t_near, t_far = torch.tensor([1.0, 2.0]), torch.tensor([3.0, 2.5])
    t, delta = stratified_samples(t_near, t_far, 8, torch.Generator().manual_seed(3))
    assert torch.allclose(delta, torch.tensor([0.25, 0.0625]))
    lo = t_near[:, None] + torch.arange(8) * delta[:, None]
    assert bool(((t >= lo) & (t < lo + delta[:, None])).all())
    assert bool((t[:, 1:] > t[:, :-1]).all())
    t2, _ = stratified_samples(t_near, t_far, 8, torch.Generator().manual_seed(3))
    t3, _ = stratified_samples(t_near, t_far, 8, torch.Generator().manual_seed(4))
    assert torch.equal(t, t2) and not torch.equal(t, t3)
    tc, _ = stratified_samples(t_near, t_far, 8)  # no generator: bin centres
    assert torch.allclose(tc, lo + 0.5 * delta[:, None])


# ---------------------------------------------------------------- compositing


def test_composite_weights_match_brute_force_and_sum_below_one():
    g = torch.Generator().manual_seed(0)
    sigma = torch.rand(5, 12, generator=g) * torch.tensor([0.0, 0.1, 1.0, 10.0, 1000.0])[:, None]
    delta = torch.rand(5, generator=g) * 0.1 + 0.01
    w = composite_weights(sigma, delta)
    for r in range(5):
        trans = 1.0
        for i in range(12):
            a = 1.0 - math.exp(-sigma[r, i].item() * delta[r].item())
            assert w[r, i].item() == pytest.approx(trans * a, abs=1e-6)
            trans *= 1.0 - a
    s = w.sum(1)
    assert bool((w >= 0).all()) and bool((s <= 1.0).all())
    assert torch.allclose(s, 1.0 - torch.exp(-(sigma * delta[:, None]).sum(1)), atol=1e-6)
    assert s[0].item() == 0.0 and s[4].item() == pytest.approx(1.0)


def brute_force_render(field: VoxelField, o, d, n_samples, seed, bg=0.0):
    """Per-ray loop: evaluate the field at every sample, composite front to back."""
    t0, t1, hit = ray_box_intersect(o, d, field.bound)
    rgb, alpha, depth = torch.zeros(len(o), 3), torch.zeros(len(o)), torch.zeros(len(o))
    idx = hit.nonzero().squeeze(1)
    t, delta = stratified_samples(t0[idx], t1[idx], n_samples, torch.Generator().manual_seed(seed))
    with torch.no_grad():
        for j, r in enumerate(idx.tolist()):
            trans = 1.0
            for i in range(n_samples):
                x = o[r] + t[j, i] * d[r]
                a = 1.0 - math.exp(-field.density_at(x[None])[0].item() * delta[j].item())
                rgb[r] += trans * a * field.albedo_at(x[None])[0]
                alpha[r] += trans * a
                depth[r] += trans * a * t[j, i]
                trans *= 1.0 - a
    depth = torch.where(alpha > 0, depth / alpha.clamp_min(1e-6), torch.zeros_like(depth))
    return rgb, alpha, depth


def test_render_rays_matches_brute_force_reference():
    field = smooth_random_field(1)
    cams = Cameras.from_lists([30.0], [20.0], [2.2])
    o, d = cams.rays(6)
    o, d = o.reshape(-1, 3), d.reshape(-1, 3)
    ref_rgb, ref_alpha, ref_depth = brute_force_render(field, o, d, 16, seed=7)
    out = render_rays(field, o, d, 16, torch.Generator().manual_seed(7), skip_empty=False, early_stop=0.0, min_weight=0.0)
    assert bool((out["alpha"] <= 1.0).all()) and out["alpha"].max() > 0.5
    assert torch.allclose(out["alpha"], ref_alpha, atol=1e-5)
    assert torch.allclose(out["rgb"], ref_rgb, atol=1e-5)
    assert torch.allclose(out["depth"], ref_depth, atol=1e-4)
    # The fast path (skipping, early termination, weight cut-off) gives the same picture.
    with torch.enable_grad():
        fast = render_rays(field, o, d, 16, torch.Generator().manual_seed(7))
    assert torch.allclose(fast["rgb"], ref_rgb, atol=1e-3) and torch.allclose(fast["alpha"], ref_alpha, atol=1e-3)


@pytest.mark.parametrize("sigma0", [0.5, 3.0])
def test_constant_density_box_gives_analytic_transmittance(sigma0):
    field = small_field()
    field.set_density_(lambda x: torch.full(x.shape[:-1], sigma0))
    # Axis-aligned, oblique and corner-clipping rays; chord lengths from the slab test.
    o = torch.tensor([[0.0, 0.0, 2.0], [0.3, -0.2, 2.0], [1.5, 1.2, 1.7], [0.7, 0.7, 2.0]])
    target = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 0.0], [0.74, 0.74, 0.0]])
    d = torch.nn.functional.normalize(target - o, dim=-1)
    t0, t1, hit = ray_box_intersect(o, d, 0.75)
    assert bool(hit.all())
    expected = 1.0 - torch.exp(-sigma0 * (t1 - t0))
    for skip in (False, True):
        out = render_rays(field, o, d, 32, torch.Generator().manual_seed(0), skip_empty=skip)
        assert torch.allclose(out["alpha"], expected, atol=1e-5)
    assert out["alpha"][0].item() == pytest.approx(1.0 - math.exp(-sigma0 * 1.5), abs=1e-5)


# ---------------------------------------------------------------- shading and background


def test_shading_modes_follow_the_toyworld_formula():
    field = small_field(33)
    field.set_density_(sphere_density(0.5, sigma_max=500.0, softness=0.03))
    field.set_albedo_(lambda x: torch.tensor([0.8, 0.4, 0.2]).expand(*x.shape[:-1], 3))
    cams = Cameras.from_lists([0.0], [0.0], [2.3])
    centre = (0, 16, 16)  # the ray through the middle of the sphere, normal ≈ towards the camera
    towards_cam = torch.tensor([[0.0, 0.0, 1.0]])
    side_light = torch.tensor([[1.0, 0.0, 0.0]])
    img = lambda **kw: render(field, cams, 32, **kw)["image"][centre]  # noqa: E731
    with torch.no_grad():
        a = img(shading="albedo")
        lam_front = img(shading="lambertian", light_dirs=towards_cam)
        lam_side = img(shading="lambertian", light_dirs=side_light)
        tex_front = img(shading="textureless", light_dirs=towards_cam)
        tex_side = img(shading="textureless", light_dirs=side_light)
    albedo = torch.tensor([0.8, 0.4, 0.2])
    # The pixel is not exactly at the centre, so n·l is ≈ 1 / ≈ 0 (within a few per cent).
    assert torch.allclose(a, albedo, atol=5e-3)
    assert torch.allclose(lam_front, albedo, atol=0.02)
    assert torch.allclose(lam_side, 0.35 * albedo, atol=0.03)
    assert torch.allclose(tex_front, torch.ones(3), atol=0.02)
    assert torch.allclose(tex_side, torch.full((3,), 0.35), atol=0.03)


def test_background_grey_per_image_behind_empty_space():
    field = small_field()
    field.set_density_(sphere_density(0.3, sigma_max=300.0))
    cams = four_views()
    bg = torch.tensor([0.25, 0.5, 0.75, 1.0])
    with torch.no_grad():
        out = render(field, cams, 16, background=bg)
    corner = out["image"][:, 0, 0]  # the rays miss the sphere
    assert torch.allclose(corner, bg[:, None].expand(4, 3), atol=1e-4)
    assert out["alpha"][:, 0, 0].max() < 1e-4
    assert out["alpha"][:, 8, 8].min() > 0.99
    assert out["image"].shape == (4, 16, 16, 3) and out["depth"].shape == (4, 16, 16)
    # Depth of the centre pixel: distance to the sphere's front, 2.3 − 0.3.
    assert out["depth"][0, 8, 8].item() == pytest.approx(2.0, abs=0.05)


def test_render_is_deterministic_given_the_generator():
    field = smooth_random_field(2)
    cams = four_views()
    with torch.no_grad():
        a = render(field, cams, 8, 16, torch.Generator().manual_seed(5))["image"]
        b = render(field, cams, 8, 16, torch.Generator().manual_seed(5))["image"]
        c = render(field, cams, 8, 16, torch.Generator().manual_seed(6))["image"]
    assert torch.equal(a, b) and not torch.equal(a, c)


# ---------------------------------------------------------------- occupancy skipping


@pytest.mark.parametrize("threshold", [1e-3, 0.02])
def test_occupancy_skips_empty_space_without_changing_the_image_or_gradient(threshold):
    field = VoxelField(VoxelFieldConfig(resolution=33, blob_density=0.0, occupancy_threshold=threshold))
    field.set_density_(sphere_density(0.35, sigma_max=100.0, softness=0.04))
    field.set_albedo_(lambda x: 0.5 + 0.4 * torch.tanh(3 * x))
    cams = four_views()
    light = torch.nn.functional.normalize(cams.positions(), dim=-1)
    outs, grads = [], []
    for fast in (False, True):
        field.zero_grad()
        out = render(
            field, cams, 24, 32, torch.Generator().manual_seed(1), shading="lambertian", light_dirs=light,
            background=0.5, skip_empty=fast, early_stop=1e-4 if fast else 0.0, min_weight=1e-5 if fast else 0.0,
        )
        out["image"].square().sum().backward()
        outs.append(out)
        grads.append((field.density.grad.clone(), field.albedo.grad.clone()))
    naive, fast = outs
    # Skipped cells hold σ < threshold: a ray loses at most 1 − exp(−threshold · 2 · 0.75·√3)
    # of opacity there, far less in practice; early termination and the weight cut-off add < 1e-4.
    tol = max(3e-4, 0.15 * (1.0 - math.exp(-threshold * 1.5 * math.sqrt(3))))
    assert (naive["image"] - fast["image"]).abs().max() < tol
    assert (naive["alpha"] - fast["alpha"]).abs().max() < tol
    assert fast["samples_evaluated"] < (0.35 if threshold > 0.01 else 0.7) * naive["samples_evaluated"]
    assert fast["skipped_fraction"] > (0.65 if threshold > 0.01 else 0.3)
    for g_naive, g_fast in zip(grads[0], grads[1]):
        assert torch.allclose(g_naive, g_fast, atol=20 * tol * g_naive.abs().max().item())


def test_gradient_reaches_only_corners_of_occupied_cells():
    field = small_field(17)
    field.set_density_(sphere_density(0.3, sigma_max=100.0))
    cams = four_views()
    out = render(field, cams, 16, 32, torch.Generator().manual_seed(0))
    out["image"].sum().backward()
    touched = (field.density.grad[0, 0] != 0).float()
    occ = field.occupancy.float()[None, None]
    corners = torch.nn.functional.max_pool3d(torch.nn.functional.pad(occ, (1,) * 6), 2, stride=1)[0, 0]
    assert touched.sum() > 0
    assert bool((touched <= corners).all())
    assert field.albedo.grad.abs().sum() > 0


# ---------------------------------------------------------------- regularisers


def test_orientation_loss_zero_for_outward_normals_and_positive_when_flipped():
    field = VoxelField(VoxelFieldConfig(resolution=33, blob_density=0.0))
    field.set_density_(sphere_density(0.4, sigma_max=1000.0, softness=0.01))
    cams = four_views()
    out = render(field, cams, 24, 64, torch.Generator().manual_seed(0), shading="textureless")
    loss = orientation_loss(out)
    flipped = dict(out)
    flipped["sample_cos"] = -out["sample_cos"]
    flipped["sample_normals"] = -out["sample_normals"]
    loss_flipped = orientation_loss(flipped)
    assert loss_flipped.item() > 0.05
    # Rays that reach the surface see only normals facing them: exactly no penalty there.
    opaque = out["alpha"].view(-1)[out["sample_pixel"]] > 0.99
    per_sample = out["sample_weights"] * out["sample_cos"].clamp_min(0).square()
    assert opaque.sum() > 100 and per_sample[opaque].sum().item() < 1e-6
    # What remains comes from the few grazing rays through the thin edge (past the tangent point).
    assert loss.item() < 5e-3 * loss_flipped.item()
    # The per-sample cosines agree with the returned normals and directions.
    cos = (out["sample_normals"] * out["sample_dirs"]).sum(-1)
    assert torch.allclose(cos, out["sample_cos"], atol=1e-5)
    with pytest.raises(ValueError):
        orientation_loss(render(field, cams, 8, 16, shading="albedo"))


def test_alpha_regularisers_known_values():
    half = torch.full((2, 3, 3), 0.5)
    assert entropy_loss(half).item() == pytest.approx(math.log(2), rel=1e-5)
    assert entropy_loss(torch.ones(4)).item() < 0.01 and entropy_loss(torch.zeros(4)).item() < 0.01
    assert opacity_loss(torch.zeros(5)).item() == pytest.approx(0.1)
    assert opacity_loss(torch.ones(5)).item() == pytest.approx(math.sqrt(1.01))
    field = small_field(5)
    assert density_tv_loss(field).item() == 0.0
    with torch.no_grad():
        field.density[0, 0] = torch.arange(5.0)[None, None, :].expand(5, 5, 5)  # +1 per step along x
    assert density_tv_loss(field).item() == pytest.approx(1.0 / 3.0)


def test_frame_fill_cap_costs_nothing_below_it_and_scales_with_distance_squared():
    # Two 4x4 views, one half covered, one empty: mean fill 0.25 at the reference distance.
    alpha = torch.zeros(2, 4, 4)
    alpha[0, :2] = 1.0
    alpha.requires_grad_(True)
    near = torch.tensor([2.3, 2.3])
    below = frame_fill_excess_loss(alpha, near, max_fill=0.3)
    below.backward()
    assert below.item() == 0.0 and alpha.grad.abs().sum().item() == 0.0  # no erosion below the cap
    assert frame_fill_excess_loss(alpha, near, max_fill=0.2).item() == pytest.approx(0.05)
    # From twice the distance the same image means four times the area: fills 2.0 and 0 -> mean 1.0.
    far = torch.tensor([4.6, 4.6])
    assert frame_fill_excess_loss(alpha, far, max_fill=0.4).item() == pytest.approx(0.6)
