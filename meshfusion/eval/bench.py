"""`meshfusion bench`: accuracy against wall time over presets, stage combinations and knobs.

Every configuration runs the real pipeline (`meshfusion run` in a child process, so each run's time
and memory are its own) and is scored by `meshfusion eval` (also a child process). The stage
combinations of one preset share their stage 1: a *chain* runs `--stages 1` (scored as "1"), then
`--stages 3` in the same folder (stage 3 on stage 1's mesh: "1+3"), then `--stages 2,3` ("1+2+3").
A configuration's time is the sum of its stages' wall times from run.json, so the three rows are
what three separate runs would measure, for the price of one stage 1.

Chains run on `workers` processes at once (default: one per CPU core, each with one torch thread).

The chart compares configurations on the same prompts and seeds (the core set); the full bench also
runs the fast chain over every plain toy prompt and two marked ones, a coverage table by shape.
Each point is one configuration: Chamfer-L1 (lower is better), F-score and R-precision against
mean wall time, with the Pareto front (no other point both faster and more accurate) drawn.
"""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

from meshfusion.eval.run_eval import finite_or_null

CORE_PROMPTS = ["a red cube", "a green torus", "a blue sphere", "a yellow cone", "an orange pyramid", "a white cylinder",
                "a purple torus", "a green pyramid", "a white cube with a red front"]
QUICK_PROMPTS = CORE_PROMPTS[:3]
COVERAGE_MARKED = ["a white cube with a red front", "a blue sphere with a yellow front"]


# the stages a chain's first run lists, and those that turn the previous combination into the next
_ALL_STAGES = {"1": "1", "1+3": "1,3", "1+2+3": "1,2,3"}
_NEXT_STAGES = {"1+3": "3", "1+2+3": "2,3"}


@dataclass(frozen=True)
class Chain:
    """One preset and knob setting; `combos` are the stage combinations scored from it."""

    name: str
    preset: str
    combos: tuple[str, ...] = ("1", "1+3", "1+2+3")
    overrides: tuple[str, ...] = ()

    def __post_init__(self):
        order = list(_ALL_STAGES)
        if not self.combos or any(c not in order for c in self.combos) or [order.index(c) for c in self.combos] != sorted(
                {order.index(c) for c in self.combos}):
            raise ValueError(f"chain {self.name!r}: combos must be a strictly increasing subsequence of {order}, got {self.combos}")


QUICK_CHAINS = [Chain("fast", "fast", ("1+3", "1+2+3"))]
FULL_CHAINS = [
    Chain("fast", "fast"),
    Chain("default", "default"),
    Chain("quality", "quality"),
    Chain("fast, 64px", "fast", ("1+3",), ("stage1.resolution=64",)),
    Chain("fast, adaptive tets", "fast", ("1+2+3",), ("stage2.tet_grid=adaptive",)),
]


@dataclass
class Job:
    chain: Chain
    prompt: str
    seed: int
    out: Path
    tags: tuple[str, ...] = field(default_factory=tuple)  # "core", "coverage"


def _child_env() -> dict:
    env = dict(os.environ)
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


def last_error_line(r: subprocess.CompletedProcess) -> str:
    """The last line a failed child wrote to stderr (its one-line error), "?" when it wrote none."""
    return (r.stderr.strip().splitlines() or ["?"])[-1]


def run_chain(job: Job) -> list[dict]:
    """Run one chain in its folder; one row per stage combination."""
    rows = []
    for i, combo in enumerate(job.chain.combos):
        stages = _NEXT_STAGES[combo] if i else _ALL_STAGES[combo]
        cmd = [sys.executable, "-m", "meshfusion", "run", job.prompt, "--preset", job.chain.preset, "--stages", stages,
               "--out", str(job.out), "--seed", str(job.seed), "--set", "report=false"] + (["--force"] if i == 0 else [])
        for o in job.chain.overrides:
            cmd += ["--set", o]
        t0 = time.time()
        r = subprocess.run(cmd, capture_output=True, text=True, env=_child_env())
        row = {"config": f"{job.chain.name} {combo}", "chain": job.chain.name, "stages": combo, "prompt": job.prompt,
               "seed": job.seed, "tags": list(job.tags), "returncode": r.returncode, "process_wall_s": round(time.time() - t0, 2)}
        if r.returncode != 0:
            row["error"] = last_error_line(r)
            rows.append(row)
            # the later combinations build on this one: each is a failed run too
            rows += [row | {"config": f"{job.chain.name} {c}", "stages": c, "error": f"{combo} failed: {row['error']}"}
                     for c in job.chain.combos[i + 1:]]
            break
        rows.append(row | score_run(job.out))
    return rows


def run_chain_safely(job: Job) -> list[dict]:
    """run_chain, with an unexpected error (say, unreadable eval output) as failed rows, not a lost bench."""
    try:
        return run_chain(job)
    except Exception as e:  # noqa: BLE001
        return [{"config": f"{job.chain.name} {c}", "chain": job.chain.name, "stages": c, "prompt": job.prompt, "seed": job.seed,
                 "tags": list(job.tags), "returncode": -1, "error": f"{type(e).__name__}: {e}".splitlines()[0]} for c in job.chain.combos]


def plain_prompt_success(row: dict) -> bool:
    """Issue 5's success for a scored run of a plain toy prompt: it ran, Chamfer-L1 ≤ 0.03, the evaluator
    names the shape and the colour, and a torus has genus 1."""
    from meshfusion.prompt import parse_toy_prompt

    return (row.get("returncode") == 0 and (row.get("chamfer_l1") or 1) <= 0.03 and bool(row.get("shape_right"))
            and bool(row.get("colour_right")) and (parse_toy_prompt(row["prompt"]).shape != "torus" or row.get("genus") == 1))


def copy_stage1_run(source: Path, dest: Path, seed: int) -> str:
    """A fresh ``dest`` with a run folder's run.json and stage1/, the run's seed set to ``seed`` and its
    threads to 1 (so that stages 2 and 3 can run there again); returns the prompt."""
    import shutil

    shutil.rmtree(dest, ignore_errors=True)
    dest.mkdir(parents=True)
    shutil.copytree(source / "stage1", dest / "stage1")
    run = json.loads((source / "run.json").read_text())
    run["seed"] = run["config"]["seed"] = seed
    run["config"]["threads"] = 1
    (dest / "run.json").write_text(json.dumps(run, indent=2))
    return run["prompt"]


def score_run(run_dir: Path) -> dict:
    """The bench's columns from `meshfusion eval DIR --json` (run in a child process)."""
    r = subprocess.run([sys.executable, "-m", "meshfusion", "eval", str(run_dir), "--json"], capture_output=True, text=True, env=_child_env())
    if r.returncode != 0:
        return {"eval_error": last_error_line(r)}
    ev = json.loads(r.stdout)
    acc = ev.get("accuracy", {})
    keys = ("chamfer_l1", "fscore_1pct", "fscore_2pct", "normal_consistency", "volumetric_iou", "shape_right", "colour_right",
            "r_at_1_colour", "r_at_1_textureless", "genus", "mark_front_only", "janus", "albedo_error")
    per_stage = {f"{name}_{k}": st["accuracy"].get(k) for name, st in ev["stages"].items() if "accuracy" in st for k in ("chamfer_l1", "genus")}
    return {"pipeline_wall_s": ev["total_wall_time_s"], **{k: acc.get(k) for k in keys}, **per_stage, "faces": ev["quality"]["faces"],
            "faces_needed": ev["capacity"].get("faces_needed"), "watertight": ev["quality"]["watertight"],
            "peak_rss_mb": max((s["peak_rss_mb"] or 0) for s in ev["stages"].values())}


def plan_jobs(out_root: Path, quick: bool) -> list[Job]:
    from meshfusion.run_folder import slugify

    def job(chain, prompt, seed, *tags):
        return Job(chain, prompt, seed, out_root / slugify(chain.name) / f"{slugify(prompt)}-s{seed}", tags)

    if quick:
        return [job(c, p, 0, "core") for c in QUICK_CHAINS for p in QUICK_PROMPTS]
    from meshfusion.toyworld.world import plain_prompts

    fast, others = FULL_CHAINS[0], FULL_CHAINS[1:]
    jobs = [job(c, p, 0, "core") for c in FULL_CHAINS for p in CORE_PROMPTS]
    jobs += [job(fast, p, 1, "seeds") for p in CORE_PROMPTS]
    # coverage: every plain prompt (and two marked ones) through the fast preset's stages 1+3
    coverage_chain = Chain("fast", "fast", ("1+3",))
    for p in [p.caption() for p in plain_prompts()] + COVERAGE_MARKED:
        if p in CORE_PROMPTS:
            next(j for j in jobs if j.chain == fast and j.prompt == p and j.seed == 0).tags += ("coverage",)
        else:
            jobs.append(job(coverage_chain, p, 0, "coverage"))
    # the long chains first, so that the workers finish together
    order = {c.name: i for i, c in enumerate([others[0], fast] + others[1:])}
    return sorted(jobs, key=lambda j: (order[j.chain.name], len(j.chain.combos) == 1))


def mean_of(values) -> float:
    """Mean of the values that are not None (NaN when there are none)."""
    vals = [float(v) for v in values if v is not None]
    return sum(vals) / len(vals) if vals else float("nan")


def _mean(rows: list[dict], key: str) -> float:
    return mean_of(r.get(key) for r in rows)


def summarise(rows: list[dict], tag: str | None = "core") -> list[dict]:
    """One line per configuration over the rows carrying `tag` (None: all rows), with the Pareto flag."""
    out = []
    rows = [r for r in rows if tag is None or tag in r["tags"]]
    for name in dict.fromkeys(r["config"] for r in rows):
        rs = [r for r in rows if r["config"] == name]
        ok = [r for r in rs if r["returncode"] == 0 and "eval_error" not in r]
        out.append({"config": name, "runs": len(rs), "failed": len(rs) - len(ok), "wall_s": _mean(ok, "pipeline_wall_s"),
                    **{k: _mean(ok, k) for k in ("chamfer_l1", "fscore_1pct", "fscore_2pct", "normal_consistency", "volumetric_iou",
                                                 "r_at_1_colour", "r_at_1_textureless", "faces", "faces_needed", "peak_rss_mb")}})
    for s in out:
        s["pareto"] = _finite(s) and not any(dominates(o, s) for o in out if o is not s and _finite(o))
    return out


def _finite(s: dict) -> bool:
    return math.isfinite(s["wall_s"]) and math.isfinite(s["chamfer_l1"])


def dominates(a: dict, b: dict) -> bool:
    """a is at least as fast and as accurate (Chamfer) as b, and strictly better in one."""
    return a["wall_s"] <= b["wall_s"] and a["chamfer_l1"] <= b["chamfer_l1"] and (a["wall_s"] < b["wall_s"] or a["chamfer_l1"] < b["chamfer_l1"])


def coverage_by_shape(rows: list[dict]) -> list[dict]:
    """The fast chain over every plain toy prompt: per shape and stage combination."""
    from meshfusion.prompt import parse_toy_prompt

    out = []
    cov = [r for r in rows if "coverage" in r["tags"] and r["stages"] == "1+3"]
    groups: dict[str, list[dict]] = {}
    for r in cov:
        p = parse_toy_prompt(r["prompt"])
        groups.setdefault("marked" if p.mark else p.shape, []).append(r)
    for shape, rs in groups.items():
        ok = [r for r in rs if r["returncode"] == 0 and "eval_error" not in r]
        good = [r for r in ok if (r.get("chamfer_l1") or 1) <= 0.03 and r.get("shape_right") and r.get("colour_right")
                and (r.get("mark_front_only") is not False)]
        out.append({"stages": "1+3", "shape": shape, "prompts": len(rs), "failed": len(rs) - len(ok), "chamfer_l1": _mean(ok, "chamfer_l1"),
                    "fscore_1pct": _mean(ok, "fscore_1pct"), "colour_right": _mean(ok, "colour_right"),
                    "shape_right": _mean(ok, "shape_right"), "mark_front_only": _mean(ok, "mark_front_only"), "success": len(good) / len(rs)})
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
        ax.set_xlabel("mean pipeline wall time per prompt, s")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def _fmt(x, spec: str) -> str:
    return "n/a" if x is None or x != x else format(x, spec)


def markdown(summary: list[dict], coverage: list[dict], machine: str, seeds: list[dict] | None = None) -> str:
    md = [machine, "", "Every configuration over the same prompts, seed 0:", "", "| config | runs | failed | wall s | Chamfer-L1 | F@1% | F@2% | normal cons. | IoU | R@1 colour | R@1 textureless | faces | faces needed | peak MB | Pareto |",
          "|" + "---|" * 15]
    for s in summary:
        md.append(f"| {s['config']} | {s['runs']} | {s['failed']} | {_fmt(s['wall_s'], '.1f')} | {_fmt(s['chamfer_l1'], '.4f')} | {_fmt(s['fscore_1pct'], '.3f')} | "
                  f"{_fmt(s['fscore_2pct'], '.3f')} | {_fmt(s['normal_consistency'], '.3f')} | {_fmt(s['volumetric_iou'], '.3f')} | {_fmt(s['r_at_1_colour'], '.2f')} | "
                  f"{_fmt(s['r_at_1_textureless'], '.2f')} | {_fmt(s['faces'], '.0f')} | {_fmt(s['faces_needed'], '.0f')} | {_fmt(s['peak_rss_mb'], '.0f')} | {'yes' if s['pareto'] else ''} |")
    if seeds:
        md += ["", "The fast preset over the same prompts with seeds 0 and 1 (the seed's effect):", "",
               "| config | runs | Chamfer-L1 | F@1% | R@1 colour |", "|---|---|---|---|---|"]
        md += [f"| {s['config']} | {s['runs']} | {_fmt(s['chamfer_l1'], '.4f')} | {_fmt(s['fscore_1pct'], '.3f')} | {_fmt(s['r_at_1_colour'], '.2f')} |" for s in seeds]
    if coverage:
        md += ["", "The fast preset, stages 1+3, over every plain toy prompt (7 colours per shape), seed 0; success: Chamfer ≤ 0.03 with the right shape and colour:", "",
               "| stages | shape | prompts | failed | Chamfer-L1 | F@1% | shape right | colour right | mark on the front only | success |",
               "|" + "---|" * 10]
        for c in coverage:
            md.append(f"| {c['stages']} | {c['shape']} | {c['prompts']} | {c['failed']} | {_fmt(c['chamfer_l1'], '.4f')} | {_fmt(c['fscore_1pct'], '.3f')} | "
                      f"{_fmt(c['shape_right'], '.2f')} | {_fmt(c['colour_right'], '.2f')} | {_fmt(c['mark_front_only'], '.2f')} | {c['success']:.2f} |")
    return "\n".join(md) + "\n"


def run_bench(out_dir: Path, quick: bool = False, workers: int | None = None) -> list[dict]:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    jobs = plan_jobs(out_dir / "runs", quick)
    workers = workers or os.cpu_count() or 1
    t0 = time.time()
    rows: list[dict] = []
    with ThreadPoolExecutor(max_workers=workers) as pool, open(out_dir / "rows.jsonl", "w") as log:
        for chain_rows in pool.map(run_chain_safely, jobs):
            for row in chain_rows:
                rows.append(row)
                line = json.dumps(finite_or_null(row), allow_nan=False)
                print(line, flush=True)
                log.write(line + "\n")
                log.flush()
    elapsed = time.time() - t0
    summary = summarise(rows)
    coverage = coverage_by_shape(rows)
    seed_rows = [r for r in rows if r["chain"] == "fast" and {"core", "seeds"} & set(r["tags"])]
    seeds = summarise(seed_rows, tag=None) if any("seeds" in r["tags"] for r in rows) else None
    machine = (f"{len(jobs)} chains, {len(rows)} scored runs in {elapsed / 60:.1f} min on {os.cpu_count()} CPU cores, "
               f"{workers} workers with 1 torch thread each")
    everything = {"machine": machine, "elapsed_s": elapsed, "rows": rows, "summary": summary, "seeds": seeds, "coverage": coverage}
    (out_dir / "bench.json").write_text(json.dumps(finite_or_null(everything), indent=2, allow_nan=False) + "\n")
    with open(out_dir / "bench.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=sorted({k for r in rows for k in r}))
        w.writeheader()
        w.writerows(rows)
    md = markdown(summary, coverage, machine, seeds)
    (out_dir / "bench.md").write_text(md)
    chart(summary, out_dir / "bench.png")
    print(md)
    return summary
