"""The ``meshfusion`` command line: parses, validates everything, then calls stages/ via the runner.

Exit codes: 0 success; 2 bad usage or bad input (one line on stderr, nothing created or changed);
1 internal failure (short message on stderr, traceback in DIR/log.txt); 130 interrupted (checkpointed).
No torch import at module level: ``meshfusion --help`` is instant.
"""

from __future__ import annotations

import argparse
import json
import sys
import traceback
from pathlib import Path
from typing import Any, Sequence

from meshfusion.errors import UserError

MAX_PROMPT_CHARS = 500
ALL_STAGES = (1, 2, 3)
EXIT_OK, EXIT_INTERNAL, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (a UserError) instead of usage text + exit."""

    def error(self, message: str):  # noqa: D401
        raise UserError(f"{message} (see '{self.prog} --help')")


# --- validation (touches nothing on disk) -------------------------------------------------------


def check_prompt(prompt: str) -> str:
    text = " ".join(prompt.split())
    if not text:
        raise UserError("the prompt is empty")
    if len(text) > MAX_PROMPT_CHARS:
        raise UserError(f"the prompt has {len(text)} characters; the limit is {MAX_PROMPT_CHARS}")
    return text


def parse_stages(text: str) -> list[int]:
    """``"1,2,3"`` -> [1, 2, 3]; stages must be known, unique and in increasing order."""
    parts = text.split(",")
    if not text or any(not p.strip().isdigit() for p in parts):
        raise UserError(f"--stages '{text}' is malformed: give stage numbers separated by commas, e.g. 1,2,3")
    numbers = [int(p) for p in parts]
    for n in numbers:
        if n not in ALL_STAGES:
            raise UserError(f"--stages: there is no stage {n} (stages are 1, 2, 3)")
    if any(b <= a for a, b in zip(numbers, numbers[1:])):
        raise UserError(f"--stages '{text}': list each stage once, in increasing order (e.g. 1,3)")
    return numbers


def _check_device(device: str) -> None:
    if device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise UserError(f"--device {device}: no CUDA device is available to this torch ({torch.__version__})")


def _validate_prompt_for_prior(prior: str, prompt: str) -> None:
    """The prior's own vocabulary check (the toy prior refuses out-of-vocabulary words)."""
    import meshfusion.priors as priors

    validate = getattr(priors, "validate_prompt", None)
    if validate is not None:
        validate(prior, prompt)


def _load_modules(numbers: Sequence[int]) -> dict[int, Any]:
    import stages

    return {n: stages.load_stage_module(n) for n in numbers}


def _preflight(modules: dict[int, Any], config, prompt: str) -> None:
    """A stage module's optional ``preflight(config, prompt)`` raises UserError for input it will
    refuse (missing weights, say), so that the refusal comes before anything is written."""
    for module in modules.values():
        check = getattr(module, "preflight", None)
        if check is not None:
            check(config, prompt)


def _resolve_config(args: argparse.Namespace):
    from meshfusion.config import load_config

    overrides = list(args.set or [])
    # The shorthands win over --set, as they are the more specific request.
    if args.seed is not None:
        overrides.append(f"seed={args.seed}")
    if args.device is not None:
        overrides.append(f"device={args.device}")
    if args.prior is not None:
        overrides.append(f"prior={args.prior}")
    return load_config(args.preset, Path(args.config) if args.config else None, overrides)


# --- commands -----------------------------------------------------------------------------------


def cmd_run(args: argparse.Namespace) -> int:
    from meshfusion import run_folder as rf
    from meshfusion.config import config_diff, config_from_dict, config_to_dict, RESUME_MAY_DIFFER

    prompt = check_prompt(args.prompt)
    requested = parse_stages(args.stages)
    config = _resolve_config(args)
    out = Path(args.out) if args.out else Path("runs") / rf.slugify(prompt)
    rf.check_out_dir(out)
    _check_device(config.device)
    _validate_prompt_for_prior(config.prior, prompt)

    # What is in --out already?
    existing = None
    if out.is_dir() and any(out.iterdir()):
        if rf.is_run(out):
            try:
                existing = rf.read_run(out)
            except UserError:
                if not args.force:
                    raise UserError(f"--out {out} holds an unreadable run.json; pass --force to start a new run there")
        elif not args.force:
            raise UserError(f"--out {out} is a non-empty folder that is not a meshfusion run; pick another or pass --force")
        if existing is not None and existing["prompt"] != prompt and not args.force:
            raise UserError(
                f"--out {out} is a run of another prompt ({existing['prompt']!r}); pick another folder or pass --force"
            )
    if args.force:
        existing = None

    notes: list[str] = []
    if existing is not None:
        stored = config_from_dict(existing["config"], f"{out}/run.json")
        diff = config_diff(stored, config)
        stage_keys = {f"{name}." for name in rf.STAGE_NAMES.values()}
        global_diff = [k for k in diff if not any(k.startswith(p) for p in stage_keys) and k not in RESUME_MAY_DIFFER]
        if global_diff:
            raise UserError(
                f"--out {out} is a run made with different {', '.join(global_diff)}; "
                "use the same values, another --out, or --force to start over"
            )
        merged = config_to_dict(config)
        for n, name in rf.STAGE_NAMES.items():
            section_diff = [k for k in diff if k.startswith(name + ".")]
            if n not in requested and section_diff:
                # A stage that is not rerun keeps the settings its files were made with.
                merged[name] = existing["config"][name]
                notes.append(f"note: {name} is not rerun, so it keeps its stored {', '.join(section_diff)}")
            elif n in requested and rf.stage_status(existing, n) == "running":
                if [k for k in section_diff if k not in RESUME_MAY_DIFFER]:
                    existing["stages"][name]["status"] = "pending"  # changed settings: start it afresh
                    notes.append(f"note: {name} settings changed, so it starts afresh instead of continuing")
                else:
                    notes.append(f"note: {name} continues from its newest checkpoint")
        config = config_from_dict(merged)

    modules = _load_modules(requested)
    _preflight(modules, config, prompt)
    done = rf.done_stages(existing) if existing is not None else set()
    inputs = {n: tuple(m.INPUTS) for n, m in modules.items()}
    plan = _plan(requested, done, inputs, lambda st: f'meshfusion run "{prompt}" --stages {st} --out {out}')

    # Validation is over: from here on the folder is created and written.
    torch_version = _torch_version()
    out.mkdir(parents=True, exist_ok=True)
    if args.force:
        rf.remove_run_files(out)
    if existing is None:
        record = rf.new_run_record(prompt, config_to_dict(config), requested, torch_version)
    else:
        record = existing
        record["stages_requested"] = requested
        record["versions"]["torch"] = torch_version
    record["config"] = config_to_dict(config)
    record["seed"] = config.seed
    rf.write_run(out, record)
    for note in notes:
        print(note)
    return _execute(out, record, plan, modules, config)


def _plan(requested, done, inputs, example):
    from meshfusion.runner import plan_inputs

    return plan_inputs(requested, done, inputs, example)


def _torch_version() -> str:
    import torch

    return torch.__version__


def _execute(out: Path, record: dict, plan: dict, modules: dict, config) -> int:
    from meshfusion.runner import execute

    print(f"run folder: {out}")
    final = execute(out, record, plan, modules, config)
    if final is not None:
        print(f"final mesh: {final} (also {final.with_suffix('.obj')}, {final.with_suffix('.ply')})")
        preview = out / "preview.png"
        if preview.is_file():
            print(f"preview: {preview}")
        if config.report:
            from meshfusion.eval.report import write_run_report

            try:
                print(f"report: {write_run_report(out)} (scores in {out / 'eval.json'})")
            except Exception as e:  # noqa: BLE001  (the mesh is done; a report failure must not fail the run)
                print(f"warning: no report written: {type(e).__name__}: {e}".splitlines()[0], file=sys.stderr)
    return EXIT_OK


def cmd_resume(args: argparse.Namespace) -> int:
    from meshfusion import run_folder as rf
    from meshfusion.config import apply_overrides, config_from_dict, resume_conflicts

    out = Path(args.dir)
    record = rf.read_run(out)
    stored = config_from_dict(record["config"], f"{out}/run.json")
    config = apply_overrides(stored, list(args.set or []))
    conflicts = resume_conflicts(stored, config)
    if conflicts:
        raise UserError(
            f"cannot resume {out}: --set changes {', '.join(conflicts)}, which must stay as stored "
            f"(only step counts may change); start a new run instead"
        )
    rf.check_out_dir(out)
    requested = [int(n) for n in record.get("stages_requested") or ALL_STAGES]
    done = rf.done_stages(record)
    remaining = [n for n in requested if n not in done]
    if not remaining:
        print(f"nothing to resume: stages {','.join(map(str, requested))} of {out} are done")
        return EXIT_OK
    _check_device(config.device)
    modules = _load_modules(remaining)
    _preflight(modules, config, record["prompt"])
    prompt = record["prompt"]
    plan = _plan(remaining, done, {n: tuple(m.INPUTS) for n, m in modules.items()},
                 lambda st: f'meshfusion run "{prompt}" --stages {st} --out {out}')
    from meshfusion.config import config_to_dict

    record["config"] = config_to_dict(config)
    rf.write_run(out, record)
    return _execute(out, record, plan, modules, config)


def cmd_info(args: argparse.Namespace) -> int:
    import yaml

    from meshfusion import run_folder as rf

    out = Path(args.dir)
    record = rf.read_run(out)
    print(f"run:     {out}")
    print(f"prompt:  {record['prompt']}")
    print(f"seed:    {record.get('seed')}")
    versions = record.get("versions", {})
    print("versions: " + ", ".join(f"{k} {v}" for k, v in versions.items()))
    print(f"created: {record.get('created')}   updated: {record.get('updated')}")
    print(f"stages requested: {','.join(map(str, record.get('stages_requested', [])))}")
    print("config:")
    for line in yaml.safe_dump(record["config"], sort_keys=False).splitlines():
        print(f"  {line}")
    print("stages:")
    for n, name in rf.STAGE_NAMES.items():
        rec = record["stages"].get(name, rf.empty_stage_record())
        total = rec.get("total_steps")
        step = f"{rec.get('step', 0)}/{total}" if total else "-"
        wall = rec.get("wall_time_s") or 0.0
        line = f"  {name}: {rec.get('status', 'pending'):8s} step {step:>11s}  time {wall:8.1f} s"
        if rec.get("peak_rss_mb"):
            line += f"  peak {rec['peak_rss_mb']:.0f} MB"
        if rec.get("input"):
            line += f"  input {rec['input']}"
        print(line)
        if rec.get("mesh"):
            print(f"      mesh: {rec['mesh']}")
        if rec.get("error"):
            print(f"      error: {rec['error']}")
        files = rf.stage_files(out, n)
        if files:
            print(f"      files: {', '.join(files)}")
    final = out / "mesh.glb"
    print(f"final mesh: {final if final.is_file() else '(none yet)'}")
    return EXIT_OK


def cmd_clean(args: argparse.Namespace) -> int:
    src, dst = Path(args.input), Path(args.output)
    if dst.suffix.lower() not in (".glb", ".obj", ".ply"):
        raise UserError(f"-o {dst}: the output must end in .glb, .obj or .ply")
    if args.max_error is not None and args.max_error <= 0:
        raise UserError(f"--max-error must be positive, got {args.max_error}")
    if args.max_faces is not None and args.max_faces < 4:
        raise UserError(f"--max-faces must be at least 4, got {args.max_faces}")
    if not src.is_file():
        raise UserError(f"{src} does not exist" if not src.exists() else f"{src} is not a file")
    if not dst.parent.is_dir():
        raise UserError(f"-o {dst}: the folder {dst.parent} does not exist")
    if dst.exists() and dst.is_dir():
        raise UserError(f"-o {dst} is a folder")
    from meshfusion import run_folder as rf

    rf.check_out_dir(dst.parent)
    try:
        from meshfusion.mesh import io as mesh_io
        from meshfusion.mesh.pipeline import clean_mesh, planar_settings
    except ModuleNotFoundError as e:
        if e.name and e.name.startswith("meshfusion.mesh"):
            raise UserError("mesh cleanup (meshfusion.mesh) is not available yet") from None
        raise
    from meshfusion.config import Stage3Config

    defaults = Stage3Config()
    mesh = mesh_io.load_mesh(src)
    result = clean_mesh(
        mesh,
        max_error=args.max_error if args.max_error is not None else defaults.max_error,
        max_faces=args.max_faces,
        min_component_fraction=args.min_component_fraction,
        planar=planar_settings(not args.no_flatten, defaults.planar_angle_deg, defaults.planar_max_move, not args.no_polyhedron),
        refit=defaults.refit_vertices and not args.no_refit,
    )
    mesh_io.export_mesh(result.mesh, dst)
    report_path = dst.with_name(dst.stem + ".quality.json")
    mesh_io.write_report(result.report, report_path)
    print(f"cleaned mesh: {dst} ({len(result.mesh.vertices)} vertices, {len(result.mesh.faces)} faces)")
    print(f"quality report: {report_path}")
    return EXIT_OK


def _lazy(module: str, attr: str, what: str):
    import importlib

    try:
        return getattr(importlib.import_module(module), attr)
    except ModuleNotFoundError as e:
        if e.name and module.startswith(e.name):
            raise UserError(f"{what} is not available yet ({module} is missing)") from None
        raise
    except AttributeError:
        raise UserError(f"{what} is not available yet ({module}.{attr} is missing)") from None


def cmd_prior_train(args: argparse.Namespace) -> int:
    out = Path(args.out)
    from meshfusion import run_folder as rf

    rf.check_out_dir(out)
    if args.minutes is not None and args.minutes <= 0:
        raise UserError(f"--minutes must be positive, got {args.minutes}")
    _check_device(args.device)
    train_prior = _lazy("meshfusion.priors.training", "train_prior", "prior training")
    if args.init is not None and not Path(args.init).is_file():
        raise UserError(f"--init {args.init}: no such weights file")
    if not 1 <= args.harmonics <= 8:
        raise UserError(f"--harmonics must be between 1 and 8, got {args.harmonics}")
    if args.marked_share is not None and not 0.0 <= args.marked_share <= 1.0:
        raise UserError(f"--marked-share must be between 0 and 1, got {args.marked_share}")
    if args.threads < 1:
        raise UserError(f"--threads must be at least 1, got {args.threads}")
    train_prior(out_dir=out, minutes=args.minutes, seed=args.seed, device=args.device, threads=args.threads,
                init=args.init, marked_share=args.marked_share, ray_map=args.ray_map,
                loss_weighting=args.loss_weighting, harmonics=args.harmonics)
    return EXIT_OK


def cmd_prior_sample(args: argparse.Namespace) -> int:
    prompt = check_prompt(args.prompt)
    if args.n < 1:
        raise UserError(f"-n must be at least 1, got {args.n}")
    out = Path(args.output)
    if out.exists() and out.is_dir():
        raise UserError(f"-o {out} is a folder")
    from meshfusion import run_folder as rf

    rf.check_out_dir(out.parent)
    _check_device(args.device)
    sample_grid = _lazy("meshfusion.priors.sampling", "sample_grid", "prior sampling")
    sample_grid(prompt=prompt, n=args.n, out_path=out, seed=args.seed, guidance=args.guidance, device=args.device)
    print(f"samples: {out}")
    return EXIT_OK


def cmd_eval(args: argparse.Namespace) -> int:
    from meshfusion.eval.run_eval import evaluate_run, finite_or_null, format_eval

    result = evaluate_run(Path(args.dir))
    print(json.dumps(finite_or_null(result), indent=2, default=str, allow_nan=False) if args.json else format_eval(result))
    return EXIT_OK


def cmd_bench(args: argparse.Namespace) -> int:
    from meshfusion import run_folder as rf
    from meshfusion.eval.bench import run_bench

    out = Path(args.out)
    rf.check_out_dir(out)
    if args.workers is not None and args.workers < 1:
        raise UserError(f"--workers must be at least 1, got {args.workers}")
    run_bench(out, quick=args.quick, workers=args.workers)
    print(f"table: {out / 'bench.md'} (also bench.csv, bench.json); chart: {out / 'bench.png'}")
    return EXIT_OK


# --- parser -------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    from meshfusion import __version__

    parser = _Parser(
        prog="meshfusion",
        description="Text to a clean, manifold, coloured triangle mesh: a NeRF by score distillation "
        "(stage 1), DMTet refinement (stage 2), mesh cleanup (stage 3).",
    )
    parser.add_argument("--version", action="version", version=f"meshfusion {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    def options_epilog() -> str:
        from meshfusion.config import describe_options

        return "config keys for --set key=value (and --config YAML files):\n" + describe_options()

    run = sub.add_parser(
        "run", help="run stages for a prompt", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Run the listed stages for PROMPT into DIR (default runs/<slug of the prompt>).",
        epilog=options_epilog(),
    )
    run.add_argument("prompt", metavar="PROMPT", help='what to make, e.g. "a red cube"')
    run.add_argument("--stages", default="1,2,3", help="stages to run, increasing, e.g. 1,2,3 or 2,3 (default 1,2,3)")
    run.add_argument("--out", metavar="DIR", help="run folder (default runs/<slug of the prompt>)")
    run.add_argument("--preset", help="fast, default or quality (configs/<preset>.yaml)")
    run.add_argument("--config", metavar="FILE", help="YAML file of config keys, applied after the preset")
    run.add_argument("--set", action="append", metavar="KEY=VALUE", help="one config key, e.g. stage1.steps=300 (repeatable)")
    run.add_argument("--seed", type=int, help="random seed (same as --set seed=N)")
    run.add_argument("--device", help="cpu or cuda (same as --set device=...)")
    run.add_argument("--prior", metavar="NAME", help="2D diffusion prior (default toy, the embedded one)")
    run.add_argument("--force", action="store_true", help="start afresh in DIR even if it holds another run")
    run.set_defaults(func=cmd_run)

    resume = sub.add_parser("resume", help="continue an interrupted run from its newest checkpoint",
                            description="Continue the first unfinished stage of DIR from its newest checkpoint, "
                            "then the remaining stages the run asked for.")
    resume.add_argument("dir", metavar="DIR")
    resume.add_argument("--set", action="append", metavar="KEY=VALUE",
                        help="change a step count (stage1.steps, stage2.steps, *.checkpoint_every) or report; other keys are refused")
    resume.set_defaults(func=cmd_resume)

    info = sub.add_parser("info", help="show a run: prompt, config, stage status, step, time, files")
    info.add_argument("dir", metavar="DIR")
    info.set_defaults(func=cmd_info)

    clean = sub.add_parser("clean", help="stage 3 on any mesh: repair, make manifold, simplify")
    clean.add_argument("input", metavar="IN", help="input mesh (.glb, .obj, .ply, .stl, .off)")
    clean.add_argument("-o", "--output", metavar="OUT", required=True, help="output mesh (.glb, .obj or .ply)")
    clean.add_argument("--max-error", type=float, help="largest surface deviation, fraction of the bbox diagonal (default: stage 3's, 0.01)")
    clean.add_argument("--max-faces", type=int, help="face budget after simplification")
    clean.add_argument("--min-component-fraction", type=float, default=0.02,
                       help="drop components below this fraction of the largest one's area (default 0.02)")
    clean.add_argument("--no-flatten", action="store_true",
                       help="do not flatten the mesh's flat sides before simplifying (stage3.flatten_planes=false)")
    clean.add_argument("--no-polyhedron", action="store_true",
                       help="never replace the mesh by the convex polyhedron its flat sides close (stage3.polyhedron_from_planes=false)")
    clean.add_argument("--no-refit", action="store_true",
                       help="keep the simplified mesh's vertices where simplification left them (stage3.refit_vertices=false)")
    clean.set_defaults(func=cmd_clean)

    ev = sub.add_parser("eval", help="score a run: accuracy against the toy ground truth, mesh quality, capacity, timings")
    ev.add_argument("dir", metavar="DIR")
    ev.add_argument("--json", action="store_true", help="print the full result as JSON")
    ev.set_defaults(func=cmd_eval)

    bench = sub.add_parser("bench", help="accuracy against wall time over presets and stage combinations, with a chart")
    bench.add_argument("--out", metavar="DIR", required=True)
    bench.add_argument("--quick", action="store_true", help="3 prompts, the fast preset, stages 1+3 and 1+2+3 (a few minutes)")
    bench.add_argument("--workers", type=int, default=None, help="runs at once (default: one per CPU core, each with one torch thread)")
    bench.set_defaults(func=cmd_bench)

    prior = sub.add_parser("prior", help="the embedded toy prior: train it, sample from it")
    prior_sub = prior.add_subparsers(dest="prior_command", metavar="PRIOR_COMMAND")
    train = prior_sub.add_parser("train", help="train the toy-world diffusion prior")
    train.add_argument("--out", metavar="DIR", required=True)
    train.add_argument("--minutes", type=float, help="time budget (default: the trainer's own)")
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--device", default="cpu")
    train.add_argument("--threads", type=int, default=1,
                       help="torch CPU threads (default 1: the other core stays free for other work)")
    train.add_argument("--init", metavar="WEIGHTS", help="start from these prior weights (a fine-tune) instead of from scratch")
    train.add_argument("--marked-share", type=float, metavar="P",
                       help="share of training images showing a marked cube or sphere (default: the first recipe's 1/6)")
    train.add_argument("--ray-map", action="store_true",
                       help="give the network each pixel's camera ray as extra input channels (a new run, or a fine-tune of --init)")
    train.add_argument("--loss-weighting", choices=("eps", "v"), default="eps",
                       help="eps: the plain noise-prediction loss; v: weighted by 1/alpha_bar (capped), as v-prediction weighs"
                            " the clean image, so that the high-noise steps, where only the prompt and camera say what is there, count")
    train.add_argument("--harmonics", type=int, default=1, metavar="K",
                       help="also give the network sin/cos of 2..K times the camera azimuth (default 1: sin/cos of the azimuth only)")
    train.set_defaults(func=cmd_prior_train)
    sample = prior_sub.add_parser("sample", help="sample a grid of images for a prompt")
    sample.add_argument("prompt", metavar="PROMPT")
    sample.add_argument("-n", type=int, default=16, help="number of images (default 16)")
    sample.add_argument("-o", "--output", default="grid.png", metavar="PNG", help="output image (default grid.png)")
    sample.add_argument("--seed", type=int, default=0)
    sample.add_argument("--guidance", type=float, default=7.5, help="classifier-free guidance scale (default 7.5)")
    sample.add_argument("--device", default="cpu")
    sample.set_defaults(func=cmd_prior_sample)
    prior.set_defaults(func=None, parser=prior)
    parser.set_defaults(func=None, parser=parser)
    return parser


def _run_dir_of(args: argparse.Namespace) -> Path | None:
    if getattr(args, "command", None) == "run":
        from meshfusion.run_folder import slugify

        return Path(args.out) if args.out else Path("runs") / slugify(" ".join(args.prompt.split()))
    if getattr(args, "command", None) == "resume":
        return Path(args.dir)
    return None


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = None
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        if args.func is None:
            target = getattr(args, "parser", parser)
            target.print_help(sys.stderr)
            return EXIT_USAGE
        return int(args.func(args) or 0)
    except UserError as e:
        print(f"error: {str(e).splitlines()[0] if str(e) else type(e).__name__}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as e:
        runner = sys.modules.get("meshfusion.runner")
        if runner is not None and isinstance(e, runner.StageInterrupted):
            print(str(e), file=sys.stderr)
            return EXIT_INTERRUPTED
        run_dir = _run_dir_of(args) if args is not None else None
        where = ""
        if run_dir is not None and run_dir.is_dir():
            try:
                with open(run_dir / "log.txt", "a", encoding="utf-8") as log:
                    log.write(f"internal failure:\n{traceback.format_exc()}\n")
                where = f"; the traceback is in {run_dir / 'log.txt'}"
            except OSError:
                where = ""
        if not where:
            traceback.print_exc(file=sys.stderr)
        summary = f"{type(e).__name__}: {e}".splitlines()[0][:300]
        print(f"error: internal failure ({summary}){where}", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    raise SystemExit(main())
