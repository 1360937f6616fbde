"""The stage runner through the real CLI in child processes: SIGKILL/SIGINT and resume equality,
corrupt-checkpoint fallback on resume, progress lines, run.json schema, the real stage 3 wrapper."""

from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from conftest import DOUBLES, child_env, cli_cmd, run_cli

STEPS = ["--stages", "1,2", "--set", "stage1.steps=40", "--set", "stage1.checkpoint_every=5",
         "--set", "stage2.steps=30", "--set", "stage2.checkpoint_every=5"]
SLOW = {"MESHFUSION_TEST_STEP_SLEEP": "0.03"}


def vertices(path: Path) -> np.ndarray:
    return np.asarray(trimesh.load(path, force="mesh", process=False).vertices)


def newest_step(stage_dir: Path) -> int:
    steps = [int(p.name[5:13]) for p in stage_dir.glob("ckpt_*.safetensors")]
    return max(steps, default=-1)


def start(args: list[str], cwd: Path, **extra: str) -> subprocess.Popen:
    return subprocess.Popen(cli_cmd(*args), cwd=cwd, env=child_env(DOUBLES, **extra),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_for(cond, proc: subprocess.Popen, timeout: float = 60.0) -> None:
    t0 = time.monotonic()
    while not cond():
        if proc.poll() is not None:
            out, err = proc.communicate()
            raise AssertionError(f"child ended early ({proc.returncode}) before the condition:\n{out}\n{err}")
        if time.monotonic() - t0 > timeout:
            proc.kill()
            raise AssertionError("timed out waiting for the child")
        time.sleep(0.01)


@pytest.fixture(scope="module")
def baseline(tmp_path_factory) -> Path:
    """An uninterrupted run with the same seed and thread count."""
    cwd = tmp_path_factory.mktemp("baseline")
    proc = run_cli("run", "a red cube", "--out", "run", *STEPS, cwd=cwd)
    assert proc.returncode == 0, proc.stderr
    return cwd / "run"


def test_sigkill_and_sigterm_then_resume_equals_uninterrupted(tmp_path, baseline):
    run = tmp_path / "run"
    # Kill 1: in stage 1, some steps after a checkpoint.
    proc = start(["run", "a red cube", "--out", "run", *STEPS], tmp_path, **SLOW)
    wait_for(lambda: newest_step(run / "stage1") >= 15, proc)
    time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    record = json.loads((run / "run.json").read_text())
    assert record["stages"]["stage1"]["status"] == "running"
    # Stop 2: SIGTERM to the resumed run, in stage 2: a checkpoint at the step it stopped, exit 130.
    proc = start(["resume", "run"], tmp_path, **SLOW)
    wait_for(lambda: newest_step(run / "stage2") >= 10, proc)
    time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "meshfusion resume" in err
    record = json.loads((run / "run.json").read_text())
    assert record["stages"]["stage1"]["status"] == "done"
    assert newest_step(run / "stage2") == record["stages"]["stage2"]["step"] >= 10
    # Resume to the end.
    done = run_cli("resume", "run", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    for rel in ("stage1/mesh.ply", "stage2/mesh.ply", "mesh.ply", "mesh.glb", "mesh.obj"):
        np.testing.assert_allclose(vertices(run / rel), vertices(baseline / rel), atol=1e-5, rtol=0)
    # Only the newest two checkpoints are kept.
    assert sorted(p.name for p in (run / "stage2").glob("ckpt_*")) == ["ckpt_00000025.safetensors", "ckpt_00000030.safetensors"]


def test_a_different_seed_gives_a_different_mesh(in_process, tmp_path, baseline):
    """Guards the equality tests against a stage that ignores its RNG."""
    code, _, err = in_process("run", "a red cube", "--out", "run", "--seed", "1", *STEPS)
    assert code == 0, err
    assert np.abs(vertices(tmp_path / "run" / "mesh.ply") - vertices(baseline / "mesh.ply")).max() > 1e-3


def test_sigint_checkpoints_exits_130_and_resume_skips_a_corrupt_checkpoint(tmp_path, baseline):
    run = tmp_path / "run"
    proc = start(["run", "a red cube", "--out", "run", *STEPS], tmp_path, **SLOW)
    wait_for(lambda: newest_step(run / "stage1") >= 10, proc)
    time.sleep(0.04)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert f"meshfusion resume {Path('run')}" in err
    assert "Traceback" not in err
    record = json.loads((run / "run.json").read_text())
    stopped = record["stages"]["stage1"]["step"]
    assert record["stages"]["stage1"]["status"] == "running"
    assert newest_step(run / "stage1") == stopped  # checkpointed at the step it stopped at
    assert 10 <= stopped < 40
    # Flip a bit in the newest checkpoint's tensor payload: resume must fall back to the previous one.
    newest = sorted((run / "stage1").glob("ckpt_*.safetensors"))[-1]
    data = bytearray(newest.read_bytes())
    data[-10] ^= 0x40
    newest.write_bytes(bytes(data))
    done = run_cli("resume", "run", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "warning:" in done.stderr and newest.name in done.stderr and "previous checkpoint" in done.stderr
    np.testing.assert_allclose(vertices(run / "mesh.ply"), vertices(baseline / "mesh.ply"), atol=1e-5, rtol=0)


def test_progress_lines_when_stdout_is_not_a_terminal(in_process, tmp_path):
    code, out, err = in_process("run", "a red cube", "--out", "run", "--stages", "1", "--set", "stage1.steps=40")
    assert code == 0, err
    lines = [l for l in out.splitlines() if l.startswith("stage1 step ")]
    assert 5 <= len(lines) <= 25  # periodic, not one per step
    assert lines[-1].startswith("stage1 step 40/40 loss ")
    assert " it/s ETA " in lines[-1]
    assert "stage1 step 40/40" in (tmp_path / "run" / "log.txt").read_text()


def test_run_json_schema(baseline):
    from meshfusion.config import config_from_dict, config_to_dict

    record = json.loads((baseline / "run.json").read_text())
    assert record["schema"] == 1 and record["kind"] == "meshfusion-run"
    assert record["prompt"] == "a red cube"
    assert record["seed"] == 0
    assert config_to_dict(config_from_dict(record["config"])) == record["config"]
    assert record["config"]["stage1"]["steps"] == 40
    assert record["versions"]["torch"] == torch.__version__
    assert record["versions"]["meshfusion"]
    assert record["stages_requested"] == [1, 2]
    assert record["final_mesh"] == "mesh.glb"
    assert record["torch_threads"] == 1  # the children run with OMP_NUM_THREADS=1
    assert set(record["stages"]) == {"stage1", "stage2", "stage3"}
    for name, rec in record["stages"].items():
        assert rec["status"] in ("pending", "running", "done")
        for key in ("step", "total_steps", "wall_time_s", "peak_rss_mb", "input", "mesh", "started", "finished",
                    "last_metrics", "error"):
            assert key in rec, (name, key)
    s1, s2, s3 = (record["stages"][n] for n in ("stage1", "stage2", "stage3"))
    assert (s1["status"], s1["step"], s1["total_steps"], s1["input"]) == ("done", 40, 40, None)
    assert (s2["status"], s2["step"], s2["total_steps"], s2["input"]) == ("done", 30, 30, "stage1")
    assert s3["status"] == "pending"
    assert s1["wall_time_s"] > 0 and s1["peak_rss_mb"] > 10
    assert "loss" in s2["last_metrics"]
    assert (baseline / s2["mesh"]).is_file()
    for ext in ("glb", "obj", "ply"):
        mesh = trimesh.load(baseline / f"mesh.{ext}", force="mesh", process=False)
        assert mesh.visual.kind == "vertex"
        np.testing.assert_array_equal(mesh.visual.vertex_colors[0], [204, 25, 25, 255])
    assert "Traceback" not in (baseline / "log.txt").read_text()


def test_checkpoint_holds_config_step_rng_and_no_pickle(baseline):
    from meshfusion.checkpoint import load_checkpoint

    tensors, meta = load_checkpoint(baseline / "stage1" / "ckpt_00000040.safetensors")
    assert meta["step"] == 40 and meta["stage"] == "stage1"
    assert meta["config"]["stage1"]["steps"] == 40
    assert {"runner.rng.torch", "runner.rng.generator", "runner.rng.numpy"} <= set(tensors)
    assert "stage.params.offsets" in tensors and "stage.optim.0.exp_avg" in tensors
    from meshfusion.config import RunConfig

    assert meta["stage_meta"]["optim"]["param_groups"][0]["lr"] == RunConfig().stage1.lr


def test_real_stage3_cleans_the_stage1_mesh(in_process, tmp_path, monkeypatch):
    """Stage 1 a test double; stage 3 the real wrapper around meshfusion.mesh."""
    monkeypatch.setenv("MESHFUSION_TEST_STAGE_MODULES", "1=doubles.stage1_double")
    code, _, err = in_process("run", "a red cube", "--out", "run", "--stages", "1,3", "--set", "stage1.steps=5")
    assert code == 0, err
    run = tmp_path / "run"
    for name in ("mesh.glb", "mesh.obj", "mesh.ply", "quality.json", "preview.png"):
        assert (run / "stage3" / name).is_file(), name
    assert (run / "preview.png").read_bytes() == (run / "stage3" / "preview.png").read_bytes()  # the final mesh's views
    record = json.loads((run / "run.json").read_text())
    assert record["stages"]["stage3"]["input"] == "stage1"
    assert record["stages"]["stage3"]["mesh"] == "stage3/mesh.glb"
    mesh = trimesh.load(run / "mesh.glb", force="mesh", process=False)
    assert mesh.is_watertight
    assert mesh.visual.kind == "vertex"
    np.testing.assert_allclose(mesh.visual.vertex_colors[:, :3].mean(0), [204, 25, 25], atol=2)
    report = json.loads((run / "stage3" / "quality.json").read_text())
    assert report["max_error"] == 0.01


def test_clean_command(in_process, tmp_path):
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    sphere.visual.vertex_colors = np.tile([38, 76, 217, 255], (len(sphere.vertices), 1)).astype(np.uint8)
    sphere.export(tmp_path / "in.ply")
    code, out, err = in_process("clean", "in.ply", "-o", "out.glb", "--max-faces", "600", "--max-error", "0.01")
    assert code == 0, err
    result = trimesh.load(tmp_path / "out.glb", force="mesh", process=False)
    assert len(result.faces) < len(sphere.faces) and result.is_watertight
    np.testing.assert_allclose(result.visual.vertex_colors[:, :3].mean(0), [38, 76, 217], atol=2)
    report = json.loads((tmp_path / "out.quality.json").read_text())
    assert (report["max_faces"], report["max_error"]) == (600, 0.01)  # the options reach the library
    for args, needle in ((["missing.ply", "-o", "o.glb"], "does not exist"), (["in.ply", "-o", "o.txt"], ".glb, .obj or .ply"),
                         (["in.ply", "-o", "o.glb", "--max-error", "0"], "positive"), (["in.ply"], "-o"),
                         (["in.ply", "-o", "nowhere/o.glb"], "does not exist")):
        code, _, err = in_process("clean", *args)
        assert code == 2 and len(err.strip().splitlines()) == 1 and needle in err, err
    assert not (tmp_path / "o.glb").exists() and not (tmp_path / "o.txt").exists()


def test_clean_command_refits_unless_told_not_to(in_process, tmp_path):
    trimesh.creation.icosphere(subdivisions=5, radius=1.0).export(tmp_path / "ball.ply")
    code, _, err = in_process("clean", "ball.ply", "-o", "refit.ply", "--max-error", "0.003")
    assert code == 0, err
    code, _, err = in_process("clean", "ball.ply", "-o", "plain.ply", "--max-error", "0.003", "--no-refit")
    assert code == 0, err
    refit = json.loads((tmp_path / "refit.quality.json").read_text())
    assert refit["refit"]["accepted"] and "refit" not in json.loads((tmp_path / "plain.quality.json").read_text())
    off = []  # mean distance of surface samples to the true sphere, without and with the refit
    for name in ("plain.ply", "refit.ply"):
        points, _ = trimesh.sample.sample_surface(trimesh.load(tmp_path / name, process=False), 20000, seed=0)
        off.append(np.abs(np.linalg.norm(points, axis=1) - 1.0).mean())
    assert off[1] < 0.8 * off[0]


def test_clean_command_flattens_flat_sides_unless_told_not_to(in_process, tmp_path):
    cube = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    for _ in range(4):
        cube = cube.subdivide()
    bumps = np.random.default_rng(0).uniform(-0.01, 0.01, (len(cube.vertices), 1))
    trimesh.Trimesh(cube.vertices + cube.vertex_normals * bumps, cube.faces, process=False).export(tmp_path / "cube.ply")
    code, _, err = in_process("clean", "cube.ply", "-o", "flat.ply", "--max-error", "0.005")
    assert code == 0, err
    code, _, err = in_process("clean", "cube.ply", "-o", "bumpy.ply", "--max-error", "0.005", "--no-flatten")
    assert code == 0, err
    flat = trimesh.load(tmp_path / "flat.ply", process=False)
    bumpy = trimesh.load(tmp_path / "bumpy.ply", process=False)
    assert len(flat.faces) <= 24 < 200 < len(bumpy.faces)
    assert json.loads((tmp_path / "flat.quality.json").read_text())["planar"]["regions"] == 6
    assert "planar" not in json.loads((tmp_path / "bumpy.quality.json").read_text())
