"""Evaluation metrics, the bench's Pareto front and the stability suite's bookkeeping, on hand-made cases."""

import json

import numpy as np
import pytest
import trimesh

from meshfusion.eval import metrics
from meshfusion.toyworld.shapes import ground_truth_mesh
from meshfusion.toyworld.world import ToyPrompt


def _quad(tilt_deg: float) -> trimesh.Trimesh:
    """A 2x2 square through the origin, turned by tilt_deg about the x axis."""
    v = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], dtype=float)
    c, s = np.cos(np.radians(tilt_deg)), np.sin(np.radians(tilt_deg))
    v = v @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]]).T
    return trimesh.Trimesh(v, [[0, 1, 2], [0, 2, 3]], process=False)


def test_normal_consistency_is_the_cosine_between_planes():
    assert metrics.normal_consistency(_quad(0), _quad(0), n=2000) == pytest.approx(1.0, abs=1e-6)
    assert metrics.normal_consistency(_quad(0), _quad(60), n=2000) == pytest.approx(0.5, abs=1e-6)
    flipped = _quad(0)
    flipped.faces = flipped.faces[:, ::-1]
    assert metrics.normal_consistency(_quad(0), flipped, n=2000) == pytest.approx(1.0, abs=1e-6)  # orientation-free


def test_volumetric_iou_of_two_offset_unit_boxes_is_a_third():
    a = trimesh.creation.box((1, 1, 1))
    b = trimesh.creation.box((1, 1, 1))
    b.apply_translation((0.5, 0, 0))
    assert metrics.volumetric_iou(a, b) == pytest.approx(1 / 3, abs=1e-9)
    assert metrics.volumetric_iou(a, a) == pytest.approx(1.0, abs=1e-9)
    assert metrics.volumetric_iou(a, _quad(0)) is None  # an open surface has no inside


def test_yaw_alignment_only_where_the_prompt_leaves_yaw_open():
    gt = ground_truth_mesh(ToyPrompt("cube", "red"))
    turned = metrics.turned_about_y(gt, 30.0)
    aligned, angle = metrics.align_yaw(turned, gt, ToyPrompt("cube", "red"))
    assert angle == pytest.approx(60.0)  # 30 + 60 = a quarter turn, which the cube does not see
    from meshfusion.mesh.distance import chamfer_l1

    assert chamfer_l1(aligned, gt, n=5000) < 1e-3 < chamfer_l1(turned, gt, n=5000)
    # a marked cube's front fixes its yaw; a sphere has no yaw to find
    assert metrics.align_yaw(turned, gt, ToyPrompt("cube", "white", "red"))[1] == 0.0
    assert metrics.align_yaw(turned, gt, ToyPrompt("sphere", "red"))[1] == 0.0


def test_yaw_alignment_finds_an_angle_between_the_coarse_steps():
    gt = ground_truth_mesh(ToyPrompt("cube", "red"))
    turned = metrics.turned_about_y(gt, 22.5)  # halfway between two 5° steps of the first search
    aligned, angle = metrics.align_yaw(turned, gt, ToyPrompt("cube", "red"))
    assert abs(angle - 67.5) <= 0.35  # within half a fine step (0.625°) of the true angle
    assert metrics.normal_consistency(aligned, gt) > 0.99
    coarse, _ = metrics.align_yaw(turned, gt, ToyPrompt("cube", "red"), refine=0)
    assert metrics.normal_consistency(coarse, gt) < metrics.normal_consistency(aligned, gt) - 0.02


@pytest.mark.parametrize("shape,genus", [("torus", 1), ("pyramid", 0)])
def test_the_ground_truth_scores_perfectly_against_itself(shape, genus):
    prompt = ToyPrompt(shape, "green")
    gt = ground_truth_mesh(prompt)
    out = metrics.evaluate_toy_mesh(gt, prompt, evaluator=None, n=20000)
    assert out["chamfer_l1"] < 1e-3
    assert out["fscore_1pct"] > 0.99 and out["normal_consistency"] > 0.99
    assert out["volumetric_iou"] == pytest.approx(1.0, abs=1e-6)
    assert out["genus"] == genus


def test_a_sphere_is_not_a_cube_by_every_metric():
    prompt = ToyPrompt("cube", "red")
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.6)
    out = metrics.evaluate_toy_mesh(sphere, prompt, evaluator=None, n=20000)
    assert out["chamfer_l1"] > 0.03 and out["volumetric_iou"] < 0.9 and out["normal_consistency"] < 0.95


def test_pareto_front_keeps_only_undominated_configurations():
    from meshfusion.eval.bench import summarise

    def row(config, wall, chamfer):
        return {"config": config, "tags": ["core"], "returncode": 0, "pipeline_wall_s": wall, "chamfer_l1": chamfer}

    rows = [row("fast", 10, 0.05), row("slow but better", 40, 0.02), row("slow and worse", 50, 0.06), row("fast", 12, 0.05)]
    front = {s["config"]: s["pareto"] for s in summarise(rows)}
    assert front == {"fast": True, "slow but better": True, "slow and worse": False}
    assert next(s for s in summarise(rows) if s["config"] == "fast")["wall_s"] == pytest.approx(11.0)


def test_stability_classification_and_regressions():
    from meshfusion.eval.stability import classify, regressions

    ok = {"returncode": 0, "chamfer_l1": 0.02, "shape_right": True, "colour_right": True, "genus": 1}
    assert classify(ok, "a green torus")["success"]
    assert not classify(ok | {"genus": 0}, "a green torus")["success"]
    assert classify(ok | {"chamfer_l1": 0.2}, "a red cube")["fill"]
    assert classify({"returncode": 1, "error": "stage1: the field is empty"}, "a red cube")["collapse"]

    baseline = {"groups": {"seeds: a red cube": {"runs": 5, "success": 0.4, "collapse": 0.0, "chamfer_mean": 0.05},
                           "NaN injected at step 40": {"runs": 1, "recovered": 1.0}}}
    same = {"seeds: a red cube": {"runs": 5, "success": 0.4, "collapse": 0.0, "chamfer_mean": 0.055},
            "NaN injected at step 40": {"runs": 1, "recovered": 1.0}}
    assert regressions(same, baseline) == []
    worse = {"seeds: a red cube": {"runs": 5, "success": 0.2, "collapse": 0.2, "chamfer_mean": 0.07},
             "NaN injected at step 40": {"runs": 1, "recovered": 0.0}}
    lines = regressions(worse, baseline)
    assert len(lines) == 4 and any("success" in x for x in lines) and any("recovered" in x for x in lines)


def test_the_recorded_stability_baseline_is_complete():
    from meshfusion.eval.stability import BASELINE, groups

    baseline = json.loads(BASELINE.read_text())
    names = {g.name for g in groups(baseline["seeds"])}
    assert names <= set(baseline["groups"]), names - set(baseline["groups"])


def test_eval_refuses_a_folder_that_is_not_a_run(tmp_path):
    from conftest import run_cli

    r = run_cli("eval", str(tmp_path), cwd=tmp_path)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and "not a meshfusion run folder" in r.stderr


def test_failed_runs_count_against_their_configuration():
    from meshfusion.eval.bench import coverage_by_shape, summarise

    good = {"config": "fast 1+3", "stages": "1+3", "tags": ["core", "coverage"], "returncode": 0, "pipeline_wall_s": 10.0,
            "chamfer_l1": 0.02, "shape_right": True, "colour_right": True, "prompt": "a red cube"}
    failed = {"config": "fast 1+3", "stages": "1+3", "tags": ["core", "coverage"], "returncode": 1, "prompt": "a blue cube",
              "error": "1 failed: boom"}
    all_failed = {"config": "broken", "stages": "1+3", "tags": ["core"], "returncode": 1, "prompt": "a red cube"}
    summary = {s["config"]: s for s in summarise([good, failed, all_failed])}
    assert summary["fast 1+3"]["runs"] == 2 and summary["fast 1+3"]["failed"] == 1
    assert summary["broken"]["failed"] == 1 and not summary["broken"]["pareto"]  # no numbers: not on the front
    cube = next(c for c in coverage_by_shape([good, failed]) if c["shape"] == "cube")
    assert cube["prompts"] == 2 and cube["failed"] == 1 and cube["success"] == 0.5


def test_chains_accept_only_increasing_stage_combinations():
    from meshfusion.eval.bench import Chain

    Chain("ok", "fast", ("1", "1+2+3"))
    for bad in (("1+2+3", "1+3"), ("1+3", "1"), (), ("2",)):
        with pytest.raises(ValueError):
            Chain("bad", "fast", bad)


def test_scores_are_strict_json():
    from meshfusion.eval.run_eval import finite_or_null

    x = finite_or_null({"a": float("nan"), "b": [1.0, float("inf")], "c": {"d": -float("inf"), "e": 2}})
    assert json.loads(json.dumps(x, allow_nan=False)) == {"a": None, "b": [1.0, None], "c": {"d": None, "e": 2}}


def test_the_evaluators_shape_branch_cannot_see_colour_or_brightness():
    """The shape branch reads standardised luminance: a render and the same render with its luminance
    scaled and shifted give the same shape logits; the colour branch does see the change."""
    import torch

    from meshfusion.eval.evaluator import ToyEvaluator, standardised_luminance

    torch.manual_seed(0)
    grey = torch.rand(2, 1, 32, 32).expand(2, 3, 32, 32)  # grey images: luminance = the value
    darker = 0.5 * grey + 0.1
    torch.testing.assert_close(standardised_luminance(darker), standardised_luminance(grey), atol=1e-5, rtol=0)
    model = ToyEvaluator().eval()
    with torch.no_grad():
        (s1, c1, _), (s2, c2, _) = model(grey), model(darker)
    torch.testing.assert_close(s1, s2, atol=1e-4, rtol=0)
    assert (c1 - c2).abs().max() > 1e-3


def test_mark_and_body_masks_from_the_front_back_and_a_corner():
    """A marked cube seen straight from the front shows only its mark, from behind only its body, and
    from a front corner above both; a plain cube has no mark pixels."""
    from meshfusion.cameras import Cameras, light_directions
    from meshfusion.eval.evaluator import mark_and_body_masks
    from meshfusion.toyworld.renderer import ToyRenderer

    cams = Cameras.from_lists([0, 180, 45, 45], [0, 0, 30, 30], [2.3] * 4)
    items = [("cube", "white", "red")] * 3 + [("cube", "white", None)]
    mark_mask, body_mask = mark_and_body_masks(ToyRenderer(size=32, max_batch=4), items, cams,
                                               light_directions(cams, None, max_angle_deg=0.0).numpy(), np.full(4, 0.5))
    assert not (mark_mask & body_mask).any()
    mark, body = mark_mask.sum((1, 2)), body_mask.sum((1, 2))
    assert mark[0] > 100 and body[0] <= 4  # the front face only (a few edge pixels at most)
    assert mark[1] == 0 and body[1] > 100
    assert 0.4 * body[2] < mark[2] < body[2]  # the front face; the side and top together show more (0.55 of it orthographically)
    assert mark[3] == 0 and body[3] > 200


def test_the_evaluator_loads_with_its_colour_branchs_width(tmp_path):
    import torch

    from meshfusion.checkpoint import save_checkpoint
    from meshfusion.eval.evaluator import ToyEvaluator, load_evaluator

    torch.manual_seed(0)
    model = ToyEvaluator(colour_width=8).eval()
    save_checkpoint(tmp_path / "ev.safetensors", dict(model.state_dict()), {"kind": "meshfusion-toy-evaluator"})
    loaded = load_evaluator(tmp_path / "ev.safetensors")
    assert not loaded.uses_camera and abs(loaded.marked_share - 1 / 6) < 1e-12  # weights without the share: the default
    x = torch.rand(2, 3, 32, 32)
    with torch.no_grad():
        for a, b in zip(model(x), loaded(x)):
            torch.testing.assert_close(a, b)


def test_a_camera_aware_evaluator_round_trips_and_refuses_a_view_without_its_camera(tmp_path):
    import torch

    from meshfusion.checkpoint import save_checkpoint
    from meshfusion.eval.evaluator import ToyEvaluator, load_evaluator

    torch.manual_seed(0)
    model = ToyEvaluator(colour_width=8, camera=True).eval()
    save_checkpoint(tmp_path / "ev.safetensors", dict(model.state_dict()), {"kind": "meshfusion-toy-evaluator", "marked_share": 0.5})
    loaded = load_evaluator(tmp_path / "ev.safetensors")
    assert loaded.uses_camera and loaded.marked_share == 0.5  # the multi-view verdict's mark prior
    x, cam = torch.rand(2, 3, 32, 32), torch.randn(2, 6)
    with torch.no_grad():
        for a, b in zip(model(x, cam), loaded(x, cam)):
            torch.testing.assert_close(a, b)
        # the camera reaches the colour and mark logits, not the shape's
        other = loaded(x, torch.randn(2, 6))
        assert torch.equal(other[0], loaded(x, cam)[0]) and not torch.allclose(other[1], loaded(x, cam)[1])
    with pytest.raises(ValueError, match="camera"):
        loaded(x)


def test_region_shares_of_hand_made_masks():
    """A 32×32 view whose left half is body and whose top-right 4×4 cell is mark: each 8×8 cell's
    shares of background, body and mark sum to 1 and are the masks' fractions."""
    import torch

    from meshfusion.eval.evaluator import region_shares

    mark, body = torch.zeros(1, 32, 32, dtype=torch.bool), torch.zeros(1, 32, 32, dtype=torch.bool)
    body[0, :, :16] = True
    mark[0, :4, 28:] = True
    mark[0, 4:6, 28:] = True  # half of the cell below it
    shares = region_shares(mark, body)  # [1, 3, 8, 8]: background, body, mark
    assert shares.shape == (1, 3, 8, 8)
    torch.testing.assert_close(shares.sum(1), torch.ones(1, 8, 8))
    assert torch.all(shares[0, 1, :, :4] == 1) and torch.all(shares[0, 1, :, 4:] == 0)
    assert shares[0, 2, 0, 7] == 1 and shares[0, 2, 1, 7] == 0.5 and shares[0, 0, 1, 7] == 0.5
    assert shares[0, 2].sum() == 1.5 and shares[0, 0, 7, 7] == 1


def test_a_region_evaluator_round_trips_labels_regions_and_needs_the_camera(tmp_path):
    import torch

    from meshfusion.checkpoint import save_checkpoint
    from meshfusion.eval.evaluator import ToyEvaluator, load_evaluator

    torch.manual_seed(0)
    model = ToyEvaluator(colour_width=8, regions=True).eval()
    save_checkpoint(tmp_path / "ev.safetensors", dict(model.state_dict()), {"kind": "meshfusion-toy-evaluator", "marked_share": 0.4})
    loaded = load_evaluator(tmp_path / "ev.safetensors")
    assert loaded.uses_regions and loaded.uses_camera and loaded.marked_share == 0.4
    x, cam = torch.rand(2, 3, 32, 32), torch.randn(2, 6)
    with torch.no_grad():
        out = loaded(x, cam, return_regions=True)
        assert out[3].shape == (2, 3, 8, 8)
        for a, b in zip(model(x, cam, return_regions=True), out):
            torch.testing.assert_close(a, b)
        # the camera reaches the colour and mark logits (through the colour branch), not the shape's
        other = loaded(x, torch.randn(2, 6))
        assert torch.equal(other[0], out[0]) and not torch.allclose(other[1], out[1]) and not torch.allclose(other[2], out[2])
    with pytest.raises(ValueError, match="camera"):
        loaded(x)
    with pytest.raises(ValueError, match=r"camera must be camera_features \[B, 6\]"):
        loaded(x, torch.randn(1, 6))
    with pytest.raises(ValueError, match="not both"):
        ToyEvaluator(camera=True, regions=True)
    with pytest.raises(ValueError, match="region"):
        ToyEvaluator(colour_width=8)(x, return_regions=True)


def test_a_region_evaluators_mark_head_reads_the_cells_labelled_mark():
    """With a region head that labels one cell mark and the rest body, the mark head's input holds
    that cell's features, the body-pooled ones the mean of the others, and the region shares."""
    import torch
    from torch import nn

    from meshfusion.eval.evaluator import ToyEvaluator

    torch.manual_seed(0)
    model = ToyEvaluator(colour_width=8, regions=True).eval()
    features = torch.randn(2, 32, 8, 8)
    model.colour_features = nn.Module()
    model.colour_features.forward = lambda x: features

    class Regions(nn.Module):
        def forward(self, f):
            logits = torch.zeros(f.shape[0], 3, 8, 8)
            logits[:, 1] = 50.0  # body everywhere ...
            logits[:, 2, 2, 3] = 100.0  # ... but the cell (2, 3): mark
            return logits

    seen = {}
    model.region_head = Regions()
    model.mark_head = nn.Module()
    model.mark_head.forward = lambda x: seen.setdefault("mark_in", x)[:, :8]
    model(torch.rand(2, 3, 32, 32), torch.randn(2, 6))
    x = seen["mark_in"]  # [mark-pooled 32, body-pooled 32, body share, mark share, camera 6]
    torch.testing.assert_close(x[:, :32], features[:, :, 2, 3])
    others = torch.ones(8, 8, dtype=torch.bool)
    others[2, 3] = False
    torch.testing.assert_close(x[:, 32:64], features[:, :, others].mean(-1), atol=1e-5, rtol=0)
    torch.testing.assert_close(x[:, 64:66], torch.tensor([[63 / 64, 1 / 64]] * 2))


def test_the_multi_view_verdict_uses_the_views_cameras_and_the_evaluators_marked_share():
    import torch

    from meshfusion.cameras import four_views
    from meshfusion.eval.evaluator import ToyEvaluator, evaluator_camera, judge, mark_log_prior, multi_view_log_probs, prompt_log_scores
    from meshfusion.toyworld.world import ToyPrompt

    torch.manual_seed(0)
    model = ToyEvaluator(colour_width=8, camera=True).eval()
    views, cams = torch.rand(4, 3, 32, 32), four_views()
    with torch.no_grad():
        direct = [x.log_softmax(-1).sum(0) for x in model(views, evaluator_camera(cams))]
    s, c, m = multi_view_log_probs(model, views, cams)
    torch.testing.assert_close(s, direct[0])
    torch.testing.assert_close(c, direct[1])
    torch.testing.assert_close(m, direct[2] - 0.5 * 3 * mark_log_prior(1 / 6))
    model.marked_share = 0.5  # as load_evaluator sets it from the checkpoint
    torch.testing.assert_close(multi_view_log_probs(model, views, cams)[2], direct[2] - 0.5 * 3 * mark_log_prior(0.5))
    # judge and prompt_log_scores pass the cameras on (without them this evaluator refuses)
    from meshfusion.toyworld.world import COLOURS, SHAPES

    m_now = multi_view_log_probs(model, views, cams)[2]
    mk = int(m_now.argmax())
    assert judge(model, views, cams) == {"shape": SHAPES[int(s.argmax())], "colour": COLOURS[int(c.argmax())],
                                         "mark": COLOURS[mk - 1] if mk else None}
    cube = ToyPrompt("cube", "red")
    assert torch.isclose(prompt_log_scores(model, views, [cube], cameras=cams)[0], s[0] + c[0] + multi_view_log_probs(model, views, cams)[2][0])
    with pytest.raises(ValueError, match="camera"):
        judge(model, views)


@pytest.mark.parametrize("caption, mark", [("a white cube with a red front", "red"), ("a white cube", None),
                                           ("a blue sphere with a yellow front", "yellow"), ("a green cube", None)])
def test_the_four_view_verdict_credits_a_mark_only_one_view_sees(caption, mark):
    """Only the front preview view sees a marked cube's mark; the multi-view verdict must still name it
    (summing the views' log-probabilities alone said "no mark"), and must not invent one on a plain object."""
    from meshfusion.cameras import four_views
    from meshfusion.eval.evaluator import judge, load_evaluator
    from meshfusion.eval.metrics import four_view_images
    from meshfusion.prompt import parse_toy_prompt
    from meshfusion.toyworld.shapes import ground_truth_mesh

    p = parse_toy_prompt(caption)
    assert judge(load_evaluator(), four_view_images(ground_truth_mesh(p)), four_views()) == {"shape": p.shape, "colour": p.colour, "mark": mark}


def test_volumetric_iou_of_a_mesh_manifold3d_rejects_is_none():
    # the marked cube's ground truth: its front face has vertices of its own (for the mark's colour),
    # so its edges are open there; manifold3d 4 raises on it, earlier versions return a status
    from meshfusion.mesh.manifold import to_manifold

    split = ground_truth_mesh(ToyPrompt("cube", "white", mark="red"))
    assert to_manifold(split.vertices, split.faces) == (None, "NotManifold")
    assert metrics.volumetric_iou(split, trimesh.creation.box((0.8, 0.8, 0.8))) is None


def test_loading_files_that_are_not_evaluator_weights_is_a_clear_error(tmp_path):
    import torch

    from meshfusion.checkpoint import save_checkpoint
    from meshfusion.errors import UserError
    from meshfusion.eval.evaluator import load_evaluator

    with pytest.raises(UserError, match="missing"):
        load_evaluator(tmp_path / "none.safetensors")
    (tmp_path / "bad.safetensors").write_bytes(b"not a safetensors file")
    with pytest.raises(UserError, match="corrupt"):
        load_evaluator(tmp_path / "bad.safetensors")
    # a colour head but no colour branch: named, not a KeyError
    save_checkpoint(tmp_path / "half.safetensors", {"colour_head.weight": torch.zeros(7, 4)}, {"kind": "meshfusion-toy-evaluator"})
    with pytest.raises(UserError, match=r"not evaluator weights \(no colour_features.0.0.weight\)"):
        load_evaluator(tmp_path / "half.safetensors")
