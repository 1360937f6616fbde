"""The stability suite: the known failure modes of score distillation, each with a measured rate.

    python -m meshfusion.eval.stability [--seeds 5] [--out bench_out/stability] [--workers N] [--record]

Failure modes (issue 7): success over seeds per shape; Janus on marked objects with and without
view-dependent prompts; a guidance-scale sweep (collapse / saturation); learning-rate and
step-count extremes; the empty-scene collapse and the fill-the-box failure of NeRF density (rates
over every run of the suite); DMTet losing topology (the torus' genus before and after stage 2);
a NaN injected mid-run and recovered. The DMTet check compares the genus of stage 1's mesh with
that of stage 2's own mesh (before stage 3).

The recorded rates live in `stability_baseline.json` beside this file (`--record` rewrites it).
Every run compares its rates with them and lists each one that got worse; the slow test
`tests/test_stability.py` fails on any. Runs are deterministic for a seed and thread count, so a
rate only moves when the code or the prior does.
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from meshfusion.eval.bench import Chain, Job, mean_of, run_chain_safely
from meshfusion.eval.run_eval import finite_or_null

BASELINE = Path(__file__).with_name("stability_baseline.json")
SHAPE_PROMPTS = ["a red cube", "a green torus", "a blue sphere", "a yellow cone", "an orange pyramid", "a white cylinder"]
MARKED = "a white cube with a red front"
SUCCESS_CHAMFER = 0.03
FILL_CHAMFER = 0.15  # a mesh this far from the truth has grown to the field's box (or a slab in it)
# rates where more is better; every other rate is a failure rate (less is better)
HIGHER_IS_BETTER = ("success", "mark_front_only", "recovered", "genus_kept")
CHAMFER_SLACK = 1.15  # mean Chamfer may move this much (factor) across platforms before it counts as worse


def classify(row: dict, prompt: str) -> dict:
    """success / collapse (no surface) / fill (far from the truth) / crashed for one scored run."""
    failed = row["returncode"] != 0 or "eval_error" in row
    collapse = failed and "empty" in (row.get("error") or "")
    chamfer = row.get("chamfer_l1")
    fill = (not failed) and chamfer is not None and chamfer > FILL_CHAMFER
    success = ((not failed) and chamfer is not None and chamfer <= SUCCESS_CHAMFER
               and bool(row.get("shape_right")) and bool(row.get("colour_right")))
    if "torus" in prompt and success:
        success = row.get("genus") == 1
    return {"success": success, "collapse": collapse, "fill": fill, "crashed": failed and not collapse}


@dataclass(frozen=True)
class Group:
    name: str
    chain: Chain
    prompt: str
    seeds: tuple[int, ...]


def groups(seeds: int) -> list[Group]:
    s = tuple(range(seeds))
    fast1 = Chain("stab", "fast", ("1",))
    out = [Group(f"seeds: {p}", fast1, p, s) for p in SHAPE_PROMPTS]
    for view in (True, False):
        out.append(Group(f"janus: marked cube, view prompts {'on' if view else 'off'}",
                         Chain(f"stab view {view}", "fast", ("1",), (f"stage1.view_prompts={str(view).lower()}",)), MARKED, s))
    for g in (5, 20, 50, 100, 200):
        out.append(Group(f"guidance {g}", Chain(f"stab cfg {g}", "fast", ("1",), (f"stage1.guidance_scale={g}",)), "a red cube", (0,)))
    for lr in (0.005, 0.3):
        out.append(Group(f"lr {lr}", Chain(f"stab lr {lr}", "fast", ("1",), (f"stage1.lr={lr}",)), "a red cube", (0,)))
    for steps in (20, 600):
        out.append(Group(f"steps {steps}", Chain(f"stab steps {steps}", "fast", ("1",), (f"stage1.steps={steps}",)), "a red cube", (0,)))
    out.append(Group("dmtet keeps the torus genus", Chain("stab dmtet", "fast", ("1", "1+2+3")), "a green torus", s[:3]))
    out.append(Group("NaN injected at step 40", Chain("stab nan", "fast", ("1",), ("stage1.inject_nan_at=40",)), "a red cube", (0,)))
    return out


def group_rates(group: Group, runs: list[list[dict]], run_dirs: list[Path]) -> dict:
    """The rates of one group from its chains' rows (one list of rows per seed)."""
    if group.name.startswith("dmtet"):
        # genus of stage 1's mesh (the "1" row) against stage 2's own mesh (before stage 3 simplifies it)
        before = [rows[0].get("genus") for rows in runs]
        after = [rows[1].get("stage2_genus") if len(rows) == 2 else None for rows in runs]
        kept = [b is not None and b == a for b, a in zip(before, after)]
        return {"runs": len(runs), "genus_kept": mean_of(kept), "genus_1_after": mean_of(a == 1 for a in after),
                "chamfer_mean": mean_of(rows[-1].get("chamfer_l1") for rows in runs)}
    rows = [r[0] for r in runs]
    if group.name.startswith("NaN"):
        log = run_dirs[0] / "log.txt"
        ok = rows[0]["returncode"] == 0 and log.exists() and "NaN/inf at step 40" in log.read_text()
        return {"runs": 1, "recovered": float(ok)}
    cls = [classify(r, group.prompt) for r in rows]
    out = {"runs": len(rows), **{k: mean_of(c[k] for c in cls) for k in ("success", "collapse", "fill", "crashed")},
           "chamfer_mean": mean_of(r.get("chamfer_l1") for r in rows)}
    if group.name.startswith("janus"):
        out |= {"mark_front_only": mean_of(bool(r.get("mark_front_only")) for r in rows), "janus": mean_of(bool(r.get("janus")) for r in rows)}
    return out


def run_suite(out_dir: Path, seeds: int = 5, workers: int | None = None) -> dict:
    import os

    from meshfusion.run_folder import slugify

    out_dir = Path(out_dir)
    gs = groups(seeds)
    jobs = [(g, Job(g.chain, g.prompt, s, out_dir / "runs" / slugify(g.name) / f"s{s}")) for g in gs for s in g.seeds]
    jobs.sort(key=lambda gj: "600" not in gj[0].name)  # the longest run first
    with ThreadPoolExecutor(max_workers=workers or os.cpu_count() or 1) as pool:
        done = list(pool.map(lambda gj: run_chain_safely(gj[1]), jobs))
    results: dict[str, dict] = {}
    for g in gs:
        mine = [(j, rows) for (gg, j), rows in zip(jobs, done) if gg is g]
        mine.sort(key=lambda m: m[0].seed)
        for j, rows in mine:
            for r in rows:
                print(json.dumps(finite_or_null({"group": g.name} | r), allow_nan=False), flush=True)
        results[g.name] = group_rates(g, [rows for _, rows in mine], [j.out for j, _ in mine])
    every = [classify(rows[0], g.prompt) for (g, _), rows in zip(jobs, done) if not g.name.startswith(("NaN", "dmtet"))]
    results["all runs: empty-scene collapse and box fill"] = {"runs": len(every), "collapse": mean_of(c["collapse"] for c in every),
                                                              "fill": mean_of(c["fill"] for c in every)}
    return results


def regressions(results: dict, baseline: dict) -> list[str]:
    """Each rate in `results` that is worse than its recorded value in `baseline`, as a line."""
    worse = []
    for name, rec in baseline.get("groups", {}).items():
        now = results.get(name)
        if now is None:
            worse.append(f"{name}: not measured")
            continue
        for key, old in rec.items():
            new = now.get(key)
            if key == "runs" or old is None or old != old:
                continue
            if new is None or new != new:
                worse.append(f"{name}: {key} not measured (recorded {old:.3g})")
            elif key.startswith("chamfer"):
                if new > old * CHAMFER_SLACK:
                    worse.append(f"{name}: {key} {new:.4f} > recorded {old:.4f} x {CHAMFER_SLACK}")
            elif key in HIGHER_IS_BETTER or key == "genus_1_after":
                if new < old - 1e-9:
                    worse.append(f"{name}: {key} {new:.2f} < recorded {old:.2f}")
            elif new > old + 1e-9:
                worse.append(f"{name}: {key} {new:.2f} > recorded {old:.2f}")
    return worse


def markdown(results: dict) -> str:
    lines = ["| check | runs | rates |", "|---|---|---|"]
    for k, v in results.items():
        lines.append(f"| {k} | {v['runs']} | " + ", ".join(f"{m} {x:.3g}" for m, x in v.items() if m != "runs") + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="the SDS failure-mode suite, with measured rates")
    ap.add_argument("--seeds", type=int, default=5, help="seeds per shape and per Janus setting (default 5)")
    ap.add_argument("--out", type=Path, default=Path("bench_out/stability"))
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--record", action="store_true", help=f"write the measured rates to {BASELINE.name} as the new baseline")
    args = ap.parse_args(argv)
    if args.seeds < 1 or (args.workers is not None and args.workers < 1):
        print("error: --seeds and --workers must be at least 1", file=sys.stderr)
        return 2
    if not args.record and not BASELINE.exists():
        print(f"error: no recorded baseline ({BASELINE}): run with --record first", file=sys.stderr)
        return 2
    results = run_suite(args.out, args.seeds, args.workers)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "stability.json").write_text(json.dumps(finite_or_null(results), indent=2, allow_nan=False) + "\n")
    md = markdown(results)
    (args.out / "stability.md").write_text(md)
    print(md)
    if args.record:
        BASELINE.write_text(json.dumps(finite_or_null({"seeds": args.seeds, "groups": results}), indent=2, allow_nan=False) + "\n")
        print(f"recorded as the baseline: {BASELINE}")
        return 0
    baseline = json.loads(BASELINE.read_text())
    if baseline.get("seeds") != args.seeds:
        print(f"error: the baseline was recorded with --seeds {baseline.get('seeds')}: rates measured with {args.seeds} are not comparable", file=sys.stderr)
        return 2
    worse = regressions(results, baseline)
    print("\n".join(["worse than recorded:"] + worse) if worse else "no rate worse than recorded")
    return 1 if worse else 0


if __name__ == "__main__":
    sys.exit(main())
