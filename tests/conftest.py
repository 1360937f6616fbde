"""Shared test helpers: run the CLI in-process or as a child process, snapshot a folder tree."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

TESTS_DIR = Path(__file__).resolve().parent
REPO = TESTS_DIR.parent
if str(TESTS_DIR) not in sys.path:
    sys.path.insert(0, str(TESTS_DIR))  # makes tests/doubles importable as `doubles`

DOUBLES = "1=doubles.stage1_double,2=doubles.stage2_double,3=doubles.stage3_double"
"""Test-only stage table for MESHFUSION_TEST_STAGE_MODULES: every stage is a test double."""


def child_env(stages: str = DOUBLES, **extra: str) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(TESTS_DIR), str(REPO)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    env["MESHFUSION_TEST_STAGE_MODULES"] = stages
    env["OMP_NUM_THREADS"] = "1"  # determinism is promised for a fixed thread count
    env["MKL_NUM_THREADS"] = "1"
    env.update(extra)
    return env


def cli_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "meshfusion", *args]


def run_cli(*args: str, cwd: Path, stages: str = DOUBLES, timeout: float = 120, **extra: str) -> subprocess.CompletedProcess:
    """``meshfusion ARGS`` in a child process."""
    return subprocess.run(cli_cmd(*args), cwd=cwd, env=child_env(stages, **extra), capture_output=True, text=True, timeout=timeout)


def snapshot(root: Path) -> dict[str, tuple]:
    """Every path under ``root`` with its kind, size and mtime: equal snapshots mean nothing changed."""
    out: dict[str, tuple] = {}
    for path in sorted(Path(root).rglob("*")):
        st = path.lstat()
        out[str(path.relative_to(root))] = (path.is_dir(), st.st_size, st.st_mtime_ns)
    return out


@pytest.fixture
def in_process(monkeypatch, tmp_path, capsys):
    """Call ``meshfusion.cli.main(argv)`` inside this process with the test-double stages, cwd = tmp_path.

    Returns a function argv -> (exit code, stdout, stderr).
    """
    from meshfusion import cli

    monkeypatch.setenv("MESHFUSION_TEST_STAGE_MODULES", DOUBLES)
    monkeypatch.chdir(tmp_path)

    def call(*argv: str) -> tuple[int, str, str]:
        capsys.readouterr()
        code = cli.main(list(argv))
        captured = capsys.readouterr()
        return code, captured.out, captured.err

    return call
