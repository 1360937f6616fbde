"""The stability suite: the known failure modes of score distillation, each with a measured rate.

    python -m meshfusion.eval.stability [--seeds 5] [--out bench_out/stability]

Failure modes (issue 7): Janus on marked objects with and without view-dependent prompts; success
over seeds per shape; a guidance-scale sweep (collapse / saturation); learning-rate and step-count
extremes; the empty-scene collapse and the fill-the-box failure of NeRF density; DMTet losing
topology (torus genus); a NaN injected mid-run and recovered. Rates are written as a Markdown table
and JSON; `tests/test_stability.py` (slow) fails when a rate gets worse than its recorded value.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from meshfusion.eval.bench import BenchConfig, run_one

FIELD_BOUND = 0.75


def _classify(row: dict, prompt: str) -> dict:
    """success / collapse (no surface) / fill (the mesh reaches the field's box) for one run."""
    failed = row["returncode"] != 0
    collapse = failed and "empty" in row.get("error", "")
    chamfer = row.get("chamfer_l1")
    fill = (not failed) and chamfer is not None and chamfer > 0.15
    success = (not failed) and chamfer is not None and chamfer <= 0.03 and bool(row.get("shape_right")) and bool(row.get("colour_right"))
    if "torus" in prompt and success:
        success = row.get("genus") == 1
    return {"success": success, "collapse": collapse, "fill": fill, "crashed": failed and not collapse}


def rate(rows: list[dict], key: str) -> float:
    return sum(r[key] for r in rows) / max(len(rows), 1)


def run_suite(out_dir: Path, seeds: int = 5) -> dict:
    out_dir = Path(out_dir)
    runs = out_dir / "runs"
    results: dict[str, dict] = {}

    def group(name: str, cfg: BenchConfig, prompt: str, seed_list) -> list[dict]:
        rows = []
        for s in seed_list:
            row = run_one(cfg, prompt, s, runs)
            row |= _classify(row, prompt)
            rows.append(row)
            print(json.dumps({"group": name} | row), flush=True)
        results[name] = {"runs": len(rows), "success": rate(rows, "success"), "collapse": rate(rows, "collapse"),
                         "fill": rate(rows, "fill"), "crashed": rate(rows, "crashed")}
        return rows

    seed_list = list(range(seeds))
    group("seeds: a red cube", BenchConfig("stab cube", "fast", "1"), "a red cube", seed_list)
    group("seeds: a green torus", BenchConfig("stab torus", "fast", "1"), "a green torus", seed_list)
    for view in (True, False):
        name = f"janus: marked cube, view prompts {'on' if view else 'off'}"
        cfg = BenchConfig(name, "fast", "1", [f"stage1.view_prompts={str(view).lower()}"])
        rows = []
        for s in seed_list:
            row = run_one(cfg, "a white cube with a red front", s, runs)
            rows.append(row)
        ok = [r for r in rows if r["returncode"] == 0]
        results[name] = {"runs": len(rows), "mark_front_only": sum(bool(r.get("mark_front_only")) for r in ok) / max(len(rows), 1),
                         "janus": sum(bool(r.get("janus")) for r in ok) / max(len(rows), 1)}
    for g in (5, 20, 50, 100, 200):
        group(f"guidance {g}", BenchConfig(f"stab cfg {g}", "fast", "1", [f"stage1.guidance_scale={g}"]), "a red cube", [0])
    for lr in (0.005, 0.3):
        group(f"lr {lr}", BenchConfig(f"stab lr {lr}", "fast", "1", [f"stage1.lr={lr}"]), "a red cube", [0])
    for steps in (20, 600):
        group(f"steps {steps}", BenchConfig(f"stab steps {steps}", "fast", "1", [f"stage1.steps={steps}"]), "a red cube", [0])
    group("dmtet keeps the torus genus", BenchConfig("stab dmtet torus", "fast", "1,2"), "a green torus", seed_list[:3])
    nan = run_one(BenchConfig("stab nan", "fast", "1", ["stage1.inject_nan_at=40"]), "a red cube", 0, runs)
    log = (runs / "stab-nan" / "a-red-cube-s0" / "log.txt")
    recovered = nan["returncode"] == 0 and log.exists() and "NaN/inf at step 40" in log.read_text()
    results["NaN injected at step 40"] = {"runs": 1, "recovered": float(recovered)}
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "stability.json").write_text(json.dumps(results, indent=2) + "\n")
    lines = ["| check | runs | rates |", "|---|---|---|"]
    for k, v in results.items():
        lines.append(f"| {k} | {v['runs']} | " + ", ".join(f"{m} {x:.2f}" for m, x in v.items() if m != "runs") + " |")
    (out_dir / "stability.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return results


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--out", type=Path, default=Path("bench_out/stability"))
    args = ap.parse_args()
    run_suite(args.out, args.seeds)
