"""Issue 3 item 6: every corpus case comes out watertight, manifold3d-valid, winding-consistent,
free of self-intersections, with the expected genus and components, within the error bound."""

from __future__ import annotations

import functools
import sys
from pathlib import Path

import pytest

from meshfusion.mesh.distance import hausdorff
from meshfusion.mesh.pipeline import clean_mesh
from meshfusion.mesh.quality import quality_report

sys.path.insert(0, str(Path(__file__).parent))
from mesh_corpus import CASE_NAMES, corpus  # noqa: E402

MAX_ERROR = 0.005


@functools.lru_cache(maxsize=1)
def _cases():
    return {c.name: c for c in corpus()}


@functools.lru_cache(maxsize=None)
def _cleaned(name):
    return clean_mesh(_cases()[name].mesh, max_error=MAX_ERROR)


NAMES = CASE_NAMES


@pytest.mark.parametrize("name", NAMES)
def test_corpus_case_is_repaired(name):
    case = _cases()[name]
    res = _cleaned(name)
    q = quality_report(res.mesh, n_samples=10000)
    assert q["watertight"], q
    assert q["winding_consistent"], q
    assert q["manifold3d"] == "NoError", q
    assert q["self_intersections"] == 0, q
    assert q["genus"] == case.genus, q
    assert q["components"] == case.components, q
    assert q["volume"] > 0  # outward normals
    if case.max_faces_out is not None:
        assert q["faces"] <= case.max_faces_out, q["faces"]
    assert q["faces"] < len(case.mesh.faces) or len(case.mesh.faces) <= 24


@pytest.mark.parametrize("name", NAMES)
def test_corpus_case_within_error_bound(name):
    case = _cases()[name]
    res = _cleaned(name)
    bound = MAX_ERROR * res.report["bbox_diagonal"]
    # the guarantee, re-measured on samples independent of the search's (5% sampling slack)
    assert hausdorff(res.mesh, res.cleaned, n=8000, seed=11) <= 1.05 * bound
    # and against the intended shape: the simplification's bound + how far the defect-free input
    # already is from that shape (+ an allowance where a big hole had to be guessed)
    base = case.defect_free if case.defect_free is not None else case.mesh
    allowed = (1.05 + case.fill_allowance) * bound + hausdorff(base, case.intended, n=4000, seed=3)
    assert hausdorff(res.mesh, case.intended, n=8000, seed=5) <= allowed


def test_cube_comes_out_with_tens_of_faces():
    res = _cleaned("dense_cube")
    assert len(res.mesh.faces) <= 40
    assert res.report["faces_cleaned"] == 3072


def test_floaters_and_holes_are_reported():
    assert _cleaned("floaters").report["floaters_removed"] == 5
    assert _cleaned("hole_200").report["holes_filled"] == 1
    assert _cleaned("flipped_5pct").report["faces_flipped"] > 0
    r = _cleaned("degenerate_duplicate").report
    # 50 same-winding copies go; 30 reversed copies cancel with their originals (60 faces, the
    # resulting holes are filled)
    assert r["degenerate_faces_removed"] == 40 and r["duplicate_faces_removed"] == 110
    assert r["holes_filled"] > 0
    assert _cleaned("boxes_sharing_edge").report["nonmanifold_edges_split"] == 1
    assert _cleaned("nonmanifold_vertex").report["vertices_split"] == 1
    assert _cleaned("overlapping_spheres").report["union_of_components"]
