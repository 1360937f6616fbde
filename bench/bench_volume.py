"""Benchmark: one volume render + backward of a VoxelField (stage 1's inner step, minus the prior).

Targets (issue 5, 2-core CPU): 64×64 with 64 samples per ray ≤ 60 ms, 32×32 ≤ 20 ms, peak memory ≤ 2 GB.
Fields: "start", the field a default stage-1 run starts from (a light blob, density 2, radius 0.5,
on the 17³ grid: the slowest case, every cell is occupied and no ray terminates early); "blob",
DreamFusion's opaque blob (density 10, radius 0.6) on the 33³ grid; and "sphere", a sharp sphere of
radius 0.5 on the 33³ grid (what a converged object looks like). Cameras as toyworld.md; the backward pass
propagates a random image-space gradient (what SDS hands back).

Columns: wall-clock median and minimum over the repeats, and the minimum process CPU time
(with one thread, the better estimate of an unloaded machine's wall time when other jobs share
the cores); "skipped" is the fraction of the pixels × samples whose density was never
interpolated in the differentiable pass, "shaded" the fraction whose albedo/normal was.

Usage: OMP_NUM_THREADS=1 nice -n 10 .venv/bin/python bench/bench_volume.py [--threads 1] [--repeats 10] [--naive]
"""

from __future__ import annotations

import argparse
import resource
import statistics
import time

import torch

from meshfusion.cameras import light_directions, sample_cameras
from meshfusion.config import Stage1Config
from meshfusion.fields.voxel_field import VoxelField, VoxelFieldConfig, sphere_density
from meshfusion.render.volume import density_tv_loss, entropy_loss, opacity_loss, orientation_loss, render


def make_field(kind: str, resolution: int) -> VoxelField:
    if kind == "start":
        default = Stage1Config()
        return VoxelField(VoxelFieldConfig(resolution=default.grid_res_start, blob_density=default.blob_density,
                                           blob_radius=default.blob_radius))
    field = VoxelField(VoxelFieldConfig(resolution=resolution))
    if kind == "sphere":
        field.set_density_(sphere_density(0.5, sigma_max=200.0, softness=0.01))
    return field


def step(field: VoxelField, cams, size: int, n_samples: int, gen: torch.Generator, shading: str, fast: bool) -> dict:
    field.zero_grad(set_to_none=True)
    out = render(
        field,
        cams,
        size,
        n_samples=n_samples,
        generator=gen,
        shading=shading,  # type: ignore[arg-type]
        light_dirs=light_directions(cams, gen),
        background=torch.rand(len(cams), generator=gen) * 0.75 + 0.25,
        with_normals=True,
        skip_empty=fast,
        early_stop=1e-4 if fast else 0.0,
        min_weight=1e-5 if fast else 0.0,
    )
    target_grad = torch.randn(out["image"].shape, generator=gen)
    loss = (out["image"] * target_grad).sum() / out["n_pixels"]
    loss = loss + 0.3 * opacity_loss(out["alpha"]) + 0.3 * entropy_loss(out["alpha"])
    loss = loss + 0.01 * orientation_loss(out) + 0.02 * density_tv_loss(field)
    loss.backward()
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--resolution", type=int, default=33)
    ap.add_argument("--naive", action="store_true", help="also time without occupancy skipping / early termination")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(f"threads={args.threads} grid={args.resolution}^3 (start: {Stage1Config().grid_res_start}^3) torch={torch.__version__}")
    print(f"{'field':7s} {'shading':10s} {'mode':5s} {'B':>2s} {'size':>4s} {'S':>3s} {'median ms':>9s} {'min ms':>7s} {'cpu ms':>7s} {'skipped':>7s} {'shaded':>7s}")
    modes = [True, False] if args.naive else [True]
    for kind in ("start", "blob", "sphere"):
        field = make_field(kind, args.resolution)
        for shading in ("albedo", "lambertian"):
            for fast in modes:
                for b in (1, 4):
                    for size in (32, 64):
                        gen = torch.Generator().manual_seed(0)
                        cams = sample_cameras(b, gen)
                        for _ in range(2):  # warm-up
                            step(field, cams, size, 64, gen, shading, fast)
                        times, cpu = [], []
                        for _ in range(args.repeats):
                            t0, c0 = time.perf_counter(), time.process_time()
                            out = step(field, cams, size, 64, gen, shading, fast)
                            times.append(time.perf_counter() - t0)
                            cpu.append(time.process_time() - c0)
                        print(
                            f"{kind:7s} {shading:10s} {'fast' if fast else 'naive':5s} {b:2d} {size:4d} {64:3d} "
                            f"{statistics.median(times) * 1e3:9.1f} {min(times) * 1e3:7.1f} {min(cpu) * 1e3:7.1f} "
                            f"{out['skipped_fraction']:7.2f} {out['samples_shaded'] / out['samples_total']:7.2f}"
                        )
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak resident memory of the whole process: {peak_mb:.0f} MB")


if __name__ == "__main__":
    main()
