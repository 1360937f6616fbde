"""DIR/report.html after a real (short) run: self-contained, and not blank in headless Chromium."""

import json
import re
import shutil
import subprocess

import numpy as np
import pytest
from prior_fixture import prior_env  # noqa: F401  (fixture)

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]


@pytest.fixture(scope="module")
def reported_run(tmp_path_factory, prior_env):
    from conftest import run_cli

    tmp = tmp_path_factory.mktemp("report")
    r = run_cli("run", "a red cube", "--stages", "1,3", "--out", "run", "--set", "stage1.steps=12",
                "--set", "stage1.grid_res_start=9", "--set", "stage1.grid_res=17", cwd=tmp, stages="", timeout=300, **prior_env)
    assert r.returncode == 0, r.stderr
    assert "report:" in r.stdout
    return tmp / "run"


def test_report_is_self_contained(reported_run):
    page = (reported_run / "report.html").read_text()
    assert page.count("data:image/png;base64,") >= 2  # the final preview and stage 1's
    assert "data:image/gif;base64," in page  # stage 1's turntable
    assert "<polyline" in page and "stage1 loss" in page  # a loss curve
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:|//)""", page)  # nothing fetched from outside
    assert "chamfer_l1" in page and "manifold3d" in page and "wall time s" in page
    ev = json.loads((reported_run / "eval.json").read_text())
    assert ev["accuracy"]["chamfer_l1"] > 0 and ev["capacity"]["final_stage"] == "stage3"


def test_runner_keeps_every_steps_metrics(reported_run):
    from meshfusion.run_folder import load_metrics_history

    history = load_metrics_history(reported_run / "stage1")
    assert [h["step"] for h in history] == list(range(1, 13))
    assert all(np.isfinite(h["loss"]) for h in history)
    assert [h["step"] for h in load_metrics_history(reported_run / "stage1", upto=5)] == [1, 2, 3, 4, 5]


def test_report_renders_in_headless_chromium(reported_run, tmp_path):
    from PIL import Image

    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    assert chromium, "this test needs Debian's chromium package (make test installs it: apt-get install chromium)"
    shot = tmp_path / "shot.png"
    subprocess.run([chromium, *CHROMIUM_FLAGS, f"--user-data-dir={tmp_path / 'profile'}", "--window-size=1000,1400",
                    f"--screenshot={shot}", (reported_run / "report.html").as_uri()], capture_output=True, timeout=120, check=True)
    img = np.asarray(Image.open(shot).convert("RGB")).astype(float)
    assert img.shape[0] >= 1000 and img.shape[1] >= 800
    # not blank: text, tables and the previews give many distinct colours and a spread of brightness
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 200
    assert img.std() > 20
    # the final preview was decoded and drawn: its background grey covers a large patch of the page
    preview = np.asarray(Image.open(reported_run / "preview.png").convert("RGB")).astype(float)
    grey = preview[2, 2]
    assert np.abs(grey - 250).max() > 30  # distinct from the page's own background
    assert (np.abs(img - grey).max(axis=2) < 4).sum() > 0.5 * 0.5 * preview.shape[0] * preview.shape[1]


def test_metrics_history_survives_a_failure_and_resume(in_process, tmp_path, monkeypatch):
    """A stage that dies after its step-5 checkpoint and is resumed has each step's metrics once, in order."""
    from meshfusion.run_folder import load_metrics_history

    monkeypatch.setenv("MESHFUSION_TEST_FAIL_AT", "stage1:8")
    code, _, _ = in_process("run", "a red cube", "--stages", "1", "--out", "run", "--set", "stage1.steps=12",
                            "--set", "stage1.checkpoint_every=5", "--set", "report=false")
    assert code == 1
    assert [h["step"] for h in load_metrics_history(tmp_path / "run" / "stage1")] == [1, 2, 3, 4, 5]
    monkeypatch.delenv("MESHFUSION_TEST_FAIL_AT")
    code, _, err = in_process("resume", "run")
    assert code == 0, err
    assert [h["step"] for h in load_metrics_history(tmp_path / "run" / "stage1")] == list(range(1, 13))
    assert not (tmp_path / "run" / "report.html").exists()  # the resumed run keeps its report=false
