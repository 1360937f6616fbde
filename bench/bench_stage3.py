"""Stage 3 benchmark: clean + simplify a 300k-face noisy marching-cubes mesh to 0.5% error.

Targets (issue 3): <= 2 s on 2 cores, peak memory <= 1 GB; side by side with a pymeshlab
pipeline doing the same job (stable-dreamfusion's clean_mesh + decimate_mesh: merge close
vertices, remove duplicate/null faces and small components, repair non-manifold edges and
vertices, quadric edge collapse to a face count). pymeshlab is given meshfusion's output face
count (it has no error-bounded mode), which favours its time. Both outputs are measured with the
same sample-based Hausdorff distance and the same manifold checks.

Each run happens in a fresh subprocess so peak RSS is its own (ru_maxrss); the baseline RSS of
the imports is printed too. Run: `OMP_NUM_THREADS=2 .venv/bin/python bench/bench_stage3.py`.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))


def make_inputs(folder: Path, res: int) -> list[Path]:
    """The noisy marching-cubes inputs: a bumpy sphere with floaters, and a bumpy torus."""
    import trimesh

    from mesh_corpus import marching_cubes_mesh, sphere_sdf, torus_sdf

    def blobby(p):
        s = sphere_sdf(p)
        for c in ((0.65, 0.1, 0.0), (-0.6, -0.5, 0.2), (0.1, 0.68, -0.3)):  # floaters
            s = np.minimum(s, np.linalg.norm(p - np.asarray(c), axis=-1) - 0.025)
        return s

    out = []
    for name, fn, half, r in (("sphere", blobby, 0.75, res), ("torus", lambda p: torus_sdf(p, 0.45, 0.2), 0.72, int(res * 1.08))):
        m = marching_cubes_mesh(fn, r, half=half, noise=0.006, jitter=0.0015, seed=1)
        path = folder / f"noisy_mc_{name}.ply"
        trimesh.Trimesh(m.vertices, m.faces, process=False).export(path)
        out.append(path)
    return out


def _rss_mb() -> float:
    """Peak resident memory of this process (VmHWM: reset at exec, unlike ru_maxrss)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024.0
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_meshfusion(inp: str, outp: str) -> dict:
    import trimesh

    from meshfusion.mesh import pipeline  # noqa: F401  (imports before the baseline)
    from meshfusion.mesh.pipeline import clean_mesh

    m = trimesh.load(inp, process=False)
    base = _rss_mb()
    t = time.perf_counter()
    res = clean_mesh(m, max_error=0.005)
    dt = time.perf_counter() - t
    res.mesh.export(outp)
    res.cleaned.export(outp + ".cleaned.ply")
    return {"seconds": dt, "peak_rss_mb": _rss_mb(), "baseline_rss_mb": base, "faces": len(res.mesh.faces),
            "steps": res.report["seconds"], "trials": len(res.report["search_trials"])}


def run_pymeshlab(inp: str, outp: str, target: int) -> dict:
    import pymeshlab as pml

    ms = pml.MeshSet()
    ms.load_new_mesh(inp)
    base = _rss_mb()
    t = time.perf_counter()
    # stable-dreamfusion nerf/utils clean_mesh(v_pct=1, min_f=64, min_d=20, repair=True, remesh=False)
    ms.meshing_remove_unreferenced_vertices()
    ms.meshing_merge_close_vertices(threshold=pml.PercentageValue(1))
    ms.meshing_remove_duplicate_faces()
    ms.meshing_remove_null_faces()
    ms.meshing_remove_connected_component_by_diameter(mincomponentdiag=pml.PercentageValue(20))
    ms.meshing_remove_connected_component_by_face_number(mincomponentsize=64)
    ms.meshing_repair_non_manifold_edges(method=0)
    ms.meshing_repair_non_manifold_vertices(vertdispratio=0)
    # decimate_mesh(target, optimalplacement=True)
    ms.meshing_decimation_quadric_edge_collapse(targetfacenum=int(target), optimalplacement=True)
    dt = time.perf_counter() - t
    ms.save_current_mesh(outp)
    return {"seconds": dt, "peak_rss_mb": _rss_mb(), "baseline_rss_mb": base, "faces": int(ms.current_mesh().face_number())}


def _child(argv):
    kind, inp, outp = argv[0], argv[1], argv[2]
    if kind == "meshfusion":
        r = run_meshfusion(inp, outp)
    else:
        r = run_pymeshlab(inp, outp, int(argv[3]))
    print("RESULT " + json.dumps(r))


def _spawn(*args) -> dict:
    env = dict(os.environ)
    env.setdefault("OMP_NUM_THREADS", "2")
    p = subprocess.run([sys.executable, __file__, "--child", *map(str, args)], capture_output=True, text=True, env=env)
    for line in p.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[7:])
    raise RuntimeError(f"child failed: {p.stderr[-2000:]}")


def _assess(path: str, reference: str) -> dict:
    import trimesh

    from meshfusion.mesh.quality import quality_report

    m = trimesh.load(path, process=False, force="mesh")
    ref = trimesh.load(reference, process=False, force="mesh")
    q = quality_report(m, reference=ref, n_samples=100000)
    return q


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, default=262, help="marching-cubes grid (262 -> ~300k faces)")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs per tool (the best is reported)")
    ap.add_argument("--no-pymeshlab", action="store_true")
    args = ap.parse_args()
    try:
        import pymeshlab  # noqa: F401

        have_pml = not args.no_pymeshlab
    except ImportError:
        have_pml = False
        print("pymeshlab is not installed: only meshfusion is measured (pip install pymeshlab)")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for inp in make_inputs(tmp, args.res):
            import trimesh

            n_in = len(trimesh.load(inp, process=False).faces)
            mf = min((_spawn("meshfusion", inp, tmp / "mf.ply") for _ in range(args.repeats)), key=lambda r: r["seconds"])
            # errors are measured against meshfusion's cleaned mesh (the input without its floaters,
            # which both pipelines remove), the same reference for both tools
            ref = str(tmp / "mf.ply.cleaned.ply")
            q = _assess(str(tmp / "mf.ply"), ref)
            rows.append(("meshfusion", inp.stem, n_in, mf, q))
            if have_pml:
                pm = min((_spawn("pymeshlab", inp, tmp / "pm.ply", mf["faces"]) for _ in range(args.repeats)), key=lambda r: r["seconds"])
                rows.append(("pymeshlab", inp.stem, n_in, pm, _assess(str(tmp / "pm.ply"), ref)))
    print()
    print(f"machine: {os.cpu_count()} CPU cores, OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', '2')}, best of {args.repeats}, "
          f"load average {os.getloadavg()[0]:.1f}; peak MB = peak RSS minus the RSS after imports and loading")
    hdr = f"{'tool':11s} {'input':18s} {'faces in':>9s} {'faces out':>9s} {'time s':>7s} {'peak MB':>8s} {'(+base)':>10s} {'Hausdorff':>10s} {'H/diag %':>8s} {'Chamfer':>9s} {'watertight':>10s} {'manifold3d':>10s} {'self-int':>8s} {'genus':>5s} {'comps':>5s}"
    print(hdr)
    print("-" * len(hdr))
    for tool, name, n_in, r, q in rows:
        print(f"{tool:11s} {name:18s} {n_in:9d} {r['faces']:9d} {r['seconds']:7.2f} {r['peak_rss_mb'] - r['baseline_rss_mb']:8.0f} {r['peak_rss_mb']:10.0f} "
              f"{q['hausdorff']:10.5f} {100 * q['hausdorff_relative']:8.3f} {q['chamfer_l1']:9.6f} {str(q['watertight']):>10s} {q['manifold3d']:>10s} "
              f"{q.get('self_intersections', -1):8d} {str(q['genus']):>5s} {q['components']:5d}")
    for tool, name, n_in, r, q in rows:
        if tool == "meshfusion":
            print(f"meshfusion {name}: steps {json.dumps({k: round(v, 3) for k, v in r['steps'].items()})}, {r['trials']} search trials")


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        _child(sys.argv[2:])
    else:
        main()
