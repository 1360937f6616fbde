"""The toy prior: text encoder slots, weight loading and its errors, SDS shape / finiteness / direction."""

import numpy as np
import pytest
import torch

from meshfusion.cameras import Cameras, light_directions, sample_cameras
from meshfusion.errors import UserError
from meshfusion.priors.base import PriorInputError
from meshfusion.priors.toy import DEFAULT_WEIGHTS, ToyPrior, load_toy_model
from meshfusion.priors.toy_model import LEGACY_UNET_CONFIG, ToyDiffusionModel, prompt_tokens
from meshfusion.priors.training import export_weights
from meshfusion.toyworld.world import ToyPrompt


@pytest.fixture(scope="module")
def random_weights(tmp_path_factory):
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("prior") / "toy_prior.safetensors"
    export_weights(ToyDiffusionModel(), path, {"test": True})
    return path


def test_prompt_tokens_slots_and_unconditional():
    t = prompt_tokens([ToyPrompt("cube", "red", "white", "front"), ToyPrompt("torus"), None])
    assert t.tolist() == [[1, 1, 7, 1], [5, 0, 0, 0], [0, 0, 0, 0]]


def test_loading_missing_and_corrupt_weights_is_a_clear_error(tmp_path, random_weights):
    with pytest.raises(UserError, match="missing"):
        load_toy_model(tmp_path / "nope.safetensors")
    bad = tmp_path / "bad.safetensors"
    data = bytearray(random_weights.read_bytes())
    data[len(data) // 2] ^= 0xFF
    bad.write_bytes(bytes(data))
    with pytest.raises(UserError, match="corrupt"):
        load_toy_model(bad)
    truncated = tmp_path / "trunc.safetensors"
    truncated.write_bytes(random_weights.read_bytes()[:1000])
    with pytest.raises(UserError, match="corrupt"):
        load_toy_model(truncated)


def test_sds_shape_finiteness_and_gradient_only_on_images(random_weights):
    prior = ToyPrior(weights=random_weights)
    cams = sample_cameras(3, torch.Generator().manual_seed(0))
    cond = prior.condition("a red cube", cams)
    assert len(cond.prompts) == 3 and all(p.startswith("a red cube, ") for p in cond.prompts)
    images = torch.rand(3, 3, 64, 64, requires_grad=True)
    out = prior.sds(images, cond, generator=torch.Generator().manual_seed(0))
    out.loss.backward()
    assert images.grad.shape == images.shape and torch.isfinite(images.grad).all()
    assert images.grad.abs().sum() > 0
    assert not any(p.requires_grad for p in prior.model.parameters())  # the prior stays frozen
    assert all(p.grad is None for p in prior.model.parameters())


def test_sds_clip_bounds_the_gradient_norm(random_weights):
    """The clip scales each image's gradient itself (not only the reported norm) by clip / its norm."""
    prior = ToyPrior(weights=random_weights)
    cams = sample_cameras(2, torch.Generator().manual_seed(0))
    cond = prior.condition("a blue sphere", cams)
    base = torch.rand(2, 3, 32, 32, generator=torch.Generator().manual_seed(2))
    x_free, x_clip = base.clone().requires_grad_(True), base.clone().requires_grad_(True)
    free = prior.sds(x_free, cond, guidance_scale=50, generator=torch.Generator().manual_seed(1))
    free.loss.backward()
    clip = float(free.grad_norm.min()) / 2
    clipped = prior.sds(x_clip, cond, guidance_scale=50, grad_clip=clip, generator=torch.Generator().manual_seed(1))
    clipped.loss.backward()
    torch.testing.assert_close(clipped.grad_norm, torch.full((2,), clip), rtol=1e-5, atol=1e-6)
    scale = (clip / free.grad_norm).view(2, 1, 1, 1)  # < 1 for both images: both are clipped
    assert (scale < 0.51).all()
    torch.testing.assert_close(x_clip.grad, x_free.grad * scale, rtol=1e-4, atol=1e-7)


def test_view_prompts_off_gives_the_plain_prompt(random_weights):
    prior = ToyPrior(weights=random_weights)
    cams = Cameras.from_lists([0, 180], [0, 0], [2.3, 2.3])
    assert prior.condition("a red cube", cams, view_prompts=False).prompts == ["a red cube", "a red cube"]
    assert prior.condition("a red cube", cams).prompts == ["a red cube, front view", "a red cube, back view"]


def test_body_prompt_drops_only_the_mark(random_weights):
    prior = ToyPrior(weights=random_weights)
    assert prior.body_prompt("A White Box with a violet front!") == "a white cube"
    assert prior.body_prompt("a blue sphere with a yellow front, back view") == "a blue sphere, back view"
    assert prior.body_prompt("a green torus") == "a green torus"


def test_frozen_graph_predicts_the_same_noise_as_the_eager_network(random_weights):
    prior = ToyPrior(weights=random_weights)
    g = torch.Generator().manual_seed(3)
    tokens = torch.tensor([[1, 2, 0, 1], [0, 0, 0, 0]])
    for _ in range(2):  # the second call reuses the traced graph with new values
        x, t, cam = torch.randn(2, 3, 32, 32, generator=g), torch.randint(0, 1000, (2,), generator=g), torch.randn(2, 6, generator=g)
        with torch.no_grad():
            eager = prior.model(x, t, tokens, cam)
        assert torch.allclose(prior.predict_noise(x, t, tokens, cam), eager, atol=1e-5)
    assert len(prior._frozen) == 1
    x3 = torch.randn(3, 3, 32, 32, generator=g)  # another batch size gets its own graph
    assert prior.predict_noise(x3, t[:1].repeat(3), tokens[:1].repeat(3, 1), cam[:1].repeat(3, 1)).shape == (3, 3, 32, 32)
    assert len(prior._frozen) == 2


def test_legacy_weights_without_architecture_load_as_the_first_network(tmp_path):
    from meshfusion.checkpoint import save_checkpoint

    legacy = ToyDiffusionModel(LEGACY_UNET_CONFIG, patch=1, text_in_time_embedding=False)
    path = tmp_path / "legacy.safetensors"
    save_checkpoint(path, dict(legacy.state_dict()), {"kind": "meshfusion-toy-prior", "unet_config": LEGACY_UNET_CONFIG})
    loaded = load_toy_model(path)
    assert (loaded.patch, loaded.text_in_time_embedding) == (1, False)
    x, t, tok, cam = torch.randn(1, 3, 32, 32), torch.tensor([10]), torch.tensor([[1, 1, 0, 0]]), torch.zeros(1, 6)
    with torch.no_grad():
        assert torch.allclose(loaded(x, t, tok, cam), legacy.eval()(x, t, tok, cam), atol=1e-6)


def test_ray_map_is_the_cameras_rays_and_zero_for_a_dropped_camera():
    from meshfusion.priors.toy_model import camera_features, camera_ray_map

    cams = Cameras.from_lists([0.0, 37.0, 200.0, 300.0], [0.0, 20.0, -10.0, 79.0], [2.0, 2.3, 2.6, 2.1])
    _, dirs = cams.rays(8)  # [B, H, W, 3]
    rays = camera_ray_map(camera_features(cams.azimuth_deg, cams.elevation_deg, cams.distance), 8)  # [B, 3, H, W]
    assert torch.allclose(rays.permute(0, 2, 3, 1), dirs, atol=1e-6)
    assert torch.allclose(rays[0, :, 3:5, 3:5], torch.tensor([0.0, 0.0, -1.0]).view(3, 1, 1), atol=0.2)  # front camera looks down −z
    dropped = camera_ray_map(torch.zeros(2, 6), 8)
    assert torch.isfinite(dropped).all() and (dropped == 0).all()


def test_ray_map_copy_predicts_the_same_and_round_trips(tmp_path):
    from meshfusion.priors.toy_model import with_ray_map

    torch.manual_seed(0)
    plain = ToyDiffusionModel().eval()
    rays = with_ray_map(plain).eval()
    assert rays.ray_map and rays.unet.conv_in.in_channels == 2 * plain.unet.conv_in.in_channels
    g = torch.Generator().manual_seed(1)
    x, t, tok, cam = torch.randn(2, 3, 32, 32, generator=g), torch.tensor([10, 700]), torch.tensor([[1, 2, 0, 1], [0, 0, 0, 0]]), torch.randn(2, 6, generator=g)
    with torch.no_grad():
        assert torch.allclose(rays(x, t, tok, cam), plain(x, t, tok, cam), atol=1e-6)
        rays.unet.conv_in.weight[:, plain.unet.conv_in.in_channels :].normal_()  # once the ray weights are trained, the rays matter
        assert not torch.allclose(rays(x, t, tok, cam), plain(x, t, tok, cam), atol=1e-3)
    path = tmp_path / "rays.safetensors"
    export_weights(rays, path, {"test": True})
    loaded = load_toy_model(path)
    assert loaded.ray_map
    with torch.no_grad():
        assert torch.allclose(loaded(x, t, tok, cam), rays(x, t, tok, cam), atol=1e-6)


def test_a_prior_that_predicts_nan_is_a_clear_error_not_a_zero_gradient(random_weights, monkeypatch):
    from meshfusion.priors.base import PriorOutputError

    prior = ToyPrior(weights=random_weights)
    monkeypatch.setattr(prior, "predict_noise", lambda x_t, t, tokens, cam: torch.full_like(x_t, float("nan")))
    cams = sample_cameras(1, torch.Generator().manual_seed(0))
    with pytest.raises(PriorOutputError, match="NaN or inf noise"):
        prior.sds(torch.rand(1, 3, 32, 32), prior.condition("a red cube", cams))
    assert issubclass(PriorOutputError, UserError)  # the CLI prints it as one line


def test_nan_images_are_a_clear_error(random_weights):
    prior = ToyPrior(weights=random_weights)
    cams = sample_cameras(1, torch.Generator().manual_seed(0))
    images = torch.rand(1, 3, 32, 32)
    images[0, 0, 0, 0] = float("nan")
    with pytest.raises(PriorInputError, match="NaN"):
        prior.sds(images, prior.condition("a red cube", cams))


@pytest.mark.skipif(not DEFAULT_WEIGHTS.exists(), reason="the shipped prior weights are not built in this checkout")
def test_sds_points_towards_the_prompts_object():
    """On renders of the prompt's object perturbed by noise, −SDS gradient correlates with (clean − perturbed)."""
    from meshfusion.toyworld.renderer import ToyRenderer

    torch.manual_seed(0)
    prior = ToyPrior()
    g = torch.Generator().manual_seed(0)
    cams = sample_cameras(16, g)
    clean = ToyRenderer(32, max_batch=16).render([("cube", "red", None)] * 16, cams, light_directions(cams, g).numpy(), np.full(16, 0.6))
    clean = torch.from_numpy(clean[..., :3]).permute(0, 3, 1, 2)
    perturbed = (clean + 0.15 * torch.randn(clean.shape, generator=g)).clamp(0, 1).requires_grad_(True)
    cond = prior.condition("a red cube", cams)
    total = torch.zeros_like(perturbed)
    for _ in range(4):  # average over t and ε draws
        perturbed.grad = None
        prior.sds(perturbed, cond, t_range=(0.05, 0.5), guidance_scale=7.5, generator=g).loss.backward()
        total += perturbed.grad
    cos = torch.nn.functional.cosine_similarity((-total).flatten(1), (clean - perturbed.detach()).flatten(1), dim=1)
    assert cos.mean() > 0.1


def test_loss_weights_plain_and_v_weighted():
    """eps: all ones. v: 1/ᾱ_t (so the clean-image error counts as v-prediction's loss does), capped at
    V_WEIGHT_MAX where ᾱ → 0, normalised to mean 1, so the learning rate means the same."""
    from meshfusion.priors.toy_model import make_scheduler
    from meshfusion.priors.training import V_WEIGHT_MAX, loss_weights

    ac = make_scheduler().alphas_cumprod.float()
    assert torch.equal(loss_weights(ac, "eps"), torch.ones(1000))
    w = loss_weights(ac, "v")
    assert w.shape == (1000,) and abs(float(w.mean()) - 1.0) < 1e-5
    assert (w[1:] >= w[:-1] - 1e-6).all()  # more weight as the noise grows
    torch.testing.assert_close(w[:500] / w[0], ac[0] / ac[:500])  # 1/ᾱ below the cap
    assert float(w[-1] / w[0]) == pytest.approx(V_WEIGHT_MAX * float(ac[0]), rel=1e-5)  # the cap
    assert int((w == w.max()).sum()) > 100  # the steps where ᾱ < 1/V_WEIGHT_MAX share it
    with pytest.raises(ValueError, match="choose one of eps, v"):
        loss_weights(ac, "snr")


def test_a_v_weighted_training_step_runs_and_its_card_says_so(tmp_path):
    """One step of `meshfusion prior train --loss-weighting v` (a budget of a few milliseconds): the
    weights load as a prior and the card records the weighting and the command that repeats it, threads included."""
    import json

    from meshfusion.priors.training import train_prior

    before = torch.get_num_threads()
    try:
        weights = train_prior(tmp_path / "run", minutes=0.0001, loss_weighting="v", threads=2)
    finally:
        torch.set_num_threads(before)  # train_prior sets the process's thread count
    card = json.loads(weights.with_suffix(".json").read_text())
    assert card["loss_weighting"] == "v" and "--loss-weighting v" in card["command"] and card["steps"] >= 1
    assert card["command"].endswith(" --threads 2") and card["threads"] == 2  # the speed, so the steps, depends on it
    model = load_toy_model(weights)
    x = torch.zeros(1, 3, 32, 32)
    assert torch.isfinite(model(x, torch.tensor([500]), prompt_tokens([ToyPrompt("cube", "red")]), torch.zeros(1, 6))).all()


def test_camera_harmonics_known_values_and_a_dropped_camera():
    from meshfusion.priors.toy_model import camera_features, camera_harmonics

    cam = camera_features(torch.tensor([90.0, 0.0]), torch.tensor([15.0, 15.0]), torch.tensor([2.3, 2.3]))
    cam[1] = 0.0  # the second camera dropped (classifier-free guidance)
    h = camera_harmonics(cam, 4)  # sin 2φ, sin 3φ, sin 4φ, cos 2φ, cos 3φ, cos 4φ
    torch.testing.assert_close(h[0], torch.tensor([0.0, -1.0, 0.0, -1.0, 0.0, 1.0]), atol=1e-6, rtol=0)
    assert torch.equal(h[1], torch.zeros(6))


def test_harmonics_copy_predicts_the_same_and_round_trips(tmp_path, random_weights):
    from meshfusion.priors.toy_model import camera_features, with_harmonics

    model = load_toy_model(random_weights)
    torch.manual_seed(1)
    with torch.no_grad():  # a random prior's camera weights are not zero, so the new ones would show
        model.unet.class_embedding.linear_1.weight.mul_(3.0)
    wide = with_harmonics(model, 4)
    x, t = torch.randn(2, 3, 32, 32), torch.tensor([100, 900])
    tokens = prompt_tokens([ToyPrompt("cube", "red", "white"), ToyPrompt("torus")])
    cam = camera_features(torch.tensor([30.0, 200.0]), torch.tensor([10.0, 60.0]), torch.tensor([2.2, 2.5]))
    with torch.no_grad():
        torch.testing.assert_close(wide(x, t, tokens, cam), model(x, t, tokens, cam), atol=1e-5, rtol=1e-4)
        wide.unet.class_embedding.linear_1.weight[:, -6:] = 1.0  # once trained, the harmonics change the prediction
        assert (wide(x, t, tokens, cam) - model(x, t, tokens, cam)).abs().max() > 1e-3
    path = tmp_path / "wide.safetensors"
    export_weights(wide, path, {"test": True})
    loaded = load_toy_model(path)
    assert loaded.harmonics == 4
    with torch.no_grad():
        torch.testing.assert_close(loaded(x, t, tokens, cam), wide(x, t, tokens, cam))
    with pytest.raises(ValueError, match="already has camera harmonics"):
        with_harmonics(wide, 3)


def test_a_training_step_warms_up_the_learning_rate_and_moves_the_ema_by_its_decay():
    """training_step at step 0: AdamW runs at LR / WARMUP_STEPS, the weights move, and the EMA is
    0.1 · itself + 0.9 · the new weights (its decay min(0.999, (1 + step) / (10 + step)) at step 0)."""
    import copy

    from meshfusion.priors.toy_model import ToyDiffusionModel, make_scheduler
    from meshfusion.priors.training import LR, WARMUP_STEPS, loss_weights, training_step

    torch.manual_seed(0)
    model = ToyDiffusionModel()
    start = copy.deepcopy(model)
    ema = copy.deepcopy(model).requires_grad_(False)
    opt = torch.optim.AdamW(model.parameters(), lr=LR, weight_decay=0.0)
    ac = make_scheduler().alphas_cumprod
    g = torch.Generator().manual_seed(1)
    x = torch.rand(2, 3, 32, 32, generator=g) * 2 - 1
    loss = training_step(model, ema, opt, x, prompt_tokens([ToyPrompt("cube", "red"), None]), torch.zeros(2, 6),
                         torch.tensor([100, 900]), torch.randn(x.shape, generator=g), ac, loss_weights(ac, "eps"), "eps", step=0)
    assert loss.ndim == 0 and torch.isfinite(loss) and not loss.requires_grad
    assert opt.param_groups[0]["lr"] == pytest.approx(LR / WARMUP_STEPS)
    moved = [(p - q).abs().max().item() for p, q in zip(model.parameters(), start.parameters())]
    assert max(moved) == pytest.approx(LR / WARMUP_STEPS, rel=0.1)  # Adam's first step moves an entry by the lr (float32 rounding aside)
    for e, p, q in zip(ema.parameters(), model.parameters(), start.parameters()):
        assert torch.allclose(e, 0.1 * q + 0.9 * p, atol=1e-7)
