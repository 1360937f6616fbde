"""DIR/report.html: one static, offline page per run (issue 7 item 4).

Everything is inside the file: the 4-view previews and turntables as base64 data URIs, the loss
curves as inline SVG drawn here from each stage's metrics.json (no plotting library, no scripts),
the timings from run.json and the scores of `meshfusion eval` (also written to DIR/eval.json).
"""

from __future__ import annotations

import base64
import html
import json
import math
import sys
from pathlib import Path

from meshfusion.atomic import atomic_write_text

CURVE_KEYS = ("loss", "sds", "alpha", "normal", "faces")  # the per-step metrics drawn, when a stage logs them


def write_run_report(run_dir: Path) -> Path:
    """Score the run, write DIR/eval.json and DIR/report.html; returns the report's path.

    A scoring failure does not lose the report: the page says what failed (and so does stderr).
    """
    from meshfusion.eval.run_eval import evaluate_run, finite_or_null

    run_dir = Path(run_dir)
    try:
        evaluation = evaluate_run(run_dir)
        atomic_write_text(run_dir / "eval.json", json.dumps(finite_or_null(evaluation), indent=2, default=str, allow_nan=False) + "\n")
    except Exception as e:  # noqa: BLE001  (the run itself succeeded; the report says what failed)
        evaluation = {"error": f"{type(e).__name__}: {e}".splitlines()[0]}
        print(f"warning: could not score {run_dir}: {evaluation['error']}", file=sys.stderr)
    path = run_dir / "report.html"
    atomic_write_text(path, render_report(run_dir, evaluation))
    return path


def _data_uri(path: Path) -> str | None:
    if not path.is_file():
        return None
    mime = {".png": "image/png", ".gif": "image/gif"}[path.suffix]
    return f"data:{mime};base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def _img(path: Path, alt: str, width: int | None = None) -> str:
    uri = _data_uri(path)
    if uri is None:
        return f'<p class="missing">({html.escape(alt)}: not written)</p>'
    w = f' width="{width}"' if width else ""
    return f'<img src="{uri}" alt="{html.escape(alt)}"{w}>'


def _fmt(v) -> str:
    if isinstance(v, float):
        return "n/a" if math.isnan(v) else (f"{v:.4g}" if abs(v) < 1e5 else f"{v:.3e}")
    if isinstance(v, dict):
        return ", ".join(f"{k} {_fmt(x)}" for k, x in v.items())
    return html.escape(str(v))


def _table(rows: dict, title: str) -> str:
    body = "".join(f"<tr><th>{html.escape(str(k))}</th><td>{_fmt(v)}</td></tr>" for k, v in rows.items())
    return f"<h3>{html.escape(title)}</h3><table>{body}</table>"


def svg_curve(steps: list[float], values: list[float], label: str, width: int = 320, height: int = 120) -> str:
    """A line chart of values against steps, as an inline SVG element (non-finite points skipped)."""
    pts = [(s, v) for s, v in zip(steps, values) if isinstance(v, (int, float)) and math.isfinite(v)]
    if len(pts) < 2:
        return ""
    x0, x1 = min(p[0] for p in pts), max(p[0] for p in pts)
    y0, y1 = min(p[1] for p in pts), max(p[1] for p in pts)
    pad = 28
    sx = (width - 2 * pad) / ((x1 - x0) or 1.0)
    sy = (height - 2 * pad) / ((y1 - y0) or 1.0)
    line = " ".join(f"{pad + (s - x0) * sx:.1f},{height - pad - (v - y0) * sy:.1f}" for s, v in pts)
    e = html.escape
    return (f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" role="img" aria-label="{e(label)}">'
            f'<rect x="0" y="0" width="{width}" height="{height}" fill="#fff" stroke="#ccc"/>'
            f'<polyline fill="none" stroke="#c0392b" stroke-width="1.5" points="{line}"/>'
            f'<text x="{pad}" y="14" font-size="11">{e(label)}</text>'
            f'<text x="2" y="{pad + 4}" font-size="9">{y1:.3g}</text><text x="2" y="{height - pad}" font-size="9">{y0:.3g}</text>'
            f'<text x="{pad}" y="{height - 8}" font-size="9">step {x0:g}</text>'
            f'<text x="{width - pad - 40}" y="{height - 8}" font-size="9">step {x1:g}</text></svg>')


def _stage_section(run_dir: Path, name: str, st: dict, evaluation: dict) -> str:
    from meshfusion.run_folder import load_metrics_history

    stage_dir = run_dir / name
    parts = [f"<h2>{html.escape(name)}</h2>"]
    facts = {"status": st.get("status"), "steps": f"{st.get('step')}/{st.get('total_steps')}", "wall time s": st.get("wall_time_s"),
             "peak memory MB (process)": st.get("peak_rss_mb"), "input": st.get("input") or "prompt"}
    acc = evaluation.get("stages", {}).get(name, {}).get("accuracy")
    if acc:
        facts |= {f"accuracy: {k}": v for k, v in acc.items()}
    parts.append(_table(facts, "timings"))
    stats = stage_dir / "stats.json"
    quality = stage_dir / "quality.json"
    for p, title in ((stats, "capacity and statistics"), (quality, "mesh quality")):
        if p.is_file():
            data = json.loads(p.read_text())
            parts.append(_table({k: v for k, v in data.items() if not isinstance(v, (list, dict))}, title))
    if (stage_dir / "preview.png").is_file() or (stage_dir / "turntable.gif").is_file():
        parts.append('<div class="row">' + _img(stage_dir / "preview.png", f"{name}: front, side, back, overhead", 640)
                     + _img(stage_dir / "turntable.gif", f"{name}: turntable", 160) + "</div>")
    history = load_metrics_history(stage_dir)
    if history:
        steps = [h["step"] for h in history]
        curves = [svg_curve(steps, [h.get(k, float("nan")) for h in history], f"{name} {k}") for k in CURVE_KEYS if any(k in h for h in history)]
        curves = [c for c in curves if c]
        if curves:
            parts.append("<h3>loss curves</h3><div class='row'>" + "".join(curves) + "</div>")
    return "<section>" + "".join(parts) + "</section>"


def render_report(run_dir: Path, evaluation: dict) -> str:
    run_dir = Path(run_dir)
    record = json.loads((run_dir / "run.json").read_text())
    e = html.escape
    head = {"prompt": record["prompt"], "seed": record["seed"], "stages run": ", ".join(n for n, s in record["stages"].items() if s["status"] == "done"),
            "created": record.get("created"), "updated": record.get("updated"), "prior": record["config"].get("prior"),
            "total wall time s": evaluation.get("total_wall_time_s"), "torch threads": record.get("torch_threads")}
    body = [f"<h1>meshfusion: {e(record['prompt'])}</h1>", _table(head, "run"),
            '<div class="row">' + _img(run_dir / "preview.png", "final mesh: front, side, back, overhead", 640) + "</div>"]
    if "error" in evaluation:
        body.append(f"<p class='error'>scoring failed: {e(evaluation['error'])}</p>")
    acc = evaluation.get("accuracy")
    if acc:
        body.append(_table({k: v for k, v in acc.items() if k not in ("prompt",)}, "accuracy against the toy world's ground truth"))
    if evaluation.get("quality"):
        body.append(_table(evaluation["quality"], "final mesh quality"))
    if evaluation.get("capacity"):
        body.append(_table(evaluation["capacity"], "capacity: what was modelled against what the scene needs"))
    for name, st in record["stages"].items():
        if st["status"] != "pending":
            body.append(_stage_section(run_dir, name, st, evaluation))
    style = ("body{font-family:sans-serif;margin:24px;color:#222;background:#fafafa}table{border-collapse:collapse;margin:6px 0 14px}"
             "th,td{border:1px solid #ccc;padding:3px 8px;text-align:left;font-size:13px}th{background:#eee}"
             ".row{display:flex;gap:12px;flex-wrap:wrap;align-items:flex-start}img{image-rendering:pixelated;border:1px solid #ccc}"
             "section{border-top:2px solid #888;margin-top:18px}.error{color:#b00}.missing{color:#888}")
    return (f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>meshfusion report: {e(record['prompt'])}</title>"
            f"<style>{style}</style></head><body>{''.join(body)}</body></html>\n")
