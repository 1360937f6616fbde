"""Stage-1 benchmark: step speed and memory, and accuracy over toy prompts and seeds.

    python bench/bench_stage1.py speed
    python bench/bench_stage1.py accuracy [--preset fast] [--prompts all|quick] [--seeds 1] [--out bench_out/stage1]

Targets (issue 5): Chamfer-L1 ≤ 0.03 and the evaluator names shape and colour for every plain prompt;
default ≤ 120 s, fast ≤ 30 s; ≥ 9/10 seeds for "a red cube" and "a green torus" (torus genus 1);
one step at 64×64 with 64 samples ≤ 60 ms (32×32 ≤ 20 ms); peak memory ≤ 2 GB.
"""

from __future__ import annotations

import argparse
import json
import resource
import time
from pathlib import Path

import torch


def speed(threads: int = 1) -> dict:
    from meshfusion.cameras import light_directions, sample_cameras
    from meshfusion.fields.voxel_field import VoxelField, VoxelFieldConfig
    from meshfusion.render.volume import render

    torch.set_num_threads(threads)
    out = {}
    for size in (32, 64):
        field = VoxelField(VoxelFieldConfig(resolution=33))
        g = torch.Generator().manual_seed(0)
        times = []
        for i in range(12):
            cams = sample_cameras(1, g)
            t = time.perf_counter()
            r = render(field, cams, size, n_samples=64, generator=g, shading="lambertian", light_dirs=light_directions(cams, g), background=0.5)
            (r["image"].mean() + r["alpha"].mean()).backward()
            times.append(time.perf_counter() - t)
        out[f"render_backward_{size}px_64spp_ms"] = round(1000 * sorted(times[2:])[len(times[2:]) // 2], 1)
    out["peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
    out["threads"] = threads
    return out


def accuracy(preset: str, prompts: list[str], seeds: list[int], out_dir: Path) -> list[dict]:
    """Stage 1 of ``preset`` for every prompt and seed, scored with the evaluator; each row gets ``success`` (issue 5)."""
    from meshfusion.eval.bench import Chain, Job, plain_prompt_success, run_chain_safely
    from meshfusion.run_folder import slugify

    chain = Chain(preset, preset, ("1",))
    rows = []
    for p in prompts:
        for s in seeds:
            row = run_chain_safely(Job(chain, p, s, out_dir / slugify(preset) / f"{slugify(p)}-s{s}"))[0]
            row["success"] = plain_prompt_success(row)
            rows.append(row)
            print(json.dumps(row), flush=True)
    ok = sum(r["success"] for r in rows)
    print(f"success {ok}/{len(rows)}; mean wall {sum(r.get('pipeline_wall_s') or 0 for r in rows) / len(rows):.1f} s")
    return rows


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("what", choices=["speed", "accuracy"], nargs="?", default="speed")
    ap.add_argument("--preset", default="fast")
    ap.add_argument("--prompts", default="quick")
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--out", type=Path, default=Path("bench_out/stage1"))
    args = ap.parse_args()
    if args.what == "speed":
        print(json.dumps(speed(), indent=2))
        return
    from meshfusion.toyworld.world import plain_prompts

    prompts = [p.caption() for p in plain_prompts()] if args.prompts == "all" else (
        ["a red cube", "a green torus"] if args.prompts == "quick" else [s.strip() for s in args.prompts.split(";")])
    rows = accuracy(args.preset, prompts, list(range(args.seeds)), args.out)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"accuracy_{args.preset}.json").write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
