"""Stages 2 and 3 again on copies of finished stage-1 runs, with overrides, scored as issue 6 asks.

    python bench/bench_stage2_rerun.py [--from bench_out/presets/runs/default] [--out bench_out/stage2_rerun] \\
        [--set stage2.guidance_scale=2 ...] [--seed 1] [--preset default] [--workers 2] [--baseline OTHER_OUT]
    python bench/bench_stage2_rerun.py --out bench_out/stage2_rerun --report-only [--baseline OTHER_OUT]

With no arguments (as `make bench` runs it, after the preset bench) it runs default's stages 2 and 3
with seed 1 on the preset bench's default stage-1 folders: a second draw of stage 2 beside the
bench's seed 0.

Stage 1 is the slow stage and most stage-2 and stage-3 changes leave it alone, so a change to them
is measured on the same stage-1 meshes: every plain toy prompt's run in --from whose stage 1 is done
is copied (stage1/ and run.json) to OUT/<run>/, and `meshfusion run PROMPT --stages 2,3` runs there
with the overrides. --seed sets the run's seed, which stages 2 and 3 draw from (stage 1 stays the
copied one). The runs go --workers at a time with one thread each, so wall times are not the
preset bench's.

Writes OUT/rows.jsonl (one line per run: stage 1's, stage 2's and the final mesh's Chamfer-L1, the
final normal consistency, genus, faces, shape and colour named right) and prints a table by shape:
the final mesh's successes (Chamfer-L1 ≤ 0.03, shape and colour named right, tori genus 1), and
issue 6's stage-2 target (Chamfer-L1 ≥ 30% below stage 1's and ≤ 0.015) on the stage-2 mesh and
after stage 3. With --baseline (another rerun's OUT), the per-prompt paired differences of the
final Chamfer-L1: how many are better and worse by more than 0.0001, and the mean difference with
its standard error (one seed of one prompt moves by a few thousandths: read small means with that).
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from meshfusion.eval.bench import _child_env, copy_stage1_run, last_error_line, plain_prompt_success, score_run

SHAPES = ("cone", "cube", "cylinder", "pyramid", "sphere", "torus")


def stage1_runs(source: Path) -> list[tuple[str, str]]:
    """(folder name, prompt) of every plain-prompt run in ``source`` whose stage 1 is done."""
    from meshfusion.prompt import parse_toy_prompt

    found = []
    for run_json in sorted(source.glob("*/run.json")):
        record = json.loads(run_json.read_text())
        if record.get("stages", {}).get("stage1", {}).get("status") == "done" and not parse_toy_prompt(record["prompt"]).mark:
            found.append((run_json.parent.name, record["prompt"]))
    return found


def rerun(run_dir: Path, prompt: str, preset: str, seed: int, overrides: list[str]) -> dict:
    """Stages 2 and 3 in ``run_dir``; the row of scores (or the error)."""
    cmd = [sys.executable, "-m", "meshfusion", "run", prompt, "--stages", "2,3", "--preset", preset, "--out", str(run_dir),
           "--seed", str(seed), "--set", "report=false"]
    for o in overrides:
        cmd += ["--set", o]
    r = subprocess.run(cmd, capture_output=True, text=True, env=_child_env())
    row = {"run": run_dir.name, "prompt": prompt, "returncode": r.returncode}
    if r.returncode != 0:
        return row | {"error": last_error_line(r)}
    return row | score_run(run_dir)


def stage2_target(row: dict, key: str) -> bool:
    """Issue 6: the mesh at ``key`` is ≥ 30% below stage 1's Chamfer-L1 and at most 0.015."""
    s1, value = row.get("stage1_chamfer_l1"), row.get(key)
    return s1 is not None and value is not None and value <= min(0.015, 0.7 * s1)


def shape_of(row: dict) -> str:
    from meshfusion.prompt import parse_toy_prompt

    return parse_toy_prompt(row["prompt"]).shape


def _mean(values: list[float]) -> str:
    return f"{sum(values) / len(values):.4f}" if values else "n/a"


def table(rows: list[dict]) -> str:
    md = ["| shape | runs | stage 1 | stage 2 | final (successes) | stage-2 target: stage-2 mesh, final | final nc ≥ 0.95 | faces |",
          "|---|---|---|---|---|---|---|---|"]
    for shape in (*SHAPES, "all"):
        rs = [r for r in rows if shape == "all" or shape_of(r) == shape]
        if not rs:
            continue
        col = {k: [r[k] for r in rs if r.get(k) is not None] for k in ("stage1_chamfer_l1", "stage2_chamfer_l1", "chamfer_l1", "faces")}
        nc = sum((r.get("normal_consistency") or 0) >= 0.95 for r in rs)
        faces = f"{sum(col['faces']) / len(col['faces']):.0f}" if col["faces"] else "n/a"
        md.append(f"| {shape} | {len(rs)} | {_mean(col['stage1_chamfer_l1'])} | {_mean(col['stage2_chamfer_l1'])} | "
                  f"{_mean(col['chamfer_l1'])} ({sum(map(plain_prompt_success, rs))}/{len(rs)}) | "
                  f"{sum(stage2_target(r, 'stage2_chamfer_l1') for r in rs)}/{len(rs)}, {sum(stage2_target(r, 'chamfer_l1') for r in rs)}/{len(rs)} | "
                  f"{nc}/{len(rs)} | {faces} |")
    return "\n".join(md) + "\n"


def paired(rows: list[dict], baseline: list[dict]) -> str:
    """The final Chamfer-L1 against the baseline's, prompt by prompt."""
    base = {r["run"]: r for r in baseline if r.get("chamfer_l1") is not None}
    diffs = [r["chamfer_l1"] - base[r["run"]]["chamfer_l1"] for r in rows if r.get("chamfer_l1") is not None and r["run"] in base]
    if len(diffs) < 2:
        return "paired: fewer than two runs in common with the baseline\n"
    mean = sum(diffs) / len(diffs)
    se = math.sqrt(sum((d - mean) ** 2 for d in diffs) / (len(diffs) - 1) / len(diffs))
    better, worse = sum(d < -1e-4 for d in diffs), sum(d > 1e-4 for d in diffs)
    return (f"paired with the baseline over {len(diffs)} runs: final Chamfer-L1 {mean:+.4f} ± {se:.4f} (mean difference ± standard error); "
            f"better on {better}, worse on {worse} (by more than 0.0001)\n")


class BenchInputError(Exception):
    """Bad arguments: one line on stderr, exit 2."""


def read_rows(out: Path) -> list[dict]:
    path = out / "rows.jsonl"
    if not path.is_file():
        raise BenchInputError(f"{path} does not exist (run the bench into {out} first)")
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def check_folders(source: Path, out: Path) -> list[tuple[str, str]]:
    """The runs to copy; refuses a missing source and an OUT that is the source or inside it (its runs would be replaced)."""
    if not source.is_dir():
        raise BenchInputError(f"--from {source} is not a folder of runs (run bench/bench_presets.py first, or name one)")
    if out.resolve() == source.resolve() or source.resolve() in out.resolve().parents:
        raise BenchInputError(f"--out {out} is --from's folder or inside it; name another")
    runs = stage1_runs(source)
    if not runs:
        raise BenchInputError(f"{source} holds no plain-prompt run with a finished stage 1")
    return runs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--from", dest="source", type=Path, default=Path("bench_out/presets/runs/default"),
                    help="a folder of finished runs (default: the preset bench's default runs, bench_out/presets/runs/default)")
    ap.add_argument("--out", type=Path, default=Path("bench_out/stage2_rerun"), help="output folder (default bench_out/stage2_rerun)")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE", help="a config override for stages 2 and 3 (repeatable)")
    ap.add_argument("--preset", default="default")
    ap.add_argument("--seed", type=int, default=1, help="the seed stages 2 and 3 draw from (default 1; the preset bench's runs are seed 0)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--baseline", type=Path, help="another rerun's OUT: compare the final meshes prompt by prompt")
    ap.add_argument("--report-only", action="store_true", help="print the tables from OUT/rows.jsonl without running")
    args = ap.parse_args(argv)
    try:
        return run_and_report(args)
    except BenchInputError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


def run_and_report(args) -> int:
    baseline = read_rows(args.baseline) if args.baseline else None  # a wrong --baseline fails now, not after the runs
    if not args.report_only:
        runs = check_folders(args.source, args.out)
        args.out.mkdir(parents=True, exist_ok=True)
        rows_path = args.out / "rows.jsonl"
        rows_path.write_text("")
        for name, _ in runs:
            copy_stage1_run(args.source / name, args.out / name, args.seed)
        print(f"{len(runs)} runs, stages 2 and 3 with {args.overrides or 'no overrides'}, seed {args.seed}, {args.workers} at a time", flush=True)
        with ThreadPoolExecutor(args.workers) as pool, rows_path.open("a") as f:
            for row in pool.map(lambda run: rerun(args.out / run[0], run[1], args.preset, args.seed, args.overrides), runs):
                f.write(json.dumps(row) + "\n")
                f.flush()
                print(f"{row['prompt']}: " + (f"final Chamfer-L1 {row['chamfer_l1']:.4f}" if row.get("chamfer_l1") is not None
                                              else row.get("error") or row.get("eval_error", "?")), flush=True)
    rows = read_rows(args.out)
    print(table(rows))
    if baseline is not None:
        print(paired(rows, baseline))
    return 0


if __name__ == "__main__":
    sys.exit(main())
