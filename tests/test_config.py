"""Typed config: defaults, presets, layering, type checks, nearest-key errors, round trip, resume whitelist."""

from __future__ import annotations

import dataclasses

import pytest
import yaml

from meshfusion.config import (
    CONFIGS_DIR, RESUME_MAY_DIFFER, RunConfig, Stage1Config, Stage2Config, Stage3Config, apply_overrides,
    config_diff, config_from_dict, config_to_dict, field_docs, flat_fields, load_config, resume_conflicts,
)
from meshfusion.errors import UserError


def test_fields_the_stages_and_runner_rely_on():
    """The values are tuned by the stage authors; the names and types are the contract."""
    expected = {
        "seed": int, "device": str, "prior": str,
        "stage1.steps": int, "stage1.resolution": int, "stage1.grid_res": int, "stage1.views_per_step": int,
        "stage1.lr": float, "stage1.guidance_scale": float, "stage1.t_min": float, "stage1.t_max": float,
        "stage1.view_prompts": bool, "stage1.checkpoint_every": int,
        "stage2.steps": int, "stage2.resolution": int, "stage2.tet_res": int, "stage2.lr": float,
        "stage2.guidance_scale": float, "stage2.checkpoint_every": int,
        "stage3.max_error": float, "stage3.min_component_fraction": float,
    }
    fields_ = flat_fields()
    for key, tp in expected.items():
        assert fields_[key][0] is tp, key
    assert fields_["stage3.max_faces"][0] == (int | None)
    cfg = RunConfig()
    assert (cfg.seed, cfg.device, cfg.prior, cfg.stage2.tet_grid) == (0, "cpu", "toy", "regular")
    assert (cfg.stage3.max_error, cfg.stage3.max_faces, cfg.stage3.min_component_fraction) == (0.01, None, 0.02)


@pytest.mark.parametrize("cls", [RunConfig, Stage1Config, Stage2Config, Stage3Config])
def test_every_field_has_a_docstring(cls):
    docs = field_docs(cls)
    for f in dataclasses.fields(cls):
        assert docs.get(f.name), f"{cls.__name__}.{f.name} has no docstring"


def test_default_yaml_equals_dataclass_defaults():
    assert load_config(None, None, []) == RunConfig()
    assert load_config("default", None, []) == RunConfig()


def test_presets():
    fast, quality = load_config("fast", None, []), load_config("quality", None, [])
    default = RunConfig()
    fast_yaml = yaml.safe_load((CONFIGS_DIR / "fast.yaml").read_text())
    assert (fast.stage1.steps, fast.stage2.tet_res) == (fast_yaml["stage1"]["steps"], fast_yaml["stage2"]["tet_res"])
    # stage 2's time range: fast keeps the wider one it was measured best with, quality inherits default's
    assert (fast.stage2.t_max, fast.stage2.t_max_final) == (fast_yaml["stage2"]["t_max"], fast_yaml["stage2"]["t_max_final"])
    assert fast.stage2.t_max > default.stage2.t_max and quality.stage2.t_max == default.stage2.t_max
    # stage 1's guidance: default and quality anneal 10 -> 2, fast keeps a constant 20
    assert (default.stage1.guidance_scale, default.stage1.guidance_scale_final) == (10.0, 2.0)
    assert (quality.stage1.guidance_scale, quality.stage1.guidance_scale_final) == (10.0, 2.0)
    assert (fast.stage1.guidance_scale, fast.stage1.guidance_scale_final) == (20.0, None)
    # stage 1's alpha entropy: default and quality 0.1, fast keeps 0.3
    assert (default.stage1.lambda_entropy, quality.stage1.lambda_entropy, fast.stage1.lambda_entropy) == (0.1, 0.1, 0.3)
    # stage 2's guidance: default and quality 3, fast keeps 7.5
    assert (default.stage2.guidance_scale, quality.stage2.guidance_scale, fast.stage2.guidance_scale) == (3.0, 3.0, 7.5)

    def work(c):  # renders per stage, tets, and stage 3's fineness (the inverse of its error bound)
        return (c.stage1.steps * c.stage1.views_per_step, c.stage2.steps * c.stage2.views_per_step, c.stage2.tet_res,
                1.0 / c.stage3.max_error)

    assert all(f < d for f, d in zip(work(fast), work(default)) if f != d) and work(fast) != work(default)
    assert all(q >= d for q, d in zip(work(quality), work(default))) and work(quality) != work(default), \
        "quality costs at least as much as default in every stage, and more in some"
    # since the fortieth session default has the stage 2 quality had; quality keeps a finer stage 3
    assert (default.stage2.steps, default.stage2.views_per_step, default.stage2.tet_res) == (200, 8, 32)
    assert quality.stage2 == default.stage2 and quality.stage3.max_error < default.stage3.max_error
    for path in CONFIGS_DIR.glob("*.yaml"):
        assert len(path.read_text().splitlines()) < 40, f"{path.name} should be a short override file"
        config_from_dict(yaml.safe_load(path.read_text()) or {}, str(path))  # every preset validates


def test_layering_order(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("stage1:\n  steps: 77\n  lr: 0.5\nseed: 4\n")
    cfg = load_config("fast", f, ["stage1.lr=0.25"])
    assert cfg.stage1.steps == 77  # file beats preset
    assert cfg.stage1.lr == 0.25  # --set beats file
    assert cfg.stage2.tet_res == yaml.safe_load((CONFIGS_DIR / "fast.yaml").read_text())["stage2"]["tet_res"]  # preset beats default
    assert cfg.seed == 4


def test_override_value_parsing():
    cfg = apply_overrides(RunConfig(), ["stage1.lr=1", "stage3.max_faces=5000", "stage1.view_prompts=false",
                                        "stage2.tet_grid=adaptive", "prior=123", "device=cuda:1"])
    assert cfg.stage1.lr == 1.0 and isinstance(cfg.stage1.lr, float)
    assert cfg.stage3.max_faces == 5000 and cfg.stage1.view_prompts is False
    assert cfg.stage2.tet_grid == "adaptive" and cfg.prior == "123" and cfg.device == "cuda:1"
    assert apply_overrides(cfg, ["stage3.max_faces=null"]).stage3.max_faces is None
    assert apply_overrides(cfg, ["stage3.max_faces=none"]).stage3.max_faces is None
    # YAML 1.1 reads an exponent without a dot as a string; a float option still takes it
    assert apply_overrides(cfg, ["stage2.sigma_end=7e-6"]).stage2.sigma_end == 7e-6
    assert config_from_dict({"stage1": {"lr": "1E-2"}}).stage1.lr == 0.01


@pytest.mark.parametrize("item,needle", [
    ("stage1.steps=1.5", "must be int"),
    ("stage1.steps=true", "must be int"),
    ("stage1.lr=fast", "must be float"),
    ("stage1.lr=nan", "must be float"),
    ("stage1.steps=", "must be int"),
    ("stage1.t_min=0.99", "t_min < stage1.t_max"),
    ("stage3.max_faces=2", "at least 4"),
    ("stage1.gird_res=3", "did you mean 'stage1.grid_res'"),
    ("stage3.max_eror=1", "did you mean 'stage3.max_error'"),
    ("sede=1", "did you mean 'seed'"),
    ("steps", "malformed"),
])
def test_bad_overrides(item, needle):
    with pytest.raises(UserError, match=None) as e:
        apply_overrides(RunConfig(), [item])
    assert needle in str(e.value)
    assert "\n" not in str(e.value)


def test_unknown_key_in_nested_dict_names_nearest():
    with pytest.raises(UserError, match="unknown config key 'stage2.tet_gird'.*did you mean 'stage2.tet_grid'"):
        config_from_dict({"stage2": {"tet_gird": "regular"}})
    with pytest.raises(UserError, match="unknown config key 'stage4'"):
        config_from_dict({"stage4": {}})


def test_retired_key_is_skipped_only_at_the_value_where_it_did_nothing():
    assert config_from_dict({"stage2": {"lambda_mask": 0.0, "steps": 7}}).stage2.steps == 7  # an old run.json resumes
    with pytest.raises(UserError, match="unknown config key 'stage2.lambda_mask'"):
        config_from_dict({"stage2": {"lambda_mask": 0.5}})


def test_round_trip_and_flat_fields():
    cfg = apply_overrides(RunConfig(), ["seed=3", "stage2.tet_grid=adaptive", "stage3.max_faces=100"])
    assert config_from_dict(config_to_dict(cfg)) == cfg
    keys = set(flat_fields())
    assert {"seed", "stage1.steps", "stage2.tet_grid", "stage3.max_faces"} <= keys
    assert RESUME_MAY_DIFFER <= keys


def test_diff_and_resume_conflicts():
    a = RunConfig()
    b = apply_overrides(a, ["stage1.steps=5", "stage2.checkpoint_every=7", "stage1.lr=0.1", "seed=2"])
    assert config_diff(a, b) == ["seed", "stage1.lr", "stage1.steps", "stage2.checkpoint_every"]
    assert resume_conflicts(a, b) == ["seed", "stage1.lr"]
    assert resume_conflicts(a, a) == []
