"""Stage 1 through the real runner: run-folder contract, NaN recovery, determinism (a few dozen steps)."""

import json

import numpy as np
import pytest
import torch
from prior_fixture import prior_env  # noqa: F401  (fixture)


def run(tmp_path, prior_env, *extra, out="run"):
    from conftest import run_cli

    return run_cli("run", "a red cube", "--stages", "1", "--out", out, "--set", "stage1.steps=12",
                   "--set", "stage1.checkpoint_every=5", "--set", "stage1.grid_res_start=9", "--set", "stage1.grid_res=17",
                   *extra, cwd=tmp_path, stages="", **prior_env)


def test_stage1_writes_its_artifact(tmp_path, prior_env):
    r = run(tmp_path, prior_env)
    assert r.returncode == 0, r.stderr
    d = tmp_path / "run"
    for name in ("stage1/field.safetensors", "stage1/mesh.glb", "stage1/preview.png", "stage1/turntable.gif", "stage1/stats.json", "mesh.glb", "mesh.obj", "mesh.ply"):
        assert (d / name).exists(), name
    stats = json.loads((d / "stage1/stats.json").read_text())
    assert stats["faces"] > 0 and 0 < stats["field_parameters_in_use"] <= stats["field_parameters"]
    assert 0.0 <= stats["samples_skipped_mean"] < 1.0
    record = json.loads((d / "run.json").read_text())
    assert record["stages"]["stage1"]["status"] == "done"

    from meshfusion.fields.artifact import load_field

    field, meta = load_field(d / "stage1/field.safetensors")
    assert field.resolution == 17 and meta["level"] > 0


def test_stage1_recovers_from_an_injected_nan(tmp_path, prior_env):
    r = run(tmp_path, prior_env, "--set", "stage1.inject_nan_at=6")
    assert r.returncode == 0, r.stderr
    log = (tmp_path / "run" / "log.txt").read_text()
    assert "NaN/inf at step 6" in log and "learning rate halved" in log
    import trimesh

    m = trimesh.load(tmp_path / "run" / "mesh.ply")
    assert np.isfinite(m.vertices).all() and len(m.faces) > 0


def test_stage1_is_deterministic(tmp_path, prior_env):
    assert run(tmp_path, prior_env, out="a").returncode == 0
    assert run(tmp_path, prior_env, out="b").returncode == 0
    from meshfusion.checkpoint import load_checkpoint

    ta, _ = load_checkpoint(tmp_path / "a/stage1/field.safetensors")
    tb, _ = load_checkpoint(tmp_path / "b/stage1/field.safetensors")
    for k in ta:
        torch.testing.assert_close(ta[k], tb[k], rtol=0, atol=1e-6)


def test_frame_fill_cap_lowers_the_density_of_a_field_that_fills_the_frame(tmp_path, prior_env):
    # The same 12 steps from a dense blob, with the cap off and with a cap of 0 (it then acts on every view).
    dense = ("--set", "stage1.blob_density=5", "--set", "stage1.lambda_opacity=0")
    assert run(tmp_path, prior_env, *dense, "--set", "stage1.lambda_frame_fill=0", out="free").returncode == 0
    assert run(tmp_path, prior_env, *dense, "--set", "stage1.lambda_frame_fill=5", "--set", "stage1.frame_fill_max=0",
               out="capped").returncode == 0
    from meshfusion.checkpoint import load_checkpoint

    free, _ = load_checkpoint(tmp_path / "free/stage1/field.safetensors")
    capped, _ = load_checkpoint(tmp_path / "capped/stage1/field.safetensors")
    assert capped["density"].mean() < free["density"].mean() - 0.1


@pytest.mark.parametrize("fraction, cap, expected", [
    (0.3, 1.0, [0.4] * 3 + [1.0] * 7),  # dark for the first 30% of 10 steps, then the full range
    (0.0, 1.0, [1.0] * 10),
    (0.5, 0.3, [0.3] * 10),  # a lower background_max is never raised
])
def test_dark_backgrounds_only_while_the_shape_forms(fraction, cap, expected):
    from meshfusion.config import Stage1Config
    from stages.stage1_nerf import CoarseNeRFStage

    stage = object.__new__(CoarseNeRFStage)  # only the schedule is under test: no field, no prior
    stage.cfg, stage.total_steps = Stage1Config(dark_background_fraction=fraction, background_max=cap), 10
    assert [stage._background_max(step) for step in range(10)] == pytest.approx(expected)


@pytest.mark.parametrize("schedule, start_key, start, final, expected", [
    ("_guidance", "guidance_scale", 20.0, None, [20.0] * 5),  # constant by default
    ("_guidance", "guidance_scale", 20.0, 8.0, [20.0, 17.0, 14.0, 11.0, 8.0]),  # linear, first step to last
    ("_opacity_weight", "lambda_opacity", 0.3, None, [0.3] * 5),
    ("_opacity_weight", "lambda_opacity", 0.3, 0.1, [0.3, 0.25, 0.2, 0.15, 0.1]),
])
def test_annealed_settings_reach_their_final_value(schedule, start_key, start, final, expected):
    from meshfusion.config import Stage1Config
    from stages.stage1_nerf import CoarseNeRFStage

    stage = object.__new__(CoarseNeRFStage)
    stage.cfg, stage.total_steps = Stage1Config(**{start_key: start, f"{start_key}_final": final}), 5
    assert [getattr(stage, schedule)(step) for step in range(5)] == pytest.approx(expected)


def test_marked_prompt_starts_without_its_mark():
    from meshfusion.config import Stage1Config
    from meshfusion.priors.base import Prior
    from stages.stage1_nerf import CoarseNeRFStage

    class Body(Prior):  # body_prompt as a marked toy prompt has it; nothing else is called
        validate = condition = sds = None

        def body_prompt(self, prompt):
            return prompt.split(" with ")[0]

    stage = object.__new__(CoarseNeRFStage)  # only the prompt schedule is under test
    stage.ctx = type("Ctx", (), {"prompt": "a white cube with a red front"})()
    stage.prior, stage.total_steps = Body(), 10
    stage.cfg = Stage1Config(body_first_fraction=0.7)
    assert [stage._prompt(s) for s in range(10)] == ["a white cube"] * 7 + ["a white cube with a red front"] * 3
    stage.cfg = Stage1Config(body_first_fraction=0.0)
    assert {stage._prompt(s) for s in range(10)} == {"a white cube with a red front"}
