"""The stage runner: the optimisation loop, progress, checkpoints, interrupt and resume.

A stage is a small object (see ``Stage``) built by a stage module in ``stages/`` from a
``StageContext``. The runner owns everything around it:

- the loop ``for step in range(start, total): stage.step(step)`` and the progress bar
  (tqdm on a terminal, plain periodic lines otherwise; both also go to ``DIR/log.txt``);
- checkpoints every ``config.<stage>.checkpoint_every`` steps and at the end, keeping the newest 2;
  each holds the stage's tensors, the RNG states the runner seeded (torch global, the context's
  ``generator``, numpy, python ``random``), the step and the resolved config;
- SIGINT/SIGTERM: finish the current step, checkpoint, raise ``StageInterrupted`` (exit 130);
- resume: a stage whose run.json status is ``running`` continues from its newest valid checkpoint
  (a corrupt newest one is skipped with a warning), so a run killed anywhere, even by SIGKILL,
  and resumed gives the same result as an uninterrupted one (same seed, same thread count);
- run.json per stage, and the final mesh copied to ``DIR/mesh.glb``, ``mesh.obj``, ``mesh.ply``.

The library never imports ``stages/``: the caller (the CLI, or a test) hands stage modules in.
"""

from __future__ import annotations

import json
import logging
import math
import random
import resource
import shutil
import signal
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Protocol, runtime_checkable

import torch

from meshfusion import checkpoint as ckpt
from meshfusion import run_folder as rf
from meshfusion.config import RunConfig, config_from_dict, config_to_dict, resume_conflicts
from meshfusion.errors import UserError
from meshfusion.run_folder import METRICS_FILE, load_metrics_history

KEEP_CHECKPOINTS = 2


# --- the protocol a stage implements -------------------------------------------------------------


@dataclass
class StageContext:
    """What a stage is built from."""

    run_dir: Path
    """The run folder DIR."""
    stage_dir: Path
    """DIR/stageN: checkpoints (written by the runner) and the stage's artifact (written by ``finish``)."""
    prompt: str
    """The user's prompt, as typed (normalise it with meshfusion.prompt)."""
    config: RunConfig
    """The resolved run config; a stage reads its own section (``config.stage1``...)."""
    seed: int
    """The stage's seed (derived from ``config.seed`` and the stage number)."""
    device: str
    """Torch device string."""
    input_dir: Path | None
    """Folder of the stage whose output this stage consumes (None for stage 1)."""
    input_mesh: Path | None
    """Final mesh of the input stage (the path its ``finish`` returned), or None."""
    logger: logging.Logger
    """Writes to DIR/log.txt."""
    generator: torch.Generator = field(default_factory=torch.Generator)
    """Seeded CPU generator. Draw all randomness from it (or the seeded global RNG): the runner
    saves and restores both in every checkpoint, so a stage needs not store them itself."""
    number: int = 0
    """The stage number (1, 2, 3)."""


@runtime_checkable
class Stage(Protocol):
    """One stage of the pipeline, driven by the runner."""

    name: str
    """"stage1", "stage2" or "stage3" (the run.json key and the config section)."""
    total_steps: int
    """Number of optimisation steps; the runner calls ``step(0) ... step(total_steps - 1)``."""

    def step(self, step: int) -> dict[str, float]:
        """Do one optimisation step; return scalars to log (at least ``"loss"`` when there is one)."""
        ...

    def state_tensors(self) -> tuple[dict[str, torch.Tensor], dict]:
        """Everything needed to resume after the last completed step: parameters, optimiser
        (``checkpoint.optimizer_to_tensors``), stored non-deterministic inputs, as tensors plus a
        JSON-able dict. The runner's own RNGs are saved separately; any other generator the stage
        owns goes in here (``checkpoint.rng_to_tensors``)."""
        ...

    def load_state_tensors(self, tensors: dict[str, torch.Tensor], meta: dict) -> None:
        """Restore what ``state_tensors`` returned (strictly: name missing/unexpected keys)."""
        ...

    def finish(self, stage_dir: Path) -> Path:
        """Write the stage artifact into ``stage_dir``; return the final mesh path (.glb/.ply/.obj with
        vertex colours, in the toy-world frame). A ``preview.png`` next to it is copied to DIR."""
        ...


class StageModule(Protocol):
    """What a module in ``stages/`` exposes."""

    NAME: str
    """The stage name, e.g. "stage2"."""
    INPUTS: tuple[int, ...]
    """Earlier stages it can take its input from, preferred first, e.g. (2, 1); () for none."""

    def build(self, ctx: StageContext) -> Stage: ...

    # Optional: ``def preflight(config: RunConfig, prompt: str) -> None`` raises UserError for input
    # the stage would refuse (missing prior weights, say); the CLI calls it before creating DIR.


class StageInterrupted(Exception):
    """SIGINT/SIGTERM arrived; the stage was checkpointed. The CLI exits with code 130."""

    def __init__(self, run_dir: Path, stage: str, step: int | None, total: int | None):
        self.run_dir, self.stage, self.step, self.total = Path(run_dir), stage, step, total
        where = f"in {stage} at step {step}/{total}; checkpoint saved" if step is not None else f"before {stage}"
        super().__init__(f"interrupted {where}. Resume with: meshfusion resume {run_dir}")


# --- planning: which stage reads which ----------------------------------------------------------


def plan_inputs(
    requested: list[int],
    done: set[int],
    inputs: dict[int, tuple[int, ...]],
    example: Callable[[str], str] | None = None,
) -> dict[int, int | None]:
    """For each requested stage, the stage it reads its input from.

    ``done`` are the stages finished in the run folder; ``example`` turns a ``--stages`` value into
    a command line for the refusal message. Running stage n makes every later stage
    stale (it was built from the old output), so those stop counting as done.
    """
    available = set(done)
    plan: dict[int, int | None] = {}
    for n in requested:
        wanted = inputs[n]
        source = None
        if wanted:
            source = next((m for m in wanted if m in available), None)
            if source is None:
                alt = " or ".join(f"stage {m}" for m in wanted)
                first = wanted[-1]
                stages = f"{first},{n}"
                how = f" (e.g. {example(stages)})" if example else f" (e.g. --stages {stages})"
                raise UserError(f"stage {n} needs the output of {alt}, which this run does not have; run stage {first} first{how}")
        plan[n] = source
        available = {m for m in available if m < n} | {n}
    return plan


def stage_seed(seed: int, number: int) -> int:
    """A distinct, reproducible seed per stage."""
    return (seed * 1_000_003 + number * 7919) % (2**63 - 1)


# --- RNG state the runner owns ------------------------------------------------------------------


def _seed_all(seed: int, generator: torch.Generator) -> None:
    import numpy as np

    torch.manual_seed(seed)
    generator.manual_seed(seed)
    random.seed(seed)
    np.random.seed(seed % 2**32)


def _rng_state(generator: torch.Generator, device: str) -> tuple[dict[str, torch.Tensor], dict]:
    import numpy as np

    tensors = {"runner.rng.torch": torch.get_rng_state(), "runner.rng.generator": generator.get_state()}
    if device.startswith("cuda") and torch.cuda.is_available():
        tensors["runner.rng.cuda"] = torch.cuda.get_rng_state()
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    tensors["runner.rng.numpy"] = torch.from_numpy(np.asarray(keys, dtype=np.int64))
    py = random.getstate()
    meta = {
        "numpy": {"kind": kind, "pos": int(pos), "has_gauss": int(has_gauss), "cached": float(cached)},
        "python": [py[0], list(py[1]), py[2]],
    }
    return tensors, meta


def _set_rng_state(tensors: dict[str, torch.Tensor], meta: dict, generator: torch.Generator) -> None:
    import numpy as np

    torch.set_rng_state(tensors["runner.rng.torch"])
    generator.set_state(tensors["runner.rng.generator"])
    if "runner.rng.cuda" in tensors and torch.cuda.is_available():
        torch.cuda.set_rng_state(tensors["runner.rng.cuda"])
    n = meta["numpy"]
    keys = tensors["runner.rng.numpy"].numpy().astype(np.uint32)
    np.random.set_state((n["kind"], keys, n["pos"], n["has_gauss"], n["cached"]))
    py = meta["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))


# --- progress -----------------------------------------------------------------------------------


def _fmt_time(seconds: float) -> str:
    seconds = int(max(0, seconds))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else f"{m}m{s:02d}s"


class Progress:
    """tqdm bar on a terminal; otherwise a plain line every ~5% of the steps or 15 s."""

    def __init__(self, name: str, start: int, total: int, logger: logging.Logger, stream=None):
        self.name, self.start, self.total, self.logger = name, start, total, logger
        self.stream = stream or sys.stdout
        self.t0 = time.monotonic()
        self.last_print = self.t0
        self.every = max(1, total // 20)
        self.bar = None
        if self.stream.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=start, desc=name, file=self.stream, dynamic_ncols=True)

    def line(self, step: int, metrics: dict[str, float]) -> str:
        elapsed = time.monotonic() - self.t0
        done = step - self.start
        rate = done / elapsed if elapsed > 0 else 0.0
        eta = (self.total - step) / rate if rate > 0 else float("nan")
        scalars = " ".join(f"{k} {v:.4g}" for k, v in metrics.items())
        eta_s = _fmt_time(eta) if eta == eta else "?"
        return f"{self.name} step {step}/{self.total} {scalars} {rate:.2f} it/s ETA {eta_s}".replace("  ", " ")

    def update(self, step: int, metrics: dict[str, float]) -> None:
        """``step`` is the number of completed steps."""
        now = time.monotonic()
        periodic = step % self.every == 0 or step == self.total or now - self.last_print > 15
        if self.bar is not None:
            self.bar.update(1)
            if metrics:
                self.bar.set_postfix({k: f"{v:.4g}" for k, v in metrics.items()}, refresh=False)
        elif periodic:
            print(self.line(step, metrics), file=self.stream, flush=True)
        if periodic:
            self.last_print = now
            self.logger.info(self.line(step, metrics))

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


# --- signals ------------------------------------------------------------------------------------


class _SignalFlag:
    """Turns SIGINT/SIGTERM into a flag checked between steps; a second signal aborts at once."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._old: dict[int, Any] = {}

    def _handler(self, signum, frame):  # noqa: ANN001
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum

    def __enter__(self) -> "_SignalFlag":
        import threading

        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                self._old[s] = signal.signal(s, self._handler)
        return self

    def __exit__(self, *exc) -> None:
        for s, old in self._old.items():
            signal.signal(s, old)


# --- logging ------------------------------------------------------------------------------------


def open_run_logger(run_dir: Path) -> logging.Logger:
    """A logger writing to DIR/log.txt (appending; one per run folder)."""
    logger = logging.getLogger(f"meshfusion.run.{Path(run_dir).resolve()}")
    logger.setLevel(logging.INFO)
    logger.propagate = False
    target = str((Path(run_dir) / "log.txt").resolve())
    if not any(isinstance(h, logging.FileHandler) and h.baseFilename == target for h in logger.handlers):
        handler = logging.FileHandler(target, encoding="utf-8")
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
        logger.addHandler(handler)
    return logger


def close_run_logger(logger: logging.Logger) -> None:
    for h in list(logger.handlers):
        h.close()
        logger.removeHandler(h)


def _peak_rss_mb() -> float:
    # ru_maxrss is in KiB on Linux; it is the process peak, not per stage.
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


# --- final mesh ---------------------------------------------------------------------------------


def export_run_mesh(mesh_path: Path, run_dir: Path) -> Path:
    """Copy a stage's final mesh to DIR/mesh.glb, mesh.obj, mesh.ply (vertex colours kept)."""
    import trimesh

    mesh = trimesh.load(str(mesh_path), force="mesh", process=False)
    for ext in ("glb", "obj", "ply"):
        data = mesh.export(file_type=ext)
        if isinstance(data, str):
            data = data.encode("utf-8")
        ckpt.atomic_write_bytes(Path(run_dir) / f"mesh.{ext}", data)
    preview = Path(mesh_path).with_name("preview.png")
    if preview.is_file():
        shutil.copyfile(preview, Path(run_dir) / "preview.png")
    return Path(run_dir) / "mesh.glb"


def _rel(path: Path, run_dir: Path) -> str:
    try:
        return str(Path(path).resolve().relative_to(Path(run_dir).resolve()))
    except ValueError:
        return str(Path(path).resolve())


# --- the loop -----------------------------------------------------------------------------------


@dataclass
class _Session:
    run_dir: Path
    record: dict[str, Any]
    config: RunConfig
    logger: logging.Logger
    flag: _SignalFlag
    echo: Callable[[str], None]

    def save_record(self) -> None:
        self.record["config"] = config_to_dict(self.config)
        rf.write_run(self.run_dir, self.record)


def _checkpoint_every(config: RunConfig, name: str, total: int) -> int:
    section = getattr(config, name, None)
    every = getattr(section, "checkpoint_every", None)
    return int(every) if every else total


def _save(session: _Session, ctx: StageContext, stage: Stage, step: int, metrics: dict[str, float]) -> None:
    tensors, meta = stage.state_tensors()
    rng_t, rng_meta = _rng_state(ctx.generator, ctx.device)
    all_tensors = {f"stage.{k}": v for k, v in tensors.items()} | rng_t
    full_meta = {
        "format": 1,
        "stage": stage.name,
        "step": step,
        "total_steps": stage.total_steps,
        "prompt": ctx.prompt,
        "seed": ctx.seed,
        "config": config_to_dict(ctx.config),
        "stage_meta": meta,
        "rng": rng_meta,
        "metrics": metrics,
    }
    ckpt.save_checkpoint(ckpt.checkpoint_path(ctx.stage_dir, step), all_tensors, full_meta)
    ckpt.prune_checkpoints(ctx.stage_dir, keep=KEEP_CHECKPOINTS)


def _restore(session: _Session, ctx: StageContext, stage: Stage) -> tuple[int, dict[str, float]] | None:
    """Load the newest valid checkpoint into ``stage``; returns (completed steps, metrics) or None."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        found = ckpt.latest_checkpoint(ctx.stage_dir)
    for w in caught:
        msg = f"warning: {w.message}"
        session.logger.warning(msg)
        print(msg, file=sys.stderr)
    if found is None:
        return None
    path, tensors, meta = found
    if meta.get("stage") != stage.name:
        raise ckpt.CheckpointError(f"{path} belongs to {meta.get('stage')!r}, not {stage.name!r}")
    conflicts = resume_conflicts(config_from_dict(meta["config"], str(path)), ctx.config)
    if conflicts:
        raise UserError(f"cannot resume {stage.name}: config differs from its checkpoint in {', '.join(conflicts)}")
    stage_tensors = ckpt.split_prefix(tensors, "stage")
    stage.load_state_tensors(stage_tensors, meta["stage_meta"])
    _set_rng_state(tensors, meta["rng"], ctx.generator)
    session.logger.info(f"{stage.name}: resumed from {path.name} (step {meta['step']})")
    return int(meta["step"]), dict(meta.get("metrics") or {})


def run_stage(session: _Session, number: int, module: StageModule, input_stage: int | None, prompt: str) -> Path:
    """Build, (resume,) loop, checkpoint and finish one stage; returns its final mesh path."""
    run_dir, record, config = session.run_dir, session.record, session.config
    name = rf.STAGE_NAMES[number]
    if module.NAME != name:
        raise RuntimeError(f"stage module for {number} calls itself {module.NAME!r}, expected {name!r}")
    stage_dir = run_dir / name
    rec = record["stages"][name]
    # Continue only where there is something to continue from (a kill before the first checkpoint
    # leaves none); a fresh start then equals an uninterrupted run because everything is reseeded.
    continuing = rec["status"] == "running" and bool(ckpt.list_checkpoints(stage_dir))
    if not continuing:
        # A fresh start: this stage's old files and every later stage's go (they came from old inputs).
        for m, other in rf.STAGE_NAMES.items():
            if m >= number:
                if (run_dir / other).is_dir():
                    shutil.rmtree(run_dir / other)
                if m > number:
                    record["stages"][other] = rf.empty_stage_record()
        record["stages"][name] = rec = rf.empty_stage_record()
    stage_dir.mkdir(parents=True, exist_ok=True)

    input_dir = input_mesh = None
    if input_stage is not None:
        in_name = rf.STAGE_NAMES[input_stage]
        input_dir = run_dir / in_name
        mesh_rel = record["stages"][in_name].get("mesh")
        input_mesh = (run_dir / mesh_rel) if mesh_rel else None
        if input_mesh is None or not input_mesh.is_file():
            raise UserError(f"{name} needs {in_name}'s mesh, which is missing from {run_dir}; rerun {in_name}")

    seed = stage_seed(config.seed, number)
    generator = torch.Generator()
    _seed_all(seed, generator)
    ctx = StageContext(
        run_dir=run_dir, stage_dir=stage_dir, prompt=prompt, config=config, seed=seed, device=config.device,
        input_dir=input_dir, input_mesh=input_mesh, logger=session.logger, generator=generator, number=number,
    )
    session.logger.info(f"{name}: building (input: {input_dir.name if input_dir else 'prompt'}, seed {seed})")
    stage = module.build(ctx)
    total = int(stage.total_steps)

    start, metrics = 0, {}
    if continuing:
        restored = _restore(session, ctx, stage)
        if restored is not None:
            start, metrics = restored
        else:
            session.logger.info(f"{name}: no usable checkpoint, starting from step 0")
            _seed_all(seed, generator)
            stage = module.build(ctx)  # rebuild so the fresh start matches an uninterrupted run
            total = int(stage.total_steps)
    prior_wall = float(rec.get("wall_time_s") or 0.0)
    rec.update(status="running", total_steps=total, step=min(start, total), input=input_dir.name if input_dir else None)
    rec["started"] = rec.get("started") or rf.now_iso()
    session.save_record()

    every = _checkpoint_every(config, name, total)
    t0 = time.monotonic()
    progress = Progress(name, min(start, total), total, session.logger)
    history = load_metrics_history(stage_dir, upto=start)  # the loss curves of the report

    def bookkeep(step: int) -> None:
        rec.update(step=step, wall_time_s=round(prior_wall + time.monotonic() - t0, 3),
                   peak_rss_mb=round(_peak_rss_mb(), 1), last_metrics=metrics)
        session.save_record()

    def save(step: int) -> None:
        # the history first: a kill between the two then leaves extra entries, which a resume drops
        ckpt.atomic_write_text(stage_dir / METRICS_FILE, json.dumps(history, allow_nan=False))
        _save(session, ctx, stage, step, metrics)

    try:
        step = start
        while step < total:
            if session.flag.signum is not None:
                break
            out = stage.step(step)
            metrics = {k: float(v) for k, v in (out or {}).items()}
            step += 1
            history.append({"step": step} | {k: (v if math.isfinite(v) else None) for k, v in metrics.items()})
            progress.update(step, metrics)
            if step % every == 0 and step < total:
                save(step)
                bookkeep(step)
        if session.flag.signum is not None and step < total:
            save(step)
            bookkeep(step)
            session.logger.info(f"{name}: interrupted by signal {session.flag.signum} at step {step}/{total}")
            raise StageInterrupted(run_dir, name, step, total)
    finally:
        progress.close()

    final = ckpt.checkpoint_path(stage_dir, total)
    if start < total or not final.exists():
        save(total)
    bookkeep(total)
    mesh_path = Path(stage.finish(stage_dir))
    if not mesh_path.is_file():
        raise RuntimeError(f"{name}.finish returned {mesh_path}, which does not exist")
    export_run_mesh(mesh_path, run_dir)
    rec.update(status="done", mesh=_rel(mesh_path, run_dir), finished=rf.now_iso())
    record["final_mesh"] = "mesh.glb"
    bookkeep(total)
    session.logger.info(f"{name}: done in {rec['wall_time_s']:.1f} s, mesh {rec['mesh']}")
    session.echo(f"{name} done: {rec['mesh']}")
    return mesh_path


def execute(
    run_dir: Path,
    record: dict[str, Any],
    plan: dict[int, int | None],
    modules: dict[int, StageModule],
    config: RunConfig,
    echo: Callable[[str], None] = print,
) -> Path | None:
    """Run the planned stages (stage number -> input stage number) in order; returns DIR/mesh.glb.

    ``record`` is the run.json dict (already on disk); a stage whose status there is ``running``
    continues from its newest checkpoint, any other starts afresh.
    Raises StageInterrupted on SIGINT/SIGTERM, UserError on bad input, anything else is internal.
    """
    run_dir = Path(run_dir)
    logger = open_run_logger(run_dir)
    session = _Session(run_dir=run_dir, record=record, config=config, logger=logger, flag=_SignalFlag(), echo=echo)
    final: Path | None = None
    threads_before = torch.get_num_threads()
    wanted = getattr(config, "threads", None)
    if wanted:
        torch.set_num_threads(int(wanted))  # results are reproducible for a fixed thread count
    threads = torch.get_num_threads()
    if record.setdefault("torch_threads", threads) != threads:
        msg = (f"warning: this run was made with {record['torch_threads']} torch threads, now {threads}; "
               f"results can differ in the last digits (set OMP_NUM_THREADS={record['torch_threads']} to match)")
        logger.warning(msg)
        print(msg, file=sys.stderr)
    try:
        with session.flag:
            for number, input_stage in plan.items():
                if session.flag.signum is not None and final is not None:
                    raise StageInterrupted(run_dir, rf.STAGE_NAMES[number], None, None)
                try:
                    run_stage(session, number, modules[number], input_stage, record["prompt"])
                except (StageInterrupted, UserError):
                    raise
                except BaseException as e:
                    rec = record["stages"][rf.STAGE_NAMES[number]]
                    rec["error"] = f"{type(e).__name__}: {e}".splitlines()[0][:300]
                    session.save_record()
                    raise
                final = run_dir / "mesh.glb"
    finally:
        close_run_logger(logger)
        torch.set_num_threads(threads_before)
    return final
