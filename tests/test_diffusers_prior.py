"""The diffusers priors (sd:DIR, if:DIR) on tiny random pipelines saved with save_pretrained: no downloads.

Known answers: the SDS gradient w.r.t. IF's pixels is exactly 2·w(t)(ε̂ − ε)/B recomputed by hand from the
same random draws; for SD it is the VAE encoder's vector-Jacobian product of w(t)(ε̂ − ε) in latent space;
Perp-Neg's perpendicular component and view weights on hand-made cases.
"""

from __future__ import annotations

import json
import shutil

import pytest
import torch

pytest.importorskip("diffusers")
pytest.importorskip("transformers")

from meshfusion.cameras import Cameras  # noqa: E402
from meshfusion.errors import UserError  # noqa: E402

CAMS = Cameras.from_lists([0.0, 90.0, 180.0, 300.0], [10.0, 10.0, 10.0, 70.0], [2.2] * 4)

# Seeded regression values (torch 2.13 CPU, diffusers 0.43, transformers 5.27): the SDS surrogate loss of
# rand(4, 3, 32, 32, seed 1) under the tiny pipelines built with seed 0, generator seed 0, guidance 100.
SD_LOSS = 1538.4989
IF_LOSS = 316374.03


@pytest.fixture(scope="module")
def sd_dir(tmp_path_factory):
    from tiny_pipelines import build_tiny_sd

    return build_tiny_sd(tmp_path_factory.mktemp("tiny") / "sd")


@pytest.fixture(scope="module")
def if_dir(tmp_path_factory):
    from tiny_pipelines import build_tiny_if

    return build_tiny_if(tmp_path_factory.mktemp("tiny") / "if")


@pytest.fixture(scope="module")
def sd_prior(sd_dir):
    from meshfusion.priors import load_prior

    return load_prior(f"sd:{sd_dir}")


@pytest.fixture(scope="module")
def if_prior(if_dir):
    from meshfusion.priors import load_prior

    return load_prior(f"if:{if_dir}")


def images(requires_grad: bool = True) -> torch.Tensor:
    return torch.rand(4, 3, 32, 32, generator=torch.Generator().manual_seed(1)).requires_grad_(requires_grad)  # [B, 3, H, W]


def hand_sds_grad(prior, x, cond, gen, guidance, t_range=(0.02, 0.98)):
    """w(t)(ε̂ − ε) recomputed from the same draws as prior.sds (t, then ε) with one plain CFG UNet call."""
    b, n = x.shape[0], prior.num_train_timesteps
    t = torch.randint(int(t_range[0] * n), int(t_range[1] * n), (b,), generator=gen)
    noise = torch.randn(x.shape, generator=gen)
    a = prior.alphas_cumprod[t].view(-1, 1, 1, 1)
    x_t = a.sqrt() * x.detach() + (1 - a).sqrt() * noise
    tc = cond.data
    with torch.no_grad():
        out = prior.unet(torch.cat([x_t, x_t]), torch.cat([t, t]), encoder_hidden_states=torch.cat([tc.embeddings[:, 0], tc.uncond])).sample
    eps_c, eps_u = out[:, : x.shape[1]].chunk(2)
    return (1 - a) * (eps_u + guidance * (eps_c - eps_u) - noise)


# --- SDS ----------------------------------------------------------------------------------------------------------


def test_sd_loads_through_the_prior_name_and_gives_a_finite_seeded_gradient(sd_prior):
    assert sd_prior.name.startswith("sd:") and sd_prior.uses_camera is False
    assert sd_prior.resolution == 64  # 8×8 latents × VAE factor 8 (SD 2.1-base: 64 × 8 = 512)
    cond = sd_prior.condition("a red chair", CAMS)
    x = images()
    out = sd_prior.sds(x, cond, guidance_scale=100.0, generator=torch.Generator().manual_seed(0))
    out.loss.backward()
    assert x.grad.shape == (4, 3, 32, 32) and torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0
    assert out.t.shape == (4,) and out.grad_norm.shape == (4,)
    assert float(out.loss.detach()) == pytest.approx(SD_LOSS, rel=1e-4)


def test_sd_gradient_is_the_vae_vjp_of_the_latent_sds_gradient(sd_prior):
    cond = sd_prior.condition("a chair", CAMS, view_prompts=False)
    x = images()
    gen = torch.Generator().manual_seed(3)
    out = sd_prior.sds(x, cond, guidance_scale=7.5, generator=gen)
    out.loss.backward()
    # Replay the draws: posterior sample, then t, then ε.
    x2 = images()
    gen = torch.Generator().manual_seed(3)
    z = sd_prior._to_model_space(x2, gen)  # [B, 4, 8, 8]
    g = hand_sds_grad(sd_prior, z, cond, gen, 7.5)
    (expected,) = torch.autograd.grad(z, x2, g / 4)
    torch.testing.assert_close(x.grad, expected, rtol=1e-4, atol=1e-6)


def test_if_pixel_gradient_equals_the_hand_computed_sds_gradient(if_prior):
    assert if_prior.resolution == 32 and if_prior.vae is None  # tiny IF: 32 px (IF-I: 64)
    cond = if_prior.condition("a red chair", CAMS)
    x = images()
    out = if_prior.sds(x, cond, guidance_scale=100.0, generator=torch.Generator().manual_seed(0))
    out.loss.backward()
    assert float(out.loss.detach()) == pytest.approx(IF_LOSS, rel=1e-4)
    g = hand_sds_grad(if_prior, images(False) * 2 - 1, cond, torch.Generator().manual_seed(0), 100.0)
    torch.testing.assert_close(x.grad, 2 * g / 4, rtol=1e-4, atol=1e-6)  # x = 2·image − 1, loss averaged over B
    torch.testing.assert_close(out.grad_norm, g.flatten(1).norm(dim=1), rtol=1e-4, atol=1e-6)


def test_renders_of_another_size_are_resized_and_nan_is_refused(if_prior):
    from meshfusion.priors.base import PriorInputError

    cond = if_prior.condition("a chair", Cameras.from_lists([0, 90], [10, 10], [2.2, 2.2]))
    x = torch.rand(2, 3, 48, 48, requires_grad=True)
    if_prior.sds(x, cond, generator=torch.Generator().manual_seed(0)).loss.backward()
    assert x.grad.shape == (2, 3, 48, 48) and torch.isfinite(x.grad).all()
    bad = torch.rand(2, 3, 32, 32)
    bad[0, 0, 0, 0] = float("nan")
    with pytest.raises(PriorInputError):
        if_prior.sds(bad, cond)


def test_grad_clip_bounds_each_images_gradient_norm(if_prior):
    cond = if_prior.condition("a chair", CAMS)
    free = if_prior.sds(images(False), cond, generator=torch.Generator().manual_seed(0))
    clip = float(free.grad_norm.min()) / 2
    x = images()
    clipped = if_prior.sds(x, cond, grad_clip=clip, generator=torch.Generator().manual_seed(0))
    clipped.loss.backward()
    torch.testing.assert_close(clipped.grad_norm, torch.full((4,), clip), rtol=1e-5, atol=1e-5)
    torch.testing.assert_close((x.grad * 4 / 2).flatten(1).norm(dim=1), torch.full((4,), clip), rtol=1e-4, atol=1e-4)


def test_attention_slicing_gives_the_same_gradient(sd_dir, sd_prior):
    from meshfusion.priors.diffusers_prior import load_diffusers_prior

    sliced = load_diffusers_prior("sd", str(sd_dir), attention_slicing=True)
    assert any("Sliced" in type(p).__name__ for p in sliced.unet.attn_processors.values())
    cond = sd_prior.condition("a chair", CAMS)
    a = sd_prior.sds(images(False), cond, generator=torch.Generator().manual_seed(5)).loss
    b = sliced.sds(images(False), cond, generator=torch.Generator().manual_seed(5)).loss
    assert float(a) == pytest.approx(float(b), rel=1e-5)


# --- conditioning ---------------------------------------------------------------------------------------------------


def test_view_prompts_and_the_embedding_cache(sd_prior):
    calls = []
    handle = sd_prior.text_encoder.register_forward_hook(lambda m, i, o: calls.append(i[0].shape[0]))
    try:
        sd_prior._embedding_cache.clear()
        cond = sd_prior.condition("a wooden chair", CAMS)
        assert cond.prompts == ["a wooden chair, front view", "a wooden chair, side view", "a wooden chair, back view",
                                "a wooden chair, overhead view"]
        sd_prior.condition("a wooden chair", CAMS)  # all cached: no new encoder call
        plain = sd_prior.condition("a wooden chair", CAMS, view_prompts=False)
    finally:
        handle.remove()
    assert plain.prompts == ["a wooden chair"] * 4
    assert calls == [1, 4, 1]  # "" (negative), the four view prompts, then the plain prompt: each encoded once
    e = cond.data.embeddings  # [B, 1, L, D]
    assert e.shape == (4, 1, 16, 16) and not torch.allclose(e[0], e[2])
    torch.testing.assert_close(plain.data.embeddings[0, 0], sd_prior._embedding_cache["a wooden chair"])


def test_negative_prompt_replaces_the_unconditional_embedding(sd_dir, sd_prior):
    from meshfusion.priors.diffusers_prior import load_diffusers_prior

    neg = load_diffusers_prior("sd", str(sd_dir), negative_prompt="blurry, low quality")
    c0, c1 = sd_prior.condition("a chair", CAMS), neg.condition("a chair", CAMS)
    torch.testing.assert_close(c0.data.embeddings, c1.data.embeddings)
    assert not torch.allclose(c0.data.uncond, c1.data.uncond)
    a = sd_prior.sds(images(False), c0, generator=torch.Generator().manual_seed(0)).loss
    b = neg.sds(images(False), c1, generator=torch.Generator().manual_seed(0)).loss
    assert float(a) != pytest.approx(float(b), rel=1e-3)


def test_validate_is_open_vocabulary_with_length_checks(sd_prior):
    sd_prior.validate("a DSLR photo of a corgi wearing a top hat")
    for bad in ("", "   ", "x" * 501):
        with pytest.raises(UserError):
            sd_prior.validate(bad)


# --- Perp-Neg ---------------------------------------------------------------------------------------------------------


def test_perpendicular_component_on_hand_made_vectors():
    from meshfusion.priors.diffusers_prior import perpendicular_component

    x = torch.tensor([[1.0, 1.0], [2.0, 0.0], [0.0, 3.0]])
    y = torch.tensor([[1.0, 0.0], [4.0, 0.0], [1.0, 1.0]])
    torch.testing.assert_close(perpendicular_component(x, y), torch.tensor([[0.0, 1.0], [0.0, 0.0], [-1.5, 1.5]]))


def test_perp_neg_view_weights():
    from meshfusion.priors.diffusers_prior import perp_neg_weights

    assert perp_neg_weights(0.0) == ("front", "side", 1.0, ("front", "side"), (0.0, -2.0))
    # Side view, from either region (the two formulas meet there): positive = side, negative = front.
    assert perp_neg_weights(-90.0) == ("side", "back", 1.0, ("front", "side"), (-2.0, 0.0))
    a, b, r, _, w = perp_neg_weights(89.999)
    assert (a, b) == ("front", "side") and r == pytest.approx(0.0, abs=1e-4) and w == pytest.approx((-2.0, 0.0), abs=1e-3)
    assert perp_neg_weights(180.0) == ("side", "back", 0.0, ("front", "side"), (-2.0, -1.0))
    a, b, r, _, (wf, ws) = perp_neg_weights(45.0)  # halfway front -> side: both negatives, decayed
    assert (a, b, r) == ("front", "side", 0.5)
    assert wf == pytest.approx(-2.0 * torch.exp(torch.tensor(-1.0)).item()) and ws == pytest.approx(-2.0 * torch.exp(torch.tensor(-5.0)).item())


def test_perp_neg_batches_three_prompts_and_reduces_to_cfg_without_negatives(if_dir):
    from meshfusion.priors.diffusers_prior import load_diffusers_prior

    prior = load_diffusers_prior("if", str(if_dir), perp_neg=True)
    front = Cameras.from_lists([0.0, 10.0], [10.0, 10.0], [2.2, 2.2])  # r > 0.8: front weight 0
    cond = prior.condition("a chair", front)
    assert cond.data.embeddings.shape == (2, 3, 16, 16) and cond.data.weights[:, 0].tolist() == [1.0, 1.0]
    x = images()[:2].detach().requires_grad_(True)
    out = prior.sds(x, cond, generator=torch.Generator().manual_seed(0))
    out.loss.backward()
    assert torch.isfinite(x.grad).all()
    # With every negative weight zeroed, Perp-Neg is plain CFG on the interpolated positive embedding.
    cond.data.weights[:, 1:] = 0.0
    perp = prior.sds(images(False)[:2], cond, generator=torch.Generator().manual_seed(0)).loss
    cond.data.embeddings = cond.data.embeddings[:, :1]
    cond.data.weights = cond.data.weights[:, :1]
    cfg = prior.sds(images(False)[:2], cond, generator=torch.Generator().manual_seed(0)).loss
    assert float(perp) == pytest.approx(float(cfg), rel=1e-5)
    assert float(out.loss.detach()) != pytest.approx(float(cfg), rel=1e-3)  # the side negative (weight −2·e^{−…}) acts


# --- folders and installation -------------------------------------------------------------------------------------------


def _one_line_error(prior_name: str) -> str:
    from meshfusion.priors import validate_prompt

    with pytest.raises(UserError) as e:
        validate_prompt(prior_name, "a chair")
    assert "\n" not in str(e.value)
    return str(e.value)


def test_incomplete_folders_name_what_is_missing(sd_dir, if_dir, tmp_path):
    assert "no such folder" in _one_line_error(f"sd:{tmp_path / 'nope'}")
    assert "model_index.json" in _one_line_error(f"sd:{tmp_path}")
    broken = shutil.copytree(sd_dir, tmp_path / "sd")
    (broken / "unet/diffusion_pytorch_model.safetensors").unlink()
    assert "missing unet/diffusion_pytorch_model.safetensors" in _one_line_error(f"sd:{broken}")
    (broken / "unet/diffusion_pytorch_model.bin").write_bytes(b"pickle")
    msg = _one_line_error(f"sd:{broken}")
    assert "diffusion_pytorch_model.bin" in msg and "safetensors weights only" in msg
    shutil.rmtree(broken / "tokenizer")
    shutil.copy(sd_dir / "unet/diffusion_pytorch_model.safetensors", broken / "unet/")
    assert "missing tokenizer/vocab.json" in _one_line_error(f"sd:{broken}")
    # A sharded text encoder whose index names a shard that is not there.
    t5 = shutil.copytree(if_dir, tmp_path / "if")
    (t5 / "text_encoder/model.safetensors").rename(t5 / "text_encoder/model-00001-of-00002.safetensors")
    (t5 / "text_encoder/model.safetensors.index.json").write_text(json.dumps(
        {"weight_map": {"a": "model-00001-of-00002.safetensors", "b": "model-00002-of-00002.safetensors"}}))
    assert "missing text_encoder/model-00002-of-00002.safetensors" in _one_line_error(f"if:{t5}")
    # The wrong kind for the folder.
    assert f"use --prior if:{if_dir}" in _one_line_error(f"sd:{if_dir}")
    assert f"use --prior sd:{sd_dir}" in _one_line_error(f"if:{sd_dir}")


def test_fp16_variant_only_folder_loads(sd_dir, tmp_path):
    from meshfusion.priors.diffusers_prior import load_diffusers_prior

    from safetensors.torch import load_file, save_file

    d = shutil.copytree(sd_dir, tmp_path / "sd16")
    full = d / "unet/diffusion_pytorch_model.safetensors"
    half = {k: v.half() for k, v in load_file(full).items()}  # a real fp16 file: the only UNet weights there
    save_file(half, d / "unet/diffusion_pytorch_model.fp16.safetensors")
    full.unlink()
    prior = load_diffusers_prior("sd", str(d))
    assert prior.unet.dtype == torch.float32  # fp32 on CPU whatever the stored variant
    loaded = prior.unet.state_dict()
    for k, v in half.items():
        assert loaded[k].dtype == torch.float32 and torch.equal(loaded[k], v.float()), k


def test_without_diffusers_the_message_says_what_to_install(sd_dir, monkeypatch):
    import importlib.util

    from meshfusion.priors import load_prior

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name in ("diffusers", "transformers") else real(name, *a))
    assert 'pip install -e ".[diffusers]"' in _one_line_error(f"sd:{sd_dir}")
    with pytest.raises(UserError, match=r"pip install -e \"\.\[diffusers\]\""):
        load_prior(f"if:{sd_dir}")


def test_cpu_refuses_half_precision_and_offload(sd_dir):
    from meshfusion.priors.diffusers_prior import load_diffusers_prior

    with pytest.raises(UserError, match="fp32"):
        load_diffusers_prior("sd", str(sd_dir), dtype="fp16")
    with pytest.raises(UserError, match="cuda"):
        load_diffusers_prior("sd", str(sd_dir), cpu_offload=True)


# --- the command line -------------------------------------------------------------------------------------------------


@pytest.fixture
def cli_in_process(monkeypatch, tmp_path, capsys):
    """``meshfusion ARGS`` inside this process with the real stages (the diffusers import is paid once)."""
    from meshfusion import cli

    monkeypatch.delenv("MESHFUSION_TEST_STAGE_MODULES", raising=False)
    monkeypatch.chdir(tmp_path)

    def call(*argv: str) -> tuple[int, str]:
        capsys.readouterr()
        code = cli.main(list(argv))
        return code, capsys.readouterr().err

    return call


SMALL = ("--set", "stage1.steps=3", "--set", "stage1.grid_res_start=9", "--set", "stage1.grid_res=17",
         "--set", "stage2.steps=2", "--set", "stage2.tet_res=8", "--set", "threads=1")


@pytest.mark.parametrize("kind", ["sd", "if"])
def test_three_stage_run_through_the_cli(kind, request, cli_in_process, tmp_path):
    folder = request.getfixturevalue(f"{kind}_dir")
    stage_list = "1,2,3"
    code, err = cli_in_process("run", "a chair", "--prior", f"{kind}:{folder}", "--stages", stage_list, *SMALL, "--out", "run")
    assert code == 0, err
    run = tmp_path / "run"
    record = json.loads((run / "run.json").read_text())
    assert record["config"]["prior"] == f"{kind}:{folder}"
    for n in stage_list.split(","):
        assert record["stages"][f"stage{n}"]["status"] == "done"
    assert (run / "mesh.glb").stat().st_size > 0


def test_cli_with_an_incomplete_folder_creates_nothing(cli_in_process, tmp_path):
    code, err = cli_in_process("run", "a chair", "--prior", f"sd:{tmp_path / 'missing'}", "--out", "run")
    assert code == 2 and err.count("\n") == 1 and "no such folder" in err
    assert not (tmp_path / "run").exists()
