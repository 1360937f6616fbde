"""`meshfusion bench`: accuracy against wall time over presets, stage combinations and knobs.

Every configuration runs the real pipeline (`meshfusion run` in a child process, so each run's time and
memory are its own) over a prompt set and seeds, is scored by `meshfusion eval`, and becomes one point
on the chart: Chamfer-L1 (lower is better), F-score and R-precision against mean wall time, with the
Pareto front (no other point both faster and more accurate) drawn.
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

QUICK_PROMPTS = ["a red cube", "a green torus", "a blue sphere"]
FULL_PROMPTS = ["a red cube", "a green torus", "a blue sphere", "a yellow cone", "an orange pyramid", "a white cylinder",
                "a purple torus", "a green pyramid", "a white cube with a red front"]


@dataclass
class BenchConfig:
    name: str
    preset: str
    stages: str
    overrides: list[str] = field(default_factory=list)


QUICK_CONFIGS = [
    BenchConfig("fast 1+3", "fast", "1,3"),
    BenchConfig("fast 1+2+3", "fast", "1,2,3"),
]
FULL_CONFIGS = QUICK_CONFIGS + [
    BenchConfig("fast 1", "fast", "1"),
    BenchConfig("default 1+3", "default", "1,3"),
    BenchConfig("default 1+2+3", "default", "1,2,3"),
    BenchConfig("fast 1+3, 64px", "fast", "1,3", ["stage1.resolution=64"]),
    BenchConfig("fast 1+2+3, adaptive tets", "fast", "1,2,3", ["stage2.tet_grid=adaptive"]),
]


def r_precision(mesh, prompt, evaluator) -> dict:
    """R@1 as DreamFusion computes it: does the evaluator rank the true prompt first among the prompt set?

    Colour renders rank all plain and marked toy prompts; textureless renders rank the six shapes.
    """
    from meshfusion.eval.evaluator import prompt_log_scores
    from meshfusion.eval.metrics import four_view_images
    from meshfusion.toyworld.world import SHAPES, ToyPrompt, marked_prompts, plain_prompts

    everything = plain_prompts() + marked_prompts()
    scores = prompt_log_scores(evaluator, four_view_images(mesh), everything)
    colour_hit = everything[int(scores.argmax())] == prompt.without_view()
    shapes = [ToyPrompt(s) for s in SHAPES]
    tex = prompt_log_scores(evaluator, four_view_images(mesh, textureless=True), shapes, use_colour=False)
    return {"r_at_1_colour": float(colour_hit), "r_at_1_textureless": float(shapes[int(tex.argmax())].shape == prompt.shape)}


def run_one(cfg: BenchConfig, prompt: str, seed: int, out_root: Path) -> dict:
    import trimesh

    from meshfusion.eval.evaluator import load_evaluator
    from meshfusion.eval.run_eval import evaluate_run
    from meshfusion.prompt import parse_toy_prompt
    from meshfusion.run_folder import slugify as slug

    out = out_root / slug(cfg.name) / f"{slug(prompt)}-s{seed}"
    cmd = [sys.executable, "-m", "meshfusion", "run", prompt, "--preset", cfg.preset, "--stages", cfg.stages,
           "--out", str(out), "--seed", str(seed), "--force"]
    for o in cfg.overrides:
        cmd += ["--set", o]
    t0 = time.time()
    r = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.time() - t0
    row = {"config": cfg.name, "prompt": prompt, "seed": seed, "returncode": r.returncode, "process_wall_s": round(wall, 2)}
    if r.returncode != 0:
        row["error"] = (r.stderr.strip().splitlines() or ["?"])[-1]
        return row
    ev = evaluate_run(out)
    acc = ev.get("accuracy", {})
    row |= {"pipeline_wall_s": ev["total_wall_time_s"], "chamfer_l1": acc.get("chamfer_l1"), "fscore_1pct": acc.get("fscore_1pct"),
            "fscore_2pct": acc.get("fscore_2pct"), "shape_right": acc.get("shape_right"), "colour_right": acc.get("colour_right"),
            "genus": acc.get("genus"), "mark_front_only": acc.get("mark_front_only"), "janus": acc.get("janus"), "faces": ev["quality"]["faces"], "watertight": ev["quality"]["watertight"],
            "peak_rss_mb": max((s["peak_rss_mb"] or 0) for s in ev["stages"].values())}
    mesh = trimesh.load(out / "mesh.glb", force="mesh", process=False)
    row |= r_precision(mesh, parse_toy_prompt(prompt), load_evaluator())
    return row


def summarise(rows: list[dict]) -> list[dict]:
    import numpy as np

    out = []
    for name in dict.fromkeys(r["config"] for r in rows):
        rs = [r for r in rows if r["config"] == name]
        ok = [r for r in rs if r["returncode"] == 0]
        mean = lambda k: float(np.mean([r[k] for r in ok if r.get(k) is not None])) if ok else float("nan")  # noqa: E731
        out.append({"config": name, "runs": len(rs), "failed": len(rs) - len(ok), "wall_s": mean("pipeline_wall_s"),
                    "chamfer_l1": mean("chamfer_l1"), "fscore_1pct": mean("fscore_1pct"), "fscore_2pct": mean("fscore_2pct"),
                    "r_at_1_colour": mean("r_at_1_colour"), "r_at_1_textureless": mean("r_at_1_textureless"),
                    "faces": mean("faces"), "peak_rss_mb": mean("peak_rss_mb")})
    for s in out:  # Pareto: no other config both faster and with lower Chamfer
        s["pareto"] = not any(o is not s and o["wall_s"] <= s["wall_s"] and o["chamfer_l1"] <= s["chamfer_l1"]
                              and (o["wall_s"] < s["wall_s"] or o["chamfer_l1"] < s["chamfer_l1"]) for o in out)
    return out


def chart(summary: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    for ax, key, label in zip(axes, ("chamfer_l1", "fscore_1pct", "r_at_1_colour"), ("Chamfer-L1 (lower is better)", "F-score @1% (higher is better)", "R@1, colour renders")):
        xs = [s["wall_s"] for s in summary]
        ys = [s[key] for s in summary]
        ax.scatter(xs, ys, c=["tab:red" if s["pareto"] else "tab:blue" for s in summary])
        for s, x, y in zip(summary, xs, ys):
            ax.annotate(s["config"], (x, y), fontsize=7, xytext=(3, 3), textcoords="offset points")
        front = sorted((s for s in summary if s["pareto"]), key=lambda s: s["wall_s"])
        ax.plot([s["wall_s"] for s in front], [s[key] for s in front], "r--", lw=1, label="Pareto front (Chamfer vs time)")
        ax.set_xlabel("mean wall time per prompt, s (2 CPU cores)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def run_bench(out_dir: Path, quick: bool = False, seeds: tuple[int, ...] | None = None) -> list[dict]:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    configs = QUICK_CONFIGS if quick else FULL_CONFIGS
    prompts = QUICK_PROMPTS if quick else FULL_PROMPTS
    seeds = seeds or ((0,) if quick else (0, 1))
    rows = []
    for cfg in configs:
        for prompt in prompts:
            for seed in seeds:
                row = run_one(cfg, prompt, seed, out_dir / "runs")
                rows.append(row)
                print(json.dumps(row), flush=True)
    summary = summarise(rows)
    (out_dir / "bench.json").write_text(json.dumps({"rows": rows, "summary": summary}, indent=2) + "\n")
    with open(out_dir / "bench.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(summary[0]))
        w.writeheader()
        w.writerows(summary)
    md = ["| config | runs | failed | wall s | Chamfer-L1 | F@1% | F@2% | R@1 colour | R@1 textureless | faces | peak MB | Pareto |", "|" + "---|" * 12]
    for s in summary:
        md.append(f"| {s['config']} | {s['runs']} | {s['failed']} | {s['wall_s']:.1f} | {s['chamfer_l1']:.4f} | {s['fscore_1pct']:.3f} | {s['fscore_2pct']:.3f} | "
                  f"{s['r_at_1_colour']:.2f} | {s['r_at_1_textureless']:.2f} | {s['faces']:.0f} | {s['peak_rss_mb']:.0f} | {'yes' if s['pareto'] else ''} |")
    (out_dir / "bench.md").write_text("\n".join(md) + "\n")
    chart(summary, out_dir / "bench.png")
    print("\n".join(md))
    return summary
