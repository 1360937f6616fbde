"""Regular (Kuhn) against adaptive (fTetWild) tet grids: accuracy against tet count and build time.

Run: ``OMP_NUM_THREADS=2 .venv/bin/python bench/bench_tetgrid.py [--quick] [--out DIR]``.
For the toy world's sphere and torus, every grid gets the shape's exact SDF on its vertices and
marching tetrahedra extracts the surface; accuracy is the mean distance from the extracted
surface to the true one (exact |SDF| at dense samples; see ``surface_error``). This is the representational
accuracy DMTet starts from. Writes ``DIR/bench_tetgrid.md`` and ``DIR/bench_tetgrid.png``, and
prints, for each adaptive grid, the regular grid's tet count at the same accuracy (log-log
interpolation) and the ratio (stage-2 target: ≥ 3×).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from meshfusion.geometry.marching_tets import marching_tets  # noqa: E402
from meshfusion.geometry.tetgrid import TetGrid, adaptive_tet_grid, regular_tet_grid  # noqa: E402


def sphere_sdf(p: np.ndarray) -> np.ndarray:
    return np.linalg.norm(p, axis=-1) - 0.5


def torus_sdf(p: np.ndarray) -> np.ndarray:  # toy world: R = 0.35, r = 0.15, axis along z
    q = np.sqrt(p[..., 0] ** 2 + p[..., 1] ** 2) - 0.35
    return np.sqrt(q**2 + p[..., 2] ** 2) - 0.15


def shape_mesh(name: str):
    import trimesh

    if name == "sphere":
        return trimesh.creation.icosphere(subdivisions=6, radius=0.5)
    return trimesh.creation.torus(major_radius=0.35, minor_radius=0.15, major_sections=256, minor_sections=128)


SHAPES = {"sphere": (sphere_sdf, 0.5 + 0.1), "torus": (torus_sdf, 0.5 + 0.1)}


def surface_error(mesh_v: np.ndarray, mesh_f: np.ndarray, sdf_fn, n: int = 200_000) -> tuple[float, float]:
    """Mean and max distance from the extracted mesh to the true surface: ``|sdf|`` (exact for the
    sphere's and torus' SDFs) at ``n`` area-uniform samples of the mesh, plus its vertices.

    (A sampled two-sided Chamfer bottoms out at its own sampling noise, ~0.5·sqrt(area / n),
    long before the grids differ, so it cannot compare them.)
    """
    import trimesh

    pts = trimesh.Trimesh(mesh_v, mesh_f, process=False).sample(n, seed=0)
    err = np.abs(sdf_fn(np.concatenate([pts, mesh_v.astype(np.float64)])))
    return float(err.mean()), float(err.max())


def evaluate(grid: TetGrid, sdf_fn) -> tuple[float, float, int]:
    t = torch.from_numpy
    sdf = t(sdf_fn(grid.vertices.astype(np.float64)).astype(np.float32))
    mv, faces = marching_tets(t(grid.vertices), sdf, t(grid.tets), t(grid.edges), t(grid.tet_edges))
    mean, worst = surface_error(mv.numpy(), faces.numpy(), sdf_fn)
    return mean, worst, int(faces.shape[0])


def interp_regular_tets(reg: list[tuple[int, float]], err: float) -> float:
    """Tets a regular grid needs for Chamfer ``err`` (log-log interpolation of the measured curve)."""
    tets = np.log([r[0] for r in reg])
    errs = np.log([r[1] for r in reg])
    order = np.argsort(errs)
    return float(np.exp(np.interp(np.log(err), errs[order], tets[order])))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default="bench_out")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    res_list = [12, 24, 48] if args.quick else [12, 16, 24, 32, 48, 64]
    fine_list = [0.08, 0.04] if args.quick else [0.08, 0.05, 0.035, 0.025]
    lines = ["# Regular (Kuhn) vs adaptive (fTetWild) tet grids", "",
             "Accuracy: mean / max distance (exact |SDF|) from marching tets on the exact SDF to the true surface.", ""]
    curves: dict = {}
    for name, (sdf_fn, half) in SHAPES.items():
        truth = shape_mesh(name)  # input surface of the adaptive grid's sizing field
        lo, hi = (-half,) * 3, (half,) * 3
        lines += [f"## {name} (box ±{half})", "", "| grid | parameter | tets | vertices | build s | faces | mean error | max error |",
                  "|---|---|---|---|---|---|---|---|"]
        reg, ada = [], []
        for res in res_list:
            t0 = time.perf_counter()
            g = regular_tet_grid(res, lo, hi)
            build = time.perf_counter() - t0
            err, worst, nf = evaluate(g, sdf_fn)
            reg.append((g.num_tets, err, build))
            lines.append(f"| regular | res {res} | {g.num_tets} | {g.num_vertices} | {build:.2f} | {nf} | {err:.5f} | {worst:.5f} |")
            print(lines[-1], flush=True)
        for fine in fine_list:
            t0 = time.perf_counter()
            g = adaptive_tet_grid(np.asarray(truth.vertices), np.asarray(truth.faces), lo, hi, fine_edge=fine, coarse_edge=0.25)
            build = time.perf_counter() - t0
            err, worst, nf = evaluate(g, sdf_fn)
            ada.append((g.num_tets, err, build))
            lines.append(f"| adaptive | fine {fine} | {g.num_tets} | {g.num_vertices} | {build:.2f} | {nf} | {err:.5f} | {worst:.5f} |")
            print(lines[-1], flush=True)
        lines += ["", "| adaptive fine edge | adaptive tets | regular tets at the same mean error | ratio |", "|---|---|---|---|"]
        for fine, (n, err, _) in zip(fine_list, ada):
            need = interp_regular_tets(reg, err)
            inside = min(r[1] for r in reg) <= err <= max(r[1] for r in reg)
            lines.append(f"| {fine} | {n} | {need:.0f}{'' if inside else ' (extrapolated)'} | {need / n:.1f}× |")
        lines.append("")
        curves[name] = (reg, ada)
    text = "\n".join(lines) + "\n"
    (out / "bench_tetgrid.md").write_text(text)
    print(text)
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib not installed: no chart")
        return
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for name, (reg, ada) in curves.items():
        for rows, kind, m in ((reg, "regular", "o-"), (ada, "adaptive", "s--")):
            axes[0].plot([r[0] for r in rows], [r[1] for r in rows], m, label=f"{name} {kind}")
            axes[1].plot([r[2] for r in rows], [r[1] for r in rows], m, label=f"{name} {kind}")
    for ax, xl in zip(axes, ("tets", "build time, s")):
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(xl)
        ax.set_ylabel("mean distance to the true surface")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("DMTet grids: accuracy of marching tets on the exact SDF")
    fig.tight_layout()
    fig.savefig(out / "bench_tetgrid.png", dpi=110)
    print(f"wrote {out / 'bench_tetgrid.png'}")


if __name__ == "__main__":
    main()
