"""Benchmark of meshfusion.render.soft_rasterizer: forward + backward time against faces and resolution.

Run: ``OMP_NUM_THREADS=2 .venv/bin/python bench/bench_rasterizer.py [--quick] [--out DIR]``.
The mesh is a UV sphere (radius 0.5, the toy world's) with about the requested
number of faces, seen by one toy-world camera at distance 2.3 (it covers ~28% of the image).
Times: the fastest repeat, wall clock and process CPU time (see ``time_step``); the chart shows
CPU time, which a loaded shared machine inflates far less than the wall clock.
Writes ``DIR/bench_rasterizer.md`` (table) and ``DIR/bench_rasterizer.png`` (chart, if
matplotlib is importable).
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from meshfusion.cameras import Cameras  # noqa: E402
from meshfusion.render.soft_rasterizer import SoftRasterSettings, soft_rasterize  # noqa: E402


def uv_sphere(target_faces: int, radius: float = 0.5) -> tuple[torch.Tensor, torch.Tensor]:
    """A closed UV sphere with about ``target_faces`` triangles, wound counter-clockwise outward.

    ``n`` latitude bands and ``2n`` longitudes: two pole fans and ``n - 2`` bands of quads give
    ``4 n (n - 1)`` faces.
    """
    n = max(3, int(round(0.5 * (1 + np.sqrt(1 + target_faces)))))
    m = 2 * n
    theta = np.pi * np.arange(1, n) / n  # ring polar angles, [n - 1]
    phi = 2 * np.pi * np.arange(m) / m
    ring = np.stack([np.sin(theta)[:, None] * np.cos(phi), np.cos(theta)[:, None].repeat(m, 1),
                     np.sin(theta)[:, None] * np.sin(phi)], -1).reshape(-1, 3)  # y up
    verts = np.concatenate([[[0, 1, 0]], ring, [[0, -1, 0]]]) * radius
    idx = lambda r, c: 1 + r * m + (c % m)  # noqa: E731
    faces = [[0, idx(0, c + 1), idx(0, c)] for c in range(m)]
    for r in range(n - 2):
        for c in range(m):
            a, b, cc, d = idx(r, c), idx(r, c + 1), idx(r + 1, c + 1), idx(r + 1, c)
            faces += [[a, b, cc], [a, cc, d]]
    south = len(verts) - 1
    faces += [[south, idx(n - 2, c), idx(n - 2, c + 1)] for c in range(m)]
    return torch.tensor(verts, dtype=torch.float32), torch.tensor(faces, dtype=torch.int64)


def time_step(v, f, size: int, cull: bool, repeats: int) -> dict[str, float]:
    """Forward and backward milliseconds of the fastest repeat, wall clock and CPU time.

    On a shared machine the wall clock of a busy 2-core box can be inflated tens of times; the
    process CPU time (all threads) is what the work costs. With one torch thread, CPU time is the
    uncontended wall time; with two it is about twice the ideal wall time.
    """
    cams = Cameras.from_lists([30.0], [20.0], [2.3])
    settings = SoftRasterSettings(image_size=size, cull_backfaces=cull)
    col = torch.rand(v.shape[0], 3)
    verts = v.clone().requires_grad_(True)
    rows = []
    for i in range(repeats + 1):
        t0, c0 = time.perf_counter(), time.process_time()
        out = soft_rasterize(verts, f, col, cams, settings, background=0.5)
        t1, c1 = time.perf_counter(), time.process_time()
        (out.image.mean() + out.mask.mean()).backward()
        t2, c2 = time.perf_counter(), time.process_time()
        verts.grad = None
        if i >= 1:  # the first call warms up
            rows.append({"fwd": (t1 - t0) * 1e3, "bwd": (t2 - t1) * 1e3, "cpu_fwd": (c1 - c0) * 1e3, "cpu_bwd": (c2 - c1) * 1e3})
    best_wall = min(rows, key=lambda r: r["fwd"] + r["bwd"])
    best_cpu = min(rows, key=lambda r: r["cpu_fwd"] + r["cpu_bwd"])
    return {"fwd": best_wall["fwd"], "bwd": best_wall["bwd"], "cpu_fwd": best_cpu["cpu_fwd"], "cpu_bwd": best_cpu["cpu_bwd"],
            "median": statistics.median([r["fwd"] + r["bwd"] for r in rows])}


def calibration_ms() -> float:
    """Fastest of 30 ``torch.exp`` over 1M float32: ~0.3-0.6 ms on one idle modern core.

    Printed with the table so that a number taken on a loaded machine can be judged.
    """
    x = torch.rand(1_000_000)
    best = math.inf
    for _ in range(30):
        t0 = time.perf_counter()
        torch.exp(x)
        best = min(best, time.perf_counter() - t0)
    return best * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer sizes and repeats")
    ap.add_argument("--out", default="bench_out", help="output folder")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(0)
    threads = torch.get_num_threads()
    face_counts = [1_000, 5_000, 20_000, 100_000] if args.quick else [1_000, 2_000, 5_000, 10_000, 20_000, 50_000, 100_000]
    sizes = [32, 64, 128, 256]
    repeats = 5 if args.quick else 11

    load = os.getloadavg()[0]
    lines = [f"# Soft rasterizer: forward + backward ms, fastest of {repeats}: wall (fwd+bwd) · process CPU time", "",
             f"torch threads = {threads}, {os.cpu_count()} CPUs, load average at start {load:.1f}; "
             "UV sphere r = 0.5 at distance 2.3, sigma = 1e-4, gamma = 1e-4, one view.",
             f"Calibration: torch.exp over 1M float32 takes {calibration_ms():.2f} ms (fastest of 30).", ""]
    results = {}
    for cull in (False, True):
        lines += [f"## cull_backfaces = {cull}", "", "| faces | " + " | ".join(f"{s}²" for s in sizes) + " |",
                  "|---|" + "---|" * len(sizes)]
        for n in face_counts:
            v, f = uv_sphere(n)
            row = []
            for size in sizes:
                r = time_step(v, f, size, cull, repeats)
                results[(cull, f.shape[0], size)] = r
                row.append(f"{r['fwd'] + r['bwd']:.1f} ({r['fwd']:.1f}+{r['bwd']:.1f}) · cpu {r['cpu_fwd'] + r['cpu_bwd']:.1f}")
                print(f"cull={cull} faces={f.shape[0]} size={size}: " + ", ".join(f"{k} {x:.1f}" for k, x in r.items()), flush=True)
            lines.append(f"| {f.shape[0]} | " + " | ".join(row) + " |")
        lines.append("")
    (out / "bench_rasterizer.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))

    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib not installed: no chart")
        return
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for ax, cull in zip(axes, (False, True)):
        for size in sizes:
            keys = sorted(k for k in results if k[0] == cull and k[2] == size)
            ax.plot([k[1] for k in keys], [results[k]["cpu_fwd"] + results[k]["cpu_bwd"] for k in keys], marker="o", label=f"{size}×{size}")
        ax.axhline(30, color="grey", ls="--", lw=1, label="30 ms target (20k, 64²)")
        ax.axvline(20_000, color="grey", ls=":", lw=1)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("faces")
        ax.set_title(f"cull_backfaces={cull}")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel(f"forward + backward, CPU ms (fastest of {repeats}, {threads} threads)")
    axes[1].legend()
    fig.suptitle("meshfusion soft rasterizer (pure torch, CPU)")
    fig.tight_layout()
    fig.savefig(out / "bench_rasterizer.png", dpi=110)
    print(f"wrote {out / 'bench_rasterizer.png'}")


if __name__ == "__main__":
    main()
