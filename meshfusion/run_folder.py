"""The run folder: ``DIR/run.json``, ``DIR/log.txt``, ``DIR/stageN/``, ``DIR/mesh.{glb,obj,ply}``.

``run.json`` (schema 1)::

    {
      "schema": 1,
      "kind": "meshfusion-run",
      "prompt": "a red cube",
      "seed": 0,
      "config": {...resolved RunConfig as a nested dict...},
      "stages_requested": [1, 2, 3],          # what the last `run` asked for; `resume` finishes these
      "versions": {"meshfusion": "0.1.0", "torch": "2.13.0+cpu", "python": "3.11.7"},
      "torch_threads": 1,                     # determinism holds for the same seed and thread count
      "created": "2025-...Z", "updated": "2025-...Z",
      "final_mesh": "mesh.glb" | null,        # copy of the last finished stage's mesh
      "stages": {
        "stage1": {
          "status": "pending" | "running" | "done",
          "step": 120, "total_steps": 300,    # completed steps
          "wall_time_s": 12.5,                # summed over all sessions of this stage
          "peak_rss_mb": 812.0,               # process peak (getrusage) during the stage's last session
          "input": "stage1" | null,           # the stage folder this stage read its input from
          "mesh": "stage1/mesh.glb" | null,   # the stage's final mesh, relative to DIR
          "started": "...", "finished": "..." | null,
          "last_metrics": {"loss": 0.12},
          "error": null | "RuntimeError: ..." # set when the stage ended in an internal failure
        }, ...
      }
    }

This module needs no torch, so ``meshfusion info`` and input validation stay fast.
"""

from __future__ import annotations

import datetime as _dt
import json
import platform
import re
from pathlib import Path
from typing import Any

from meshfusion.atomic import atomic_write_text, is_writable_dir
from meshfusion.errors import UserError

SCHEMA_VERSION = 1
RUN_KIND = "meshfusion-run"
STAGE_NAMES = {1: "stage1", 2: "stage2", 3: "stage3"}
STATUSES = ("pending", "running", "done")
OWN_FILES = ("run.json", "log.txt", "mesh.glb", "mesh.obj", "mesh.ply", "preview.png", "report.html", "eval.json")
"""Top-level names a run owns (``--force`` removes these and the stage folders, nothing else)."""


def now_iso() -> str:
    return _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def slugify(prompt: str, max_len: int = 60) -> str:
    """``"A red cube!"`` -> ``"a-red-cube"`` (the default run folder name)."""
    slug = re.sub(r"[^a-z0-9]+", "-", prompt.lower()).strip("-")
    return slug[:max_len].rstrip("-") or "run"


def run_json_path(run_dir: Path) -> Path:
    return Path(run_dir) / "run.json"


def is_run(run_dir: Path) -> bool:
    return run_json_path(run_dir).is_file()


def read_run(run_dir: Path) -> dict[str, Any]:
    """Load and sanity-check ``run.json``; a folder that is not a run is a UserError."""
    run_dir = Path(run_dir)
    path = run_json_path(run_dir)
    if not run_dir.exists():
        raise UserError(f"{run_dir} does not exist")
    if not run_dir.is_dir():
        raise UserError(f"{run_dir} is a file, not a run folder")
    if not path.is_file():
        raise UserError(f"{run_dir} is not a meshfusion run (no run.json)")
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise UserError(f"{path} is unreadable ({type(e).__name__}); not a usable run") from None
    if not isinstance(data, dict) or data.get("kind") != RUN_KIND or "prompt" not in data or "stages" not in data:
        raise UserError(f"{path} is not a meshfusion run.json")
    return data


def write_run(run_dir: Path, data: dict[str, Any]) -> None:
    data["updated"] = now_iso()
    atomic_write_text(run_json_path(run_dir), json.dumps(data, indent=2, sort_keys=False) + "\n")


def empty_stage_record() -> dict[str, Any]:
    return {
        "status": "pending",
        "step": 0,
        "total_steps": None,
        "wall_time_s": 0.0,
        "peak_rss_mb": None,
        "input": None,
        "mesh": None,
        "started": None,
        "finished": None,
        "last_metrics": {},
        "error": None,
    }


def new_run_record(prompt: str, config: dict[str, Any], stages_requested: list[int], torch_version: str | None) -> dict[str, Any]:
    from meshfusion import __version__

    return {
        "schema": SCHEMA_VERSION,
        "kind": RUN_KIND,
        "prompt": prompt,
        "seed": config["seed"],
        "config": config,
        "stages_requested": list(stages_requested),
        "versions": {"meshfusion": __version__, "torch": torch_version, "python": platform.python_version()},
        "created": now_iso(),
        "updated": now_iso(),
        "final_mesh": None,
        "stages": {name: empty_stage_record() for name in STAGE_NAMES.values()},
    }


def stage_status(data: dict[str, Any], number: int) -> str:
    return data["stages"].get(STAGE_NAMES[number], {}).get("status", "pending")


def done_stages(data: dict[str, Any]) -> set[int]:
    return {n for n in STAGE_NAMES if stage_status(data, n) == "done"}


def check_out_dir(out: Path) -> None:
    """Refuse an ``--out`` that is a file, sits under a file, or is not writable; creates nothing."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out} is a file, not a folder")
    probe = out
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        raise UserError(f"--out {out}: {probe} is a file, not a folder")
    if not is_writable_dir(probe):
        raise UserError(f"--out {out}: cannot write in {probe} (permission denied or read-only)")


def remove_run_files(run_dir: Path) -> None:
    """Remove what a run owns in ``run_dir`` (``--force``); other files are left alone."""
    import shutil

    run_dir = Path(run_dir)
    for name in OWN_FILES:
        (run_dir / name).unlink(missing_ok=True)
    for name in STAGE_NAMES.values():
        if (run_dir / name).is_dir():
            shutil.rmtree(run_dir / name)


def stage_files(run_dir: Path, number: int) -> list[str]:
    folder = Path(run_dir) / STAGE_NAMES[number]
    if not folder.is_dir():
        return []
    return sorted(p.name for p in folder.iterdir() if not p.name.startswith("."))


METRICS_FILE = "metrics.json"  # per stage: [{"step": n, "loss": ..., ...}, ...], one entry per step


def load_metrics_history(stage_dir: Path, upto: int | None = None) -> list[dict]:
    """A stage's per-step metrics (empty if none); with `upto`, only the steps a resume keeps."""
    path = Path(stage_dir) / METRICS_FILE
    try:
        history = json.loads(path.read_text())
    except (OSError, ValueError):
        return []
    if not isinstance(history, list):
        return []
    return [h for h in history if isinstance(h, dict) and (upto is None or h.get("step", 0) <= upto)]
