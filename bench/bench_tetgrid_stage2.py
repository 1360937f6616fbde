"""Regular against adaptive tet grids through stage 2: final accuracy against tet count and stage-2 time.

    python bench/bench_tetgrid_stage2.py [--full] [--fixtures DIR] [--seeds S ...] [--grids G ...]
                                         [--workers N] [--out bench_out/tetgrid_stage2] [--report-only]

`bench/bench_tetgrid.py` measures what a grid can represent (the exact SDF on its vertices). This
bench measures what stage 2 makes with it under SDS. Each stage-1 fixture (a default-preset stage-1
run folder) is copied once per grid and seed, and stages 2 and 3 of the default preset run on the
copy with only the grid changed. `--seeds` sets the seed of stages 2 and 3; stage 1 keeps its own.
Without `--fixtures` the fixtures are made first, with `meshfusion run PROMPT --stages 1` (default
preset, seed 0) into OUT/stage1: for 3 plain core prompts by default (what `make bench` runs, about
10 minutes on 2 cores), for all 8 with `--full`. The twenty-first session's measurement was
`--fixtures DIR --grids regular:16 regular:20 regular:24 adaptive:0.08 --seeds 0 1 2 --workers 2`.

Scored with `meshfusion.eval.metrics.evaluate_toy_mesh`: the Chamfer-L1, normal consistency, genus
and faces of each run's stage-2 and final meshes, and of each fixture's stage-1 mesh once. The tet count comes from `stage2/stats.json`
and the stage-2 wall time from `run.json`. A run that fails is a row with its error, not a lost
bench. Writes OUT/rows.jsonl, OUT/bench.md (the means per grid with the spread of the per-seed
means, and a table per prompt) and OUT/bench.png. Wall times compare only within one bench, since
the workers share the machine's cores.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from meshfusion.eval.bench import CORE_PROMPTS, _child_env, copy_stage1_run, last_error_line, mean_of
from meshfusion.run_folder import slugify

PLAIN_CORE = [p for p in CORE_PROMPTS if " with " not in p]
QUICK = ["a red cube", "a green torus", "a blue sphere"]
DEFAULT_GRIDS = ["regular:16", "regular:24", "adaptive:0.08"]


def grid_settings(grid: str) -> list[str]:
    """'regular:RES' or 'adaptive:FINE_EDGE' -> the --set arguments of that grid."""
    kind, _, value = grid.partition(":")
    if kind == "regular" and value.isdigit():
        return ["--set", "stage2.tet_grid=regular", "--set", f"stage2.tet_res={int(value)}"]
    if kind == "adaptive":
        try:
            return ["--set", "stage2.tet_grid=adaptive", "--set", f"stage2.fine_edge={float(value)}"]
        except ValueError:
            pass
    raise SystemExit(f"error: grid {grid!r} is not 'regular:RES' or 'adaptive:FINE_EDGE'")


def make_fixture(prompt: str, folder: Path) -> Path | str:
    """A default stage-1 run of `prompt` (seed 0) in `folder`, unless one is there already; the error as a string when it fails."""
    if (folder / "stage1" / "mesh.ply").exists():
        return folder
    cmd = [sys.executable, "-m", "meshfusion", "run", prompt, "--stages", "1", "--preset", "default", "--out", str(folder),
           "--seed", "0", "--set", "report=false", "--force"]
    r = subprocess.run(cmd, capture_output=True, text=True, env=_child_env())
    if r.returncode != 0:
        return f"stage 1 of {prompt!r} failed: {last_error_line(r)}"
    return folder


def mesh_score(mesh_path: Path, prompt: str) -> dict:
    """Chamfer-L1, normal consistency, genus and faces of one mesh against the prompt's true shape."""
    import trimesh

    from meshfusion.eval.metrics import evaluate_toy_mesh
    from meshfusion.prompt import parse_toy_prompt

    r = evaluate_toy_mesh(trimesh.load(mesh_path, process=False), parse_toy_prompt(prompt), n=60_000)
    return {k: r[k] for k in ("chamfer_l1", "normal_consistency", "genus", "faces")}


def fixture_score(fixture: Path) -> dict:
    """The fixture's stage-1 mesh scored once (every grid and seed shares it), or its error."""
    try:
        return mesh_score(fixture / "stage1" / "mesh.ply", json.loads((fixture / "run.json").read_text())["prompt"])
    except Exception as e:  # an incomplete fixture folder: its rows fail
        return {"error": f"bad fixture: {e}"}


def score(run_dir: Path, prompt: str) -> dict:
    out = {stage: mesh_score(run_dir / stage / "mesh.ply", prompt) for stage in ("stage2", "stage3")}
    out["tets"] = json.loads((run_dir / "stage2" / "stats.json").read_text())["tets"]
    out["stage2_wall_s"] = json.loads((run_dir / "run.json").read_text())["stages"]["stage2"]["wall_time_s"]
    return out


def run_one(fixture: Path, stage1: dict, grid: str, seed: int, out: Path) -> dict:
    run_dir = out / "runs" / f"{grid.replace(':', '-')}-s{seed}" / fixture.name
    if "error" in stage1:
        return {"grid": grid, "seed": seed, "prompt": fixture.name, "error": stage1["error"]}
    try:
        prompt = copy_stage1_run(fixture, run_dir, seed)
    except (OSError, KeyError, ValueError) as e:  # an incomplete fixture folder: a failed row
        return {"grid": grid, "seed": seed, "prompt": fixture.name, "error": f"bad fixture: {e}"}
    cmd = [sys.executable, "-m", "meshfusion", "run", prompt, "--stages", "2,3", "--preset", "default", "--out", str(run_dir),
           "--seed", str(seed), "--set", "threads=1", "--set", "report=false", *grid_settings(grid)]
    row = {"grid": grid, "seed": seed, "prompt": prompt, "stage1": stage1}
    r = subprocess.run(cmd, capture_output=True, text=True, env=_child_env())
    if r.returncode != 0:
        return row | {"error": last_error_line(r)}
    try:
        return row | score(run_dir, prompt)
    except Exception as e:  # an unreadable mesh or stats file: a failed row
        return row | {"error": f"scoring failed: {e}"}


def summary(rows: list[dict]) -> list[dict]:
    """One line per grid: means over its runs, and the lowest and highest of its per-seed means."""
    out = []
    for grid in dict.fromkeys(r["grid"] for r in rows):
        ok = [r for r in rows if r["grid"] == grid and "error" not in r]
        per_seed = [mean_of(r["stage3"]["chamfer_l1"] for r in ok if r["seed"] == s) for s in sorted({r["seed"] for r in ok})]
        out.append({
            "grid": grid, "runs": len(ok), "failed": sum(1 for r in rows if r["grid"] == grid) - len(ok),
            "tets": mean_of(r["tets"] for r in ok), "stage2_wall_s": mean_of(r["stage2_wall_s"] for r in ok),
            "stage2_chamfer": mean_of(r["stage2"]["chamfer_l1"] for r in ok),
            "final_chamfer": mean_of(r["stage3"]["chamfer_l1"] for r in ok),
            "seed_min": min(per_seed, default=float("nan")), "seed_max": max(per_seed, default=float("nan")),
            "normal_consistency": mean_of(r["stage3"]["normal_consistency"] for r in ok),
            "faces": mean_of(r["stage3"]["faces"] for r in ok),
            "torus_genus_kept": sum(1 for r in ok if "torus" in r["prompt"] and r["stage3"]["genus"] == 1),
            "tori": sum(1 for r in ok if "torus" in r["prompt"]),
        })
    return out


def markdown(rows: list[dict], machine: str) -> str:
    md = [machine, "", "| grid | runs | failed | tets | stage-2 s | stage-2 Chamfer-L1 | final Chamfer-L1 | per-seed means | normal consistency | final faces | torus genus 1 |",
          "|" + "---|" * 11]
    for s in summary(rows):
        md.append(f"| {s['grid']} | {s['runs']} | {s['failed']} | {s['tets']:,.0f} | {s['stage2_wall_s']:.1f} | {s['stage2_chamfer']:.4f} | "
                  f"{s['final_chamfer']:.4f} | {s['seed_min']:.4f}–{s['seed_max']:.4f} | {s['normal_consistency']:.3f} | {s['faces']:.0f} | "
                  f"{s['torus_genus_kept']}/{s['tori']} |")
    grids = list(dict.fromkeys(r["grid"] for r in rows))
    md += ["", "Final Chamfer-L1 per prompt, mean over the seeds:", "", "| prompt | stage 1 | " + " | ".join(grids) + " |", "|" + "---|" * (len(grids) + 2)]
    for prompt in dict.fromkeys(r["prompt"] for r in rows):
        ok = [r for r in rows if r["prompt"] == prompt and "error" not in r]
        cells = [f"{mean_of(r['stage3']['chamfer_l1'] for r in ok if r['grid'] == g):.4f}" for g in grids]
        md.append(f"| {prompt} | {mean_of(r['stage1']['chamfer_l1'] for r in ok):.4f} | " + " | ".join(cells) + " |")
    return "\n".join(md) + "\n"


def chart(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for s in summary(rows):
        colour = "tab:blue" if s["grid"].startswith("regular") else "tab:orange"
        err = [[s["final_chamfer"] - s["seed_min"]], [s["seed_max"] - s["final_chamfer"]]]
        for ax, x in zip(axes, (s["tets"], s["stage2_wall_s"])):
            ax.errorbar([x], [s["final_chamfer"]], yerr=err, fmt="o", color=colour, capsize=3)
            ax.annotate(s["grid"], (x, s["final_chamfer"]), textcoords="offset points", xytext=(5, 5), fontsize=8)
    axes[0].set_xscale("log")
    axes[0].set_xlabel("tets")
    axes[1].set_xlabel("stage-2 wall time, s")
    for ax in axes:
        ax.set_ylabel("final Chamfer-L1 (mean; bars: per-seed means)")
        ax.grid(alpha=0.3)
    fig.suptitle("Stage 2 on regular (blue) and adaptive (orange) tet grids, default preset")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("bench_out/tetgrid_stage2"))
    ap.add_argument("--fixtures", type=Path, help="a folder of default stage-1 run folders (default: make them in OUT/stage1)")
    ap.add_argument("--full", action="store_true", help="make fixtures for all 8 plain core prompts (default: 3)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--grids", nargs="+", default=DEFAULT_GRIDS, help="regular:RES or adaptive:FINE_EDGE (default: %(default)s)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--report-only", action="store_true", help="write bench.md and bench.png from OUT/rows.jsonl without running")
    args = ap.parse_args(argv)
    for g in args.grids:
        grid_settings(g)  # a bad grid is refused before anything runs
    args.out.mkdir(parents=True, exist_ok=True)
    if args.report_only:
        if not (args.out / "rows.jsonl").exists():
            raise SystemExit(f"error: --report-only needs {args.out / 'rows.jsonl'} from an earlier run")
        rows = [json.loads(line) for line in (args.out / "rows.jsonl").read_text().splitlines() if line.strip()]
        machine = "(from rows.jsonl)"
    else:
        t0 = time.time()
        with ThreadPoolExecutor(args.workers) as pool:
            if args.fixtures:
                fixtures = sorted(p for p in args.fixtures.iterdir() if (p / "stage1" / "mesh.ply").exists())
                if not fixtures:
                    raise SystemExit(f"error: no stage-1 run folders (with stage1/mesh.ply) in {args.fixtures}")
            else:
                made = list(pool.map(lambda p: make_fixture(p, args.out / "stage1" / slugify(p)), PLAIN_CORE if args.full else QUICK))
                for m in made:
                    if isinstance(m, str):
                        print(f"skipped: {m}", flush=True)
                fixtures = [m for m in made if isinstance(m, Path)]
                if not fixtures:
                    raise SystemExit("error: no stage-1 fixture could be made (see the lines above)")
            seeds, grids = list(dict.fromkeys(args.seeds)), list(dict.fromkeys(args.grids))
            stage1 = dict(zip(fixtures, pool.map(fixture_score, fixtures)))
            jobs = [(f, stage1[f], g, s) for s in seeds for g in grids for f in fixtures]
            rows = []
            with open(args.out / "rows.jsonl", "w") as log:
                for row in pool.map(lambda j: run_one(*j, args.out), jobs):
                    rows.append(row)
                    log.write(json.dumps(row) + "\n")
                    log.flush()
                    print(row["grid"], row["seed"], row["prompt"], row.get("stage3", {}).get("chamfer_l1"), row.get("error", ""), flush=True)
        machine = (f"{len(rows)} runs in {(time.time() - t0) / 60:.1f} min, {args.workers} workers with one torch thread each, "
                   f"on {os.cpu_count()} CPU cores")
    (args.out / "bench.md").write_text(markdown(rows, machine))
    chart(rows, args.out / "bench.png")
    print(f"wrote {args.out / 'bench.md'} and {args.out / 'bench.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
