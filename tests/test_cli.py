"""The command-line contract of issue 2: commands, exit codes, bad inputs, stage reuse and refusal.

Stages 1-3 are the test doubles of tests/doubles (wired in through the test-only
MESHFUSION_TEST_STAGE_MODULES variable), so these tests run in seconds.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
import trimesh

from conftest import REPO, run_cli, snapshot

FAST = ["--set", "stage1.steps=6", "--set", "stage1.checkpoint_every=2", "--set", "stage2.steps=4"]


def assert_one_line_error(code: int, err: str, *needles: str) -> None:
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, f"expected one line on stderr, got:\n{err}"
    assert lines[0].startswith("error: ")
    assert "Traceback" not in err
    for needle in needles:
        assert needle in lines[0], lines[0]


# --- bad input: one line, exit 2, nothing created or changed -----------------------------------


@pytest.fixture
def existing_run(in_process, tmp_path):
    """A finished stage-1 run of "a red cube" in tmp_path/run."""
    code, out, err = in_process("run", "a red cube", "--stages", "1", "--out", "run", *FAST)
    assert code == 0, err
    return tmp_path / "run"


BAD_RUN_ARGS = [
    ([""], "prompt is empty"),
    (["   \t "], "prompt is empty"),
    (["x" * 501], "limit is 500"),
    (["a red cube", "--stages", "0"], "no stage 0"),
    (["a red cube", "--stages", "4"], "no stage 4"),
    (["a red cube", "--stages", "3,1"], "increasing order"),
    (["a red cube", "--stages", "1,1"], "increasing order"),
    (["a red cube", "--stages", "1,,2"], "malformed"),
    (["a red cube", "--stages", "a"], "malformed"),
    (["a red cube", "--stages", ""], "malformed"),
    (["a red cube", "--preset", "turbo"], "unknown preset 'turbo'"),
    (["a red cube", "--preset", "../configs/fast"], "unknown preset"),
    (["a red cube", "--set", "stage1.stpes=3"], "did you mean 'stage1.steps'"),
    (["a red cube", "--set", "stage2.tet_rez=3"], "did you mean 'stage2.tet_res'"),
    (["a red cube", "--set", "stage1"], "malformed --set"),
    (["a red cube", "--set", "=3"], "malformed --set"),
    (["a red cube", "--set", "stage1..steps=3"], "malformed --set"),
    (["a red cube", "--set", "stage1.steps=many"], "stage1.steps must be int"),
    (["a red cube", "--set", "stage1.steps=0"], "at least 1"),
    (["a red cube", "--set", "stage1.background_max=1.5"], "background_max must be in"),
    (["a red cube", "--set", "stage1.dark_background_fraction=2"], "dark_background_fraction must be in"),
    (["a red cube", "--set", "stage2.grad_smoothing=-1"], "grad_smoothing must be 0 or more"),
    (["a red cube", "--set", "stage1.view_prompts=3"], "must be bool"),
    (["a red cube", "--set", "stage2.tet_grid=spiky"], "'regular' | 'adaptive'"),
    (["a red cube", "--set", "stage1=3"], "is a section"),
    (["a red cube", "--seed", "x"], "invalid int value"),
    (["a red cube", "--device", "tpu"], "device must be"),
    (["a red cube", "--bogus"], "unrecognized arguments"),
]


@pytest.mark.parametrize("args,needle", BAD_RUN_ARGS, ids=[" ".join(a)[:40] or "empty" for a, _ in BAD_RUN_ARGS])
def test_bad_run_input_is_one_line_exit_2_and_writes_nothing(in_process, tmp_path, args, needle):
    before = snapshot(tmp_path)
    code, out, err = in_process("run", *args)
    assert_one_line_error(code, err, needle)
    assert snapshot(tmp_path) == before
    assert not (tmp_path / "runs").exists()


def test_unknown_key_in_config_file_names_nearest(in_process, tmp_path):
    cfg = tmp_path / "my.yaml"
    cfg.write_text("stage1:\n  guidance_scal: 10\n")
    before = snapshot(tmp_path)
    code, _, err = in_process("run", "a red cube", "--config", str(cfg))
    assert_one_line_error(code, err, "stage1.guidance_scal", "did you mean 'stage1.guidance_scale'")
    assert snapshot(tmp_path) == before


def test_malformed_or_missing_config_file(in_process, tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("stage1: [1, 2\n")
    before = snapshot(tmp_path)
    code, _, err = in_process("run", "a red cube", "--config", str(bad))
    assert_one_line_error(code, err, "not valid YAML")
    code, _, err = in_process("run", "a red cube", "--config", str(tmp_path / "nope.yaml"))
    assert_one_line_error(code, err, "not found")
    assert snapshot(tmp_path) == before


def test_out_is_a_file(in_process, tmp_path):
    (tmp_path / "afile").write_text("hello")
    before = snapshot(tmp_path)
    code, _, err = in_process("run", "a red cube", "--out", "afile")
    assert_one_line_error(code, err, "is a file")
    code, _, err = in_process("run", "a red cube", "--out", "afile/sub")
    assert_one_line_error(code, err, "is a file")
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize("where", ["locked-folder", "inside-locked-folder", "proc"])
def test_out_unwritable(in_process, tmp_path, where):
    locked = tmp_path / "locked"
    locked.mkdir()
    # Root bypasses permission bits, but meshfusion honours a folder's a-w for root too.
    locked.chmod(0o555)
    target = {"locked-folder": locked, "inside-locked-folder": locked / "run", "proc": Path("/proc/meshfusion-test")}[where]
    before = snapshot(tmp_path)
    code, _, err = in_process("run", "a red cube", "--out", str(target))
    assert_one_line_error(code, err, "cannot write")
    assert snapshot(tmp_path) == before
    assert not Path("/proc/meshfusion-test").exists()


def test_out_is_a_run_of_another_prompt(in_process, tmp_path, existing_run):
    before = snapshot(tmp_path)
    code, _, err = in_process("run", "a blue sphere", "--out", "run", *FAST)
    assert_one_line_error(code, err, "another prompt", "--force")
    assert snapshot(tmp_path) == before


def test_out_is_a_foreign_nonempty_folder(in_process, tmp_path):
    (tmp_path / "photos").mkdir()
    (tmp_path / "photos" / "cat.jpg").write_bytes(b"meow")
    before = snapshot(tmp_path)
    code, _, err = in_process("run", "a red cube", "--out", "photos")
    assert_one_line_error(code, err, "not a meshfusion run")
    assert snapshot(tmp_path) == before


def test_force_replaces_a_run_of_another_prompt(in_process, tmp_path, existing_run):
    (existing_run / "notes.txt").write_text("mine")
    code, out, err = in_process("run", "a blue sphere", "--out", "run", "--stages", "1", "--force", *FAST)
    assert code == 0, err
    record = json.loads((existing_run / "run.json").read_text())
    assert record["prompt"] == "a blue sphere"
    assert (existing_run / "notes.txt").read_text() == "mine"  # --force removes only what a run owns


@pytest.mark.parametrize("kind", ["missing", "empty", "file", "foreign", "bad-json"])
def test_resume_of_a_folder_that_is_not_a_run(in_process, tmp_path, kind):
    target = tmp_path / "x"
    if kind == "empty":
        target.mkdir()
    elif kind == "file":
        target.write_text("x")
    elif kind == "foreign":
        target.mkdir()
        (target / "run.json").write_text(json.dumps({"hello": 1}))
    elif kind == "bad-json":
        target.mkdir()
        (target / "run.json").write_text("{not json")
    before = snapshot(tmp_path)
    code, _, err = in_process("resume", str(target))
    assert_one_line_error(code, err)
    assert snapshot(tmp_path) == before


def test_info_of_a_folder_that_is_not_a_run(in_process, tmp_path):
    code, _, err = in_process("info", str(tmp_path))
    assert_one_line_error(code, err, "not a meshfusion run")


def test_prompt_the_prior_cannot_represent_is_refused(in_process, tmp_path, monkeypatch):
    """The wiring: run calls meshfusion.priors.validate_prompt(prior, prompt) before creating anything."""
    import meshfusion.priors as priors
    from meshfusion.errors import UserError

    calls = []

    def fake_validate(prior_name: str, prompt: str) -> None:
        calls.append((prior_name, prompt))
        if "elephant" in prompt:
            raise UserError("the toy prior does not know 'elephant' (it knows: cube, sphere, ...)")

    monkeypatch.setattr(priors, "validate_prompt", fake_validate, raising=False)
    before = snapshot(tmp_path)
    code, _, err = in_process("run", "a purple elephant")
    assert_one_line_error(code, err, "elephant")
    assert calls == [("toy", "a purple elephant")]
    assert snapshot(tmp_path) == before


def test_real_toy_prior_refuses_out_of_vocabulary_prompt(in_process, tmp_path):
    """The toy prior's own refusal (meshfusion.priors.validate_prompt) reaches the user."""
    before = snapshot(tmp_path)
    code, _, err = in_process("run", "a purple elephant")
    assert_one_line_error(code, err)
    assert snapshot(tmp_path) == before


def test_stage_not_available_yet_is_a_user_error(in_process, tmp_path, monkeypatch):
    monkeypatch.setenv("MESHFUSION_TEST_STAGE_MODULES", "1=stages.stage1_not_written_yet")
    before = snapshot(tmp_path)
    code, _, err = in_process("run", "a red cube", "--stages", "1")
    assert_one_line_error(code, err, "stage 1", "not available yet")
    assert snapshot(tmp_path) == before


def test_cuda_requested_without_cuda(in_process, tmp_path):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    before = snapshot(tmp_path)
    code, _, err = in_process("run", "a red cube", "--device", "cuda")
    assert_one_line_error(code, err, "CUDA")
    assert snapshot(tmp_path) == before


# --- stage reuse and refusal --------------------------------------------------------------------


def test_stage_whose_input_is_missing_is_refused_naming_the_stage_to_run_first(in_process, tmp_path):
    before = snapshot(tmp_path)
    code, _, err = in_process("run", "a red cube", "--stages", "2,3", "--out", "run")
    assert_one_line_error(code, err, "stage 2 needs the output of stage 1", "run stage 1 first")
    code, _, err = in_process("run", "a red cube", "--stages", "3", "--out", "run")
    assert_one_line_error(code, err, "stage 3 needs the output of stage 2 or stage 1", "run stage 1 first")
    assert snapshot(tmp_path) == before


def test_later_stages_reuse_a_done_stage_1(in_process, tmp_path, existing_run):
    stage1_before = snapshot(existing_run / "stage1")
    code, out, err = in_process("run", "a red cube", "--stages", "2,3", "--out", "run", *FAST)
    assert code == 0, err
    assert snapshot(existing_run / "stage1") == stage1_before  # reused, untouched
    record = json.loads((existing_run / "run.json").read_text())
    assert [record["stages"][s]["status"] for s in ("stage1", "stage2", "stage3")] == ["done"] * 3
    assert record["stages"]["stage2"]["input"] == "stage1"
    assert record["stages"]["stage3"]["input"] == "stage2"
    assert record["stages_requested"] == [2, 3]
    # The final mesh is stage 3's.
    final = trimesh.load(existing_run / "mesh.ply", process=False)
    s3 = trimesh.load(existing_run / record["stages"]["stage3"]["mesh"], process=False)
    np.testing.assert_allclose(final.vertices, s3.vertices, atol=1e-6)


def test_stage_3_falls_back_to_stage_1_when_stage_2_never_ran(in_process, tmp_path, existing_run):
    code, _, err = in_process("run", "a red cube", "--stages", "3", "--out", "run", *FAST)
    assert code == 0, err
    record = json.loads((existing_run / "run.json").read_text())
    assert record["stages"]["stage3"]["input"] == "stage1"
    assert record["stages"]["stage2"]["status"] == "pending"


def test_rerunning_stage_1_invalidates_later_stages(in_process, tmp_path):
    code, _, err = in_process("run", "a red cube", "--out", "run", *FAST)
    assert code == 0, err
    code, _, err = in_process("run", "a red cube", "--stages", "1", "--out", "run", *FAST, "--set", "stage1.lr=0.05")
    assert code == 0, err
    record = json.loads((tmp_path / "run" / "run.json").read_text())
    assert record["stages"]["stage1"]["status"] == "done"
    assert record["stages"]["stage2"]["status"] == "pending"
    assert not (tmp_path / "run" / "stage2").exists()
    assert record["config"]["stage1"]["lr"] == 0.05


def test_reusing_a_run_with_another_seed_is_refused(in_process, tmp_path, existing_run):
    before = snapshot(tmp_path)
    code, _, err = in_process("run", "a red cube", "--stages", "2", "--out", "run", "--seed", "7", *FAST)
    assert_one_line_error(code, err, "seed")
    assert snapshot(tmp_path) == before


def test_default_out_is_runs_slug_of_prompt(in_process, tmp_path):
    code, out, err = in_process("run", "A Red  Cube!", "--stages", "1", *FAST)
    assert code == 0, err
    assert (tmp_path / "runs" / "a-red-cube" / "run.json").is_file()
    assert json.loads((tmp_path / "runs" / "a-red-cube" / "run.json").read_text())["prompt"] == "A Red Cube!"


def test_preset_fast_is_applied_and_recorded(in_process, tmp_path):
    code, _, err = in_process("run", "a red cube", "--stages", "1", "--out", "r", "--preset", "fast",
                              "--set", "stage1.steps=3")
    assert code == 0, err
    import yaml

    from meshfusion.config import CONFIGS_DIR, RunConfig

    fast = yaml.safe_load((CONFIGS_DIR / "fast.yaml").read_text())
    cfg = json.loads((tmp_path / "r" / "run.json").read_text())["config"]
    assert cfg["stage1"]["steps"] == 3  # --set wins over the preset
    assert cfg["stage2"]["steps"] == fast["stage2"]["steps"] != RunConfig().stage2.steps  # from fast.yaml
    assert cfg["stage1"]["blob_density"] == fast["stage1"]["blob_density"] != RunConfig().stage1.blob_density


# --- info, resume, internal failure, help -------------------------------------------------------


def test_info_shows_prompt_config_status_step_time_files(in_process, tmp_path, existing_run):
    code, out, err = in_process("info", str(existing_run))
    assert code == 0, err
    assert "a red cube" in out
    assert "stage1: done" in out and "6/6" in out
    assert "stage2: pending" in out
    assert "steps: 6" in out  # resolved config
    assert "mesh.ply" in out and "ckpt_00000006.safetensors" in out
    assert "time" in out


def test_resume_of_a_finished_run_does_nothing(in_process, tmp_path, existing_run):
    before = snapshot(existing_run)
    code, out, err = in_process("resume", str(existing_run))
    assert code == 0, err
    assert "nothing to resume" in out
    assert snapshot(existing_run) == before


def test_resume_refuses_changed_non_whitelisted_keys(in_process, tmp_path):
    run = tmp_path / "run"
    code, _, err = in_process("run", "a red cube", "--out", "run", *FAST,
                              "--set", "stage2.steps=4")
    assert code == 0, err
    # Make stage 2 look unfinished so that resume has work to do.
    record = json.loads((run / "run.json").read_text())
    record["stages"]["stage2"]["status"] = "running"
    (run / "run.json").write_text(json.dumps(record))
    before = snapshot(tmp_path)
    code, _, err = in_process("resume", str(run), "--set", "stage2.lr=0.5", "--set", "seed=3")
    assert_one_line_error(code, err, "seed", "stage2.lr")
    assert snapshot(tmp_path) == before
    code, _, err = in_process("resume", str(run), "--set", "stage2.stepz=9")
    assert_one_line_error(code, err, "did you mean 'stage2.steps'")
    assert snapshot(tmp_path) == before
    # Step counts are whitelisted.
    code, _, err = in_process("resume", str(run), "--set", "stage2.steps=6")
    assert code == 0, err
    record = json.loads((run / "run.json").read_text())
    assert record["stages"]["stage2"]["step"] == 6
    assert record["config"]["stage2"]["steps"] == 6


def test_internal_failure_exit_1_short_stderr_traceback_in_log(tmp_path):
    proc = run_cli("run", "a red cube", "--stages", "1", "--out", "run", *FAST, cwd=tmp_path,
                   MESHFUSION_TEST_FAIL_AT="stage1:3")
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    assert "internal failure" in proc.stderr and "log.txt" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    log = (tmp_path / "run" / "log.txt").read_text()
    assert "Traceback" in log and "failing on purpose" in log
    record = json.loads((tmp_path / "run" / "run.json").read_text())
    assert record["stages"]["stage1"]["status"] == "running"
    assert "failing on purpose" in record["stages"]["stage1"]["error"]


def test_help_is_fast_and_imports_no_torch():
    code = "import sys; from meshfusion import cli; cli.build_parser(); print('torch' in sys.modules)"
    out = subprocess.run([__import__("sys").executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert out.stdout.strip() == "False", out.stderr


def test_run_help_lists_every_config_key_with_its_docstring(in_process, capsys):
    from meshfusion import cli
    from meshfusion.config import flat_fields

    with pytest.raises(SystemExit) as e:
        cli.main(["run", "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    for key, (_, doc) in flat_fields().items():
        line = next((ln for ln in out.splitlines() if ln.startswith(f"  {key} (")), None)
        assert line is not None, f"{key} is not in --help"
        assert line.endswith(doc), f"{key}'s docstring is not in --help"


def test_no_command_prints_help_exit_2(in_process):
    code, _, err = in_process()
    assert code == 2 and "usage" in err


def test_prior_commands_call_the_integrators_functions(in_process, tmp_path, monkeypatch):
    import sys
    import types

    calls = {}
    training = types.ModuleType("meshfusion.priors.training")
    training.train_prior = lambda **kw: calls.update(train=kw)
    sampling = types.ModuleType("meshfusion.priors.sampling")
    sampling.sample_grid = lambda **kw: calls.update(sample=kw)
    monkeypatch.setitem(sys.modules, "meshfusion.priors.training", training)
    monkeypatch.setitem(sys.modules, "meshfusion.priors.sampling", sampling)
    code, _, err = in_process("prior", "train", "--out", "p", "--minutes", "1.5", "--seed", "3")
    assert code == 0, err
    assert calls["train"] == {"out_dir": Path("p"), "minutes": 1.5, "seed": 3, "device": "cpu", "threads": 1, "init": None,
                              "marked_share": None, "ray_map": False, "loss_weighting": "eps",
                              "harmonics": 1}
    code, _, err = in_process("prior", "train", "--out", "p", "--threads", "2")
    assert code == 0, err
    assert calls["train"]["threads"] == 2
    code, _, err = in_process("prior", "train", "--out", "q", "--threads", "0")
    assert_one_line_error(code, err, "--threads must be at least 1")
    (tmp_path / "w.safetensors").write_bytes(b"x")
    code, _, err = in_process("prior", "train", "--out", "q", "--init", str(tmp_path / "w.safetensors"), "--marked-share", "0.5")
    assert code == 0, err
    assert (calls["train"]["init"], calls["train"]["marked_share"]) == (str(tmp_path / "w.safetensors"), 0.5)
    code, _, err = in_process("prior", "train", "--out", "q", "--init", str(tmp_path / "missing.safetensors"))
    assert_one_line_error(code, err, "no such weights file")
    code, _, err = in_process("prior", "train", "--out", "q", "--marked-share", "1.5")
    assert_one_line_error(code, err, "between 0 and 1")
    code, _, err = in_process("prior", "train", "--out", "q", "--loss-weighting", "v")
    assert code == 0, err
    assert calls["train"]["loss_weighting"] == "v"
    code, _, err = in_process("prior", "train", "--out", "q", "--loss-weighting", "snr")
    assert_one_line_error(code, err, "invalid choice")
    code, _, err = in_process("prior", "train", "--out", "q", "--harmonics", "4")
    assert code == 0, err
    assert calls["train"]["harmonics"] == 4
    code, _, err = in_process("prior", "train", "--out", "q", "--harmonics", "0")
    assert_one_line_error(code, err, "--harmonics must be between 1 and 8")
    code, _, err = in_process("prior", "sample", "a red cube", "-n", "4", "-o", "g.png", "--guidance", "5")
    assert code == 0, err
    assert calls["sample"] == {"prompt": "a red cube", "n": 4, "out_path": Path("g.png"), "seed": 0,
                               "guidance": 5.0, "device": "cpu"}
    code, _, err = in_process("prior", "sample", "a red cube", "-n", "0")
    assert_one_line_error(code, err, "-n must be at least 1")


def test_stage_preflight_refusal_comes_before_anything_is_written(in_process, tmp_path, monkeypatch):
    import doubles.stage1_double as stage1
    from meshfusion.errors import UserError

    seen = []

    def preflight(config, prompt):
        seen.append((config.stage1.steps, prompt))
        raise UserError("the prior's weights are missing")

    monkeypatch.setattr(stage1, "preflight", preflight, raising=False)
    before = snapshot(tmp_path)
    code, _, err = in_process("run", "a red cube", "--stages", "1", "--set", "stage1.steps=7")
    assert_one_line_error(code, err, "weights are missing")
    assert seen == [(7, "a red cube")]
    assert snapshot(tmp_path) == before
