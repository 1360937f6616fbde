"""The preset bench: fast, default and quality over the 9 core prompts, and default's coverage.

    python bench/bench_presets.py [--out bench_out/presets] [--coverage] [--workers 2] [--report-only]

fast and default run as `meshfusion bench` chains (stages 1, then 3, then 2 and 3 in the same
folder: rows "1", "1+3" and "1+2+3"). quality's stage 1 is default's (the same settings), so its
"1+2+3" row is quality's later stages on a copy of each default folder once default's chain is done:
stages 2,3, or only 3 where quality's stage 2 is default's too (since the fortieth session).
--coverage adds default's stages 1 and 1+2+3 over every other plain toy prompt (all 42 with the
core ones), scored the same way, and a table by shape.

Writes OUT/rows.jsonl (one line per scored run, as it goes), OUT/bench.md (the summary over the
core prompts with the Pareto flag, per-prompt Chamfer, coverage) and OUT/bench.png (the chart).
Wall times are comparable only within one bench: the workers share the machine's cores.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from pathlib import Path

from meshfusion.eval.bench import (CORE_PROMPTS, Chain, Job, _child_env, chart, last_error_line, markdown, plain_prompt_success,
                                   run_chain_safely, score_run, summarise)
from meshfusion.eval.run_eval import finite_or_null
from meshfusion.run_folder import slugify

FAST = Chain("fast", "fast")
DEFAULT = Chain("default", "default")
COVERAGE = Chain("default", "default", ("1", "1+2+3"))


def quality_stages() -> str:
    """The stages quality runs on a copy of default's folder: from the first whose settings differ from
    default's ("3" since the fortieth session, when default took quality's stage 2)."""
    from meshfusion.config import load_config

    default, quality = load_config("default", None, []), load_config("quality", None, [])
    if quality.stage1 != default.stage1:
        raise ValueError("quality's stage 1 differs from default's: the bench copies default's stage 1")
    return "3" if quality.stage2 == default.stage2 else "2,3"


def quality_on_copy(default_job: Job) -> list[dict]:
    """quality's remaining stages on a copy of a finished default folder: the "quality 1+2+3" row. Its
    wall time is the copied stages' (from run.json) plus the ones run here."""
    default_dir, prompt = default_job.out, default_job.prompt
    quality_dir = default_dir.parent.parent / "quality" / default_dir.name
    shutil.rmtree(quality_dir, ignore_errors=True)
    shutil.copytree(default_dir, quality_dir)
    cmd = [sys.executable, "-m", "meshfusion", "run", prompt, "--preset", "quality", "--stages", quality_stages(), "--out",
           str(quality_dir), "--seed", "0", "--set", "report=false"]
    t0 = time.time()
    r = subprocess.run(cmd, capture_output=True, text=True, env=_child_env())
    row = {"config": "quality 1+2+3", "chain": "quality", "stages": "1+2+3", "prompt": prompt, "seed": 0, "tags": ["core"],
           "returncode": r.returncode, "process_wall_s": round(time.time() - t0, 2)}
    if r.returncode != 0:
        return [row | {"error": last_error_line(r)}]
    return [row | score_run(quality_dir)]


def coverage_table(rows: list[dict]) -> str:
    """Default's stages 1 and 1+2+3 over the plain prompts, by shape: mean Chamfer-L1 and successes."""
    from meshfusion.prompt import parse_toy_prompt

    plain = [r for r in rows if r["chain"] == "default" and r["stages"] in ("1", "1+2+3") and not parse_toy_prompt(r["prompt"]).mark]

    md = ["| shape | prompts | stage 1: Chamfer-L1, successes | 1+2+3: Chamfer-L1, successes | 1+2+3 faces |", "|---|---|---|---|---|"]
    shapes = sorted({parse_toy_prompt(r["prompt"]).shape for r in plain})
    for shape in shapes + ["all"]:
        cells = []
        for stages in ("1", "1+2+3"):
            rs = [r for r in plain if r["stages"] == stages and (shape == "all" or parse_toy_prompt(r["prompt"]).shape == shape)]
            ch = [r["chamfer_l1"] for r in rs if r.get("chamfer_l1") is not None]
            cells.append(f"{sum(ch) / max(len(ch), 1):.4f}, {sum(map(plain_prompt_success, rs))}/{len(rs)}")
        fs = [r["faces"] for r in plain if r["stages"] == "1+2+3" and r.get("faces") and (shape == "all" or parse_toy_prompt(r["prompt"]).shape == shape)]
        n = len({r["prompt"] for r in plain if shape == "all" or parse_toy_prompt(r["prompt"]).shape == shape})
        md.append(f"| {shape} | {n} | {cells[0]} | {cells[1]} | {sum(fs) / max(len(fs), 1):.0f} |")
    return "\n".join(md) + "\n"


def per_prompt_table(rows: list[dict]) -> str:
    md = ["| prompt | fast 1 → 1+2+3 | default 1 → 1+2+3 | quality 1+2+3 |", "|---|---|---|---|"]

    def ch(config, prompt):
        r = next((r for r in rows if r["config"] == config and r["prompt"] == prompt and "core" in r["tags"]), None)
        return "n/a" if r is None or r.get("chamfer_l1") is None else f"{r['chamfer_l1']:.4f}"

    for p in CORE_PROMPTS:
        md.append(f"| {p} | {ch('fast 1', p)} → {ch('fast 1+2+3', p)} | {ch('default 1', p)} → {ch('default 1+2+3', p)} | {ch('quality 1+2+3', p)} |")
    return "\n".join(md) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("bench_out/presets"), help="output folder (default bench_out/presets)")
    ap.add_argument("--coverage", action="store_true", help="also default's stages 1 and 1+2+3 over every other plain prompt")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--report-only", action="store_true", help="write bench.md and bench.png from OUT/rows.jsonl without running")
    args = ap.parse_args(argv)
    if args.report_only:
        rows = [json.loads(line) for line in (args.out / "rows.jsonl").read_text().splitlines() if line.strip()]
        write_report(args.out, rows, "(from rows.jsonl)", args.coverage)
        return 0
    from meshfusion.toyworld.world import plain_prompts

    runs = args.out / "runs"
    args.out.mkdir(parents=True, exist_ok=True)

    def job(chain, prompt, *tags):
        return Job(chain, prompt, 0, runs / slugify(chain.name) / f"{slugify(prompt)}-s0", tags)

    jobs = [job(DEFAULT, p, "core") for p in CORE_PROMPTS] + [job(FAST, p, "core") for p in CORE_PROMPTS]
    if args.coverage:
        jobs += [job(COVERAGE, p.caption(), "coverage") for p in plain_prompts() if p.caption() not in CORE_PROMPTS]
    t0 = time.time()
    rows: list[dict] = []
    # tasks run in this order, `workers` at a time; a finished default chain puts its quality run first
    queue: list[tuple[Job, object]] = [(j, run_chain_safely) for j in jobs]
    with ThreadPoolExecutor(args.workers) as pool, open(args.out / "rows.jsonl", "w") as log:
        pending: dict = {}
        while queue or pending:
            while queue and len(pending) < args.workers:
                j, task = queue.pop(0)
                pending[pool.submit(task, j)] = (j, task)
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                j, task = pending.pop(fut)
                for r in fut.result():
                    rows.append(r)
                    log.write(json.dumps(finite_or_null(r), allow_nan=False) + "\n")
                    log.flush()
                    print(r["config"], r["prompt"], r.get("chamfer_l1"), r.get("pipeline_wall_s"), r.get("error", ""), flush=True)
                if task is run_chain_safely and j.chain is DEFAULT:
                    queue.insert(0, (j, quality_on_copy))
    elapsed = time.time() - t0
    machine = (f"{len(rows)} scored runs in {elapsed / 60:.1f} min, {args.workers} workers with one torch thread each, "
               f"on {os.cpu_count()} CPU cores")
    write_report(args.out, rows, machine, args.coverage)
    return 0


def write_report(out: Path, rows: list[dict], machine: str, coverage: bool) -> None:
    core = [r for r in rows if "core" in r["tags"]]
    summary = summarise(core)
    order = ["fast 1", "fast 1+3", "fast 1+2+3", "default 1", "default 1+3", "default 1+2+3", "quality 1+2+3"]
    summary.sort(key=lambda s: order.index(s["config"]) if s["config"] in order else len(order))
    md = markdown(summary, [], machine) + "\nChamfer-L1 per prompt, seed 0:\n\n" + per_prompt_table(rows)
    if coverage:
        md += "\nDefault over all 42 plain prompts (the core ones included), seed 0; success: Chamfer-L1 ≤ 0.03, the evaluator names the shape and colour, a torus has genus 1:\n\n" + coverage_table(rows)
    (out / "bench.md").write_text(md)
    chart(summary, out / "bench.png")
    print(md)


if __name__ == "__main__":
    raise SystemExit(main())
