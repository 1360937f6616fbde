"""`meshfusion eval DIR`: score a run folder.

For toy-world prompts: geometry against the exact ground truth (Chamfer-L1, F-score at 1% and 2% of the
ground truth's bounding-box diagonal), colour error, mark placement (Janus) for marked objects, the
evaluator's verdict on colour and textureless 4-view renders, genus. For every prompt: the mesh-quality
report, the capacity used (field parameters, tets, faces) and each stage's wall time and peak memory.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from meshfusion.errors import UserError


def finite_or_null(x):
    """x with every NaN or infinity replaced by None, so that the JSON is strict (browsers, jq)."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: finite_or_null(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [finite_or_null(v) for v in x]
    return x


def _stage_stats(run_dir: Path, name: str) -> dict:
    p = run_dir / name / "stats.json"
    return json.loads(p.read_text()) if p.exists() else {}


def _last_stage(record: dict) -> str | None:
    done = [(st.get("finished") or "", name) for name, st in record["stages"].items() if st["status"] == "done"]
    return max(done)[1] if done else None


def _capacity(run_dir: Path, record: dict, stages: dict, mesh) -> dict:
    """What the run modelled against what the scene needs: field parameters and tets in use, and
    the final faces against the fewest faces within stage 3's error bound, plus the faces stage 3
    adds along colour boundaries (stage 3's own output is that by construction; any other final
    mesh is simplified here to find out)."""
    s3 = record["config"].get("stage3", {})
    max_error = float(s3.get("max_error", 0.005))
    out: dict = {"final_stage": _last_stage(record), "final_faces": int(len(mesh.faces)), "error_bound": max_error}
    for name, st in stages.items():
        for key in ("field_parameters", "field_parameters_in_use", "tets", "tets_in_use", "faces"):
            if key in st["capacity"]:
                out[f"{name}_{key}"] = st["capacity"][key]
    if out["final_stage"] == "stage3" and s3.get("max_faces") is None:
        out["faces_needed"] = out["final_faces"]
        return out
    # a face cap may have bound stage 3: simplify its input again without one
    source = mesh
    stage3_input = record["stages"].get("stage3", {}).get("input") if out["final_stage"] == "stage3" else None
    if stage3_input and (run_dir / stage3_input / "mesh.glb").is_file():
        import trimesh

        source = trimesh.load(run_dir / stage3_input / "mesh.glb", force="mesh", process=False)
    from meshfusion.mesh.io import MeshInputError
    from meshfusion.config import Stage3Config
    from meshfusion.mesh.pipeline import clean_mesh, planar_settings

    d = Stage3Config()
    planar = planar_settings(
        bool(s3.get("flatten_planes", d.flatten_planes)),
        float(s3.get("planar_angle_deg", d.planar_angle_deg)),
        float(s3.get("planar_max_move", d.planar_max_move)),
        bool(s3.get("polyhedron_from_planes", d.polyhedron_from_planes)),
    )
    try:
        out["faces_needed"] = int(len(clean_mesh(source, max_error=max_error, planar=planar).mesh.faces))
    except MeshInputError:
        out["faces_needed"] = None
    return out


def evaluate_run(run_dir: Path, with_evaluator: bool = True) -> dict:
    import trimesh

    run_dir = Path(run_dir)
    record_path = run_dir / "run.json"
    if not record_path.exists():
        raise UserError(f"{run_dir} is not a meshfusion run folder (no run.json)")
    record = json.loads(record_path.read_text())
    prompt = record["prompt"]
    final = run_dir / (record.get("final_mesh") or "mesh.glb")
    if not final.exists():
        raise UserError(f"{run_dir} has no final mesh yet: run or resume it first")
    out: dict = {"prompt": prompt, "run": str(run_dir), "stages": {}}
    for name, st in record["stages"].items():
        if st["status"] != "done":
            continue
        out["stages"][name] = {"wall_time_s": st["wall_time_s"], "peak_rss_mb": st["peak_rss_mb"], "capacity": _stage_stats(run_dir, name)}
    out["total_wall_time_s"] = round(sum(s["wall_time_s"] for s in out["stages"].values()), 2)
    mesh = trimesh.load(final, force="mesh", process=False)
    from meshfusion.mesh.quality import quality_report

    q = quality_report(mesh, check_self_intersections=len(mesh.faces) < 200000)
    out["quality"] = q
    out["capacity"] = _capacity(run_dir, record, out["stages"], mesh)
    try:
        from meshfusion.prompt import parse_toy_prompt

        toy = parse_toy_prompt(prompt)
    except UserError:
        toy = None
    if toy is not None and record["config"].get("prior", "toy") == "toy":
        from meshfusion.eval.metrics import evaluate_toy_mesh

        evaluator = None
        if with_evaluator:
            from meshfusion.eval.evaluator import load_evaluator

            evaluator = load_evaluator()
        out["accuracy"] = evaluate_toy_mesh(mesh, toy.without_view(), evaluator)
        for name in out["stages"]:
            stage_mesh = run_dir / name / "mesh.glb"
            if stage_mesh.exists() and name != "stage3":
                m = trimesh.load(stage_mesh, force="mesh", process=False)
                acc = evaluate_toy_mesh(m, toy.without_view(), None, n=30000, light=True)
                out["stages"][name]["accuracy"] = {k: v for k, v in acc.items() if k in ("chamfer_l1", "fscore_1pct", "genus")}
    return out


def format_eval(result: dict) -> str:
    lines = [f"prompt: {result['prompt']}"]
    acc = result.get("accuracy")
    if acc:
        lines.append(f"chamfer-L1 {acc['chamfer_l1']:.4f}  F@1% {acc.get('fscore_1pct', 0):.3f}  F@2% {acc.get('fscore_2pct', 0):.3f}  genus {acc.get('genus')}")
        iou = acc.get("volumetric_iou")
        lines.append(f"normal consistency {acc.get('normal_consistency', float('nan')):.3f}  volumetric IoU {'n/a' if iou is None else f'{iou:.3f}'}"
                     f"  yaw aligned by {acc.get('yaw_aligned_deg', 0):.0f} deg")
        if "judged" in acc:
            lines.append(f"evaluator: {acc['judged']}  shape right {acc['shape_right']}  colour right {acc['colour_right']}"
                         f"  R@1 colour {acc['r_at_1_colour']:.0f} textureless {acc['r_at_1_textureless']:.0f}")
        if "albedo_error" in acc:
            lines.append(f"mean albedo error {acc['albedo_error']:.3f}")
        if "janus" in acc:
            lines.append(f"mark on front only {acc['mark_front_only']}  janus {acc['janus']}  shares {acc['mark_share']}")
    q = result["quality"]
    lines.append(f"mesh: {q.get('faces')} faces, watertight {q.get('watertight')}, manifold3d {q.get('manifold3d_status', q.get('manifold3d'))}, genus {q.get('genus')}")
    cap = result.get("capacity", {})
    if cap:
        lines.append(f"capacity: final {cap['final_faces']} faces, {cap.get('faces_needed')} needed within {cap['error_bound']:.3%} of the diagonal; "
                     + ", ".join(f"{k} {v}" for k, v in cap.items() if k.startswith("stage")))
    for name, st in result["stages"].items():
        extra = st.get("accuracy", {})
        lines.append(f"{name}: {st['wall_time_s']:.1f} s, peak {st['peak_rss_mb']} MB" + (f", chamfer {extra['chamfer_l1']:.4f}" if extra else ""))
    return "\n".join(lines)
