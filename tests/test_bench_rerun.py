"""bench/bench_stage2_rerun.py on hand-made rows and folders: issue 6's target, the tables, the copies."""

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
import bench_stage2_rerun as rerun  # noqa: E402


def row(prompt, s1, s2, final, **extra):
    return {"run": prompt.replace(" ", "-"), "prompt": prompt, "returncode": 0, "stage1_chamfer_l1": s1, "stage2_chamfer_l1": s2,
            "chamfer_l1": final, "shape_right": True, "colour_right": True, "genus": 0, **extra}


def test_stage2_target_needs_thirty_percent_and_at_most_0_015():
    assert rerun.stage2_target(row("a red cube", 0.010, 0.0069, 0.0), "stage2_chamfer_l1")  # 31% below
    assert not rerun.stage2_target(row("a red cube", 0.010, 0.0071, 0.0), "stage2_chamfer_l1")
    assert not rerun.stage2_target(row("a red cone", 0.030, 0.0160, 0.0), "stage2_chamfer_l1")  # 47% below but above 0.015
    assert rerun.stage2_target(row("a red cone", 0.030, 0.0160, 0.0150), "chamfer_l1")
    assert not rerun.stage2_target({"prompt": "a red cone", "stage1_chamfer_l1": 0.03}, "chamfer_l1")  # no score: not met


def test_success_asks_the_torus_for_genus_one():
    from meshfusion.eval.bench import plain_prompt_success

    assert plain_prompt_success(row("a red cube", 0.01, 0.01, 0.03))
    assert not plain_prompt_success(row("a red cube", 0.01, 0.01, 0.0301))
    assert not plain_prompt_success(row("a red torus", 0.01, 0.01, 0.01))  # genus 0
    assert plain_prompt_success(row("a red torus", 0.01, 0.01, 0.01, genus=1))
    assert not plain_prompt_success(row("a red donut", 0.01, 0.01, 0.01))  # a synonym is the same shape
    assert not plain_prompt_success(row("a red cube", 0.01, 0.01, 0.01, colour_right=False))


def test_table_counts_by_shape():
    rows = [row("a red cube", 0.010, 0.006, 0.005, normal_consistency=0.96, faces=12),
            row("a blue cube", 0.010, 0.009, 0.008, normal_consistency=0.94, faces=12),
            row("a red ball", 0.005, 0.008, 0.009, normal_consistency=0.99, faces=300)]
    lines = rerun.table(rows).splitlines()
    assert lines[2] == "| cube | 2 | 0.0100 | 0.0075 | 0.0065 (2/2) | 1/2, 1/2 | 1/2 | 12 |"
    assert lines[3] == "| sphere | 1 | 0.0050 | 0.0080 | 0.0090 (1/1) | 0/1, 0/1 | 1/1 | 300 |"
    assert lines[4].startswith("| all | 3 | 0.0083 | 0.0077 | 0.0073 (3/3) | 1/3, 1/3 | 2/3 | 108 |")


def test_paired_differences_against_a_baseline():
    base = [row("a red cube", 0.01, 0.01, 0.0100), row("a blue cube", 0.01, 0.01, 0.0100), row("a red cone", 0.03, 0.02, 0.0200)]
    new = [row("a red cube", 0.01, 0.01, 0.0080), row("a blue cube", 0.01, 0.01, 0.0100), row("a red cone", 0.03, 0.02, 0.0230)]
    text = rerun.paired(new, base)
    assert "over 3 runs" in text and "+0.0003 ± 0.0015" in text and "better on 1, worse on 1" in text


def make_run(folder: Path, prompt: str, stage1: str) -> None:
    (folder / "stage1").mkdir(parents=True)
    (folder / "stage1" / "mesh.ply").write_text("mesh")
    (folder / "run.json").write_text(json.dumps({"prompt": prompt, "seed": 0, "config": {"seed": 0}, "stages": {"stage1": {"status": stage1}}}))


def test_copies_take_plain_runs_with_stage1_done_and_the_new_seed(tmp_path):
    source = tmp_path / "runs"
    make_run(source / "cube", "a red cube", "done")
    make_run(source / "marked", "a white cube with a red front", "done")
    make_run(source / "unfinished", "a red sphere", "running")
    runs = rerun.check_folders(source, tmp_path / "out")
    assert runs == [("cube", "a red cube")]
    from meshfusion.eval.bench import copy_stage1_run

    assert copy_stage1_run(source / "cube", tmp_path / "out" / "cube", seed=3) == "a red cube"
    record = json.loads((tmp_path / "out" / "cube" / "run.json").read_text())
    assert record["seed"] == 3 and record["config"]["seed"] == 3 and record["config"]["threads"] == 1
    assert (tmp_path / "out" / "cube" / "stage1" / "mesh.ply").read_text() == "mesh"
    assert json.loads((source / "cube" / "run.json").read_text())["seed"] == 0  # the source is left alone


def test_refuses_an_out_inside_the_source_a_missing_source_and_a_missing_baseline(tmp_path):
    source = tmp_path / "runs"
    make_run(source / "cube", "a red cube", "done")
    with pytest.raises(rerun.BenchInputError, match="inside it"):
        rerun.check_folders(source, source / "rerun")
    with pytest.raises(rerun.BenchInputError, match="not a folder of runs"):
        rerun.check_folders(tmp_path / "nope", tmp_path / "out")
    assert rerun.main(["--from", str(tmp_path / "nope"), "--out", str(tmp_path / "out")]) == 2
    # A missing baseline is refused before any run starts.
    assert rerun.main(["--from", str(source), "--out", str(tmp_path / "out"), "--baseline", str(tmp_path / "no-baseline")]) == 2
    assert not (tmp_path / "out").exists()
