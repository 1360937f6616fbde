"""`meshfusion eval DIR`: score a run folder.

For toy-world prompts: geometry against the exact ground truth (Chamfer-L1, F-score at 1% and 2% of the
ground truth's bounding-box diagonal), colour error, mark placement (Janus) for marked objects, the
evaluator's verdict on colour and textureless 4-view renders, genus. For every prompt: the mesh-quality
report, the capacity used (field parameters, tets, faces) and each stage's wall time and peak memory.
"""

from __future__ import annotations

import json
from pathlib import Path

from meshfusion.errors import UserError


def _stage_stats(run_dir: Path, name: str) -> dict:
    p = run_dir / name / "stats.json"
    return json.loads(p.read_text()) if p.exists() else {}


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
                out["stages"][name]["accuracy"] = {k: v for k, v in evaluate_toy_mesh(m, toy.without_view(), None, n=30000).items() if k in ("chamfer_l1", "fscore_1pct", "genus")}
    return out


def format_eval(result: dict) -> str:
    lines = [f"prompt: {result['prompt']}"]
    acc = result.get("accuracy")
    if acc:
        lines.append(f"chamfer-L1 {acc['chamfer_l1']:.4f}  F@1% {acc.get('fscore_1pct', 0):.3f}  F@2% {acc.get('fscore_2pct', 0):.3f}  genus {acc.get('genus')}")
        if "judged" in acc:
            lines.append(f"evaluator: {acc['judged']}  shape right {acc['shape_right']}  colour right {acc['colour_right']}")
        if "albedo_error" in acc:
            lines.append(f"mean albedo error {acc['albedo_error']:.3f}")
        if "janus" in acc:
            lines.append(f"mark on front only {acc['mark_front_only']}  janus {acc['janus']}  shares {acc['mark_share']}")
    q = result["quality"]
    lines.append(f"mesh: {q.get('faces')} faces, watertight {q.get('watertight')}, manifold3d {q.get('manifold3d_status', q.get('manifold3d'))}, genus {q.get('genus')}")
    for name, st in result["stages"].items():
        extra = st.get("accuracy", {})
        lines.append(f"{name}: {st['wall_time_s']:.1f} s, peak {st['peak_rss_mb']} MB" + (f", chamfer {extra['chamfer_l1']:.4f}" if extra else ""))
    return "\n".join(lines)
