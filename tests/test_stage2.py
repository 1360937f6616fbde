"""Stage 2 (DMTet) from a short stage-1 run: artifact, watertight mesh, kept tet grid, resume equality."""

import json

import numpy as np
import pytest
import trimesh
from prior_fixture import prior_env  # noqa: F401  (fixture)

STAGE1 = ["--set", "stage1.steps=10", "--set", "stage1.grid_res_start=9", "--set", "stage1.grid_res=17"]
STAGE2 = ["--set", "stage2.steps=6", "--set", "stage2.tet_res=12", "--set", "stage2.resolution=32", "--set", "stage2.checkpoint_every=3"]


@pytest.fixture(scope="module")
def stage1_run(tmp_path_factory, prior_env):  # noqa: F811
    from conftest import run_cli

    root = tmp_path_factory.mktemp("s2")
    r = run_cli("run", "a red cube", "--stages", "1", "--out", "run", *STAGE1, cwd=root, stages="", **prior_env)
    assert r.returncode == 0, r.stderr
    return root


def test_stage2_refines_into_a_watertight_mesh_and_keeps_the_grid(stage1_run, prior_env):  # noqa: F811
    from conftest import run_cli

    r = run_cli("run", "a red cube", "--stages", "2", "--out", "run", *STAGE1, *STAGE2, cwd=stage1_run, stages="", **prior_env)
    assert r.returncode == 0, r.stderr
    d = stage1_run / "run"
    stats = json.loads((d / "stage2/stats.json").read_text())
    assert stats["tets"] == 6 * 12**3 and stats["faces"] > 0
    mesh = trimesh.load(d / "stage2/mesh.ply", process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    assert np.asarray(mesh.visual.vertex_colors).shape[0] == len(mesh.vertices)
    from meshfusion.checkpoint import latest_checkpoint

    _, tensors, _ = latest_checkpoint(d / "stage2")
    assert tensors["stage.tetgrid.tets"].shape == (6 * 12**3, 4)
    assert json.loads((d / "run.json").read_text())["final_mesh"] == "mesh.glb"


def test_stage2_refused_without_stage1(tmp_path, prior_env):  # noqa: F811
    from conftest import run_cli

    r = run_cli("run", "a red cube", "--stages", "2", "--out", "fresh", cwd=tmp_path, stages="", **prior_env)
    assert r.returncode == 2 and "stage 1" in r.stderr.lower()
    assert not (tmp_path / "fresh").exists()


def test_stage2_uniform_adam_option_reaches_the_optimizer(stage1_run, prior_env, tmp_path):  # noqa: F811
    import shutil

    from conftest import run_cli
    from meshfusion.checkpoint import latest_checkpoint

    shutil.copytree(stage1_run / "run", tmp_path / "run", ignore=shutil.ignore_patterns("stage2", "stage3"))
    r = run_cli("run", "a red cube", "--stages", "2", "--out", "run", *STAGE1, *STAGE2, "--set", "stage2.optimizer=uniform_adam",
                cwd=tmp_path, stages="", **prior_env)
    assert r.returncode == 0, r.stderr
    _, _, meta = latest_checkpoint(tmp_path / "run" / "stage2")
    groups = meta["stage_meta"]["optimizer"]["param_groups"]
    assert [g["uniform"] for g in groups] == [True, False]  # surface: one step size per tensor; colours: Adam
    assert trimesh.load(tmp_path / "run" / "stage2" / "mesh.ply", process=False).is_watertight


def test_stage2_denoise_moves_only_the_vertices_of_the_same_surface(stage1_run, prior_env, tmp_path):  # noqa: F811
    import shutil

    from conftest import run_cli
    from meshfusion.mesh.intersect import self_intersecting_pairs

    plain = tmp_path / "plain"
    denoised = tmp_path / "denoised"
    for d, extra in ((plain, []), (denoised, ["--set", "stage2.denoise_iterations=10"])):
        shutil.copytree(stage1_run / "run", d, ignore=shutil.ignore_patterns("stage2", "stage3"))
        r = run_cli("run", "a red cube", "--stages", "2", "--out", str(d), *STAGE1, *STAGE2, *extra, cwd=tmp_path, stages="", **prior_env)
        assert r.returncode == 0, r.stderr
    a = trimesh.load(plain / "stage2/mesh.ply", process=False)
    b = trimesh.load(denoised / "stage2/mesh.ply", process=False)
    np.testing.assert_array_equal(a.faces, b.faces)  # the same DMTet surface, smoothed
    assert np.abs(a.vertices - b.vertices).max() > 1e-4
    assert b.is_watertight and b.volume > 0 and len(self_intersecting_pairs(b.vertices, b.faces)) == 0
    stats = json.loads((denoised / "stage2/stats.json").read_text())
    # Few vertices had to go back (a crossing the filter made); most of the surface moved.
    assert stats["denoise_gave_up"] is False and stats["denoise_reverted_vertices"] < 0.1 * len(b.vertices)


def test_surface_learning_rate_decays_from_lr_to_three_tenths():
    from stages.stage2_dmtet import surface_learning_rate

    assert surface_learning_rate(0, 10, 0.08) == pytest.approx(0.08)
    assert surface_learning_rate(9, 10, 0.08) == pytest.approx(0.024)
    assert surface_learning_rate(3, 7, 0.08) == pytest.approx(0.08 * 0.3**0.5)  # halfway: the geometric mean
    assert surface_learning_rate(0, 1, 0.08) == pytest.approx(0.08)  # a one-step run
