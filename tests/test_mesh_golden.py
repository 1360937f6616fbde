"""Golden quality reports (issue 3 item 6): fixed inputs, compared with tolerances.

Regenerate after an intended change: `.venv/bin/python tests/test_mesh_golden.py --write`.
"""

from __future__ import annotations

import functools
import json
import sys
from pathlib import Path

import pytest

from meshfusion.mesh.pipeline import clean_mesh
from meshfusion.mesh.quality import quality_report

sys.path.insert(0, str(Path(__file__).parent))
from mesh_corpus import corpus  # noqa: E402

GOLDEN = Path(__file__).parent / "golden"
CASES = ["hole_40", "noisy_mc_torus", "dense_cube", "boxes_sharing_edge"]
EXACT = ("watertight", "winding_consistent", "manifold3d", "genus", "components", "self_intersections")


@functools.lru_cache(maxsize=1)
def _corpus() -> dict:
    return {c.name: c for c in corpus()}


def _report(name: str) -> dict:
    case = _corpus()[name]
    res = clean_mesh(case.mesh, max_error=0.005)
    q = quality_report(res.mesh, reference=res.cleaned, n_samples=10000)
    q["hausdorff_bound_relative"] = 0.005
    return q


@pytest.mark.parametrize("name", CASES)
def test_golden_quality_report(name):
    gold = json.loads((GOLDEN / f"{name}.json").read_text())
    q = _report(name)
    for k in EXACT:
        assert q[k] == gold[k], k
    # counts and measures move a little across platforms / library versions
    assert abs(q["faces"] - gold["faces"]) <= max(4, 0.15 * gold["faces"])
    assert abs(q["min_angle_deg"] - gold["min_angle_deg"]) <= 5.0
    assert abs(q["mean_min_angle_deg"] - gold["mean_min_angle_deg"]) <= 3.0
    assert q["aspect_ratio"]["p50"] <= 1.25 * gold["aspect_ratio"]["p50"] + 0.05
    assert q["hausdorff_relative"] <= 1.05 * q["hausdorff_bound_relative"]
    assert abs(q["hausdorff_relative"] - gold["hausdorff_relative"]) <= 0.4 * gold["hausdorff_relative"] + 1e-6
    assert abs(q["chamfer_l1_relative"] - gold["chamfer_l1_relative"]) <= 0.4 * gold["chamfer_l1_relative"] + 1e-6
    assert abs(q["volume"] - gold["volume"]) <= 0.01 * abs(gold["volume"])


if __name__ == "__main__" and "--write" in sys.argv:
    GOLDEN.mkdir(exist_ok=True)
    for name in CASES:
        (GOLDEN / f"{name}.json").write_text(json.dumps(_report(name), indent=2, sort_keys=True) + "\n")
        print("wrote", GOLDEN / f"{name}.json")
