"""Error-bounded simplification (issue 3 item 2).

fast-simplification (quadric edge collapse, Garland & Heckbert 1997) takes a face count, not an
error. We search the face count: the fewest faces whose two-sided Hausdorff distance to the
cleaned mesh stays within `max_error_abs`. The search gallops down by a factor 4 from the
cleaned mesh, then bisects (in log face count) between the last passing and first failing
count. Each trial simplifies the last *passing* mesh (cascaded, so trials get cheaper), while
the error is always measured against the cleaned mesh, so the bound holds for the cascade too.

agg=3: issue 3 measured that the default agg=7 left creases over 60 degrees and agg~3 none.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import threading

import numpy as np

from meshfusion.mesh.distance import SurfaceQuery, sample_surface

AGG = 3.0


@dataclass
class ErrorProbe:
    """Two-sided Hausdorff estimate against a fixed reference mesh (the cleaned mesh).

    Reference -> candidate: the reference's vertices plus seeded area samples.
    Candidate -> reference: the candidate's vertices, edge midpoints and area samples.
    """

    vertices: np.ndarray  # [V, 3] reference
    faces: np.ndarray  # [F, 3]
    n_samples: int = 16000
    seed: int = 0
    query: SurfaceQuery = field(init=False)
    ref_points: np.ndarray = field(init=False)

    def __post_init__(self):
        self.query = SurfaceQuery(self.vertices, self.faces)
        used = np.zeros(len(self.vertices), dtype=bool)
        used[self.faces.ravel()] = True
        pts = self.vertices[used]
        if len(pts) > self.n_samples:  # a seeded subset of vertices keeps each trial cheap
            rng = np.random.default_rng(self.seed)
            pts = pts[rng.choice(len(pts), self.n_samples, replace=False)]
        self.ref_points = np.concatenate([pts, sample_surface(self.vertices, self.faces, self.n_samples // 2, self.seed)])

    def __call__(self, v: np.ndarray, f: np.ndarray, stop_above: float = np.inf) -> float:
        """Hausdorff estimate between (v, f) and the reference; may return early once > stop_above."""
        parts = [v, sample_surface(v, f, self.n_samples // 2, self.seed + 1)]
        if 3 * len(f) <= self.n_samples:  # coarse candidates: their edges are where errors peak
            parts.append(0.5 * (v[f] + v[f[:, [1, 2, 0]]]).reshape(-1, 3))
        cand_pts = np.concatenate(parts)
        if len(cand_pts) > 2 * self.n_samples:
            rng = np.random.default_rng(self.seed + 2)
            cand_pts = cand_pts[rng.choice(len(cand_pts), 2 * self.n_samples, replace=False)]
        # the two directions run on two threads: the k-d tree queries and numpy's big array
        # operations release the GIL (measured 1.35x on 2 cores). A thread per call (not a pool):
        # nothing outlives the call, so clean_mesh stays safe to call from threads and after fork.
        forward: dict = {}

        def reference_to_candidate():
            try:
                forward["d"] = SurfaceQuery(v, f).max_distance(self.ref_points, stop_above=stop_above)
            except BaseException as e:  # noqa: BLE001  (re-raised below, in the caller's thread)
                forward["error"] = e

        worker = threading.Thread(target=reference_to_candidate)
        worker.start()
        try:
            d_back = self.query.max_distance(cand_pts, stop_above=stop_above)
        finally:
            worker.join()
        if "error" in forward:
            raise forward["error"]
        return max(d_back, forward["d"])


def simplify_to_count(v: np.ndarray, f: np.ndarray, target: int, error_scale: float) -> tuple[np.ndarray, np.ndarray]:
    """fast-simplification to `target` faces. Its collapse threshold grows as 1e-9 (iter + 3)^agg
    in squared length units, so the mesh is scaled to make `error_scale` 0.005 units: then the
    schedule means the same for any mesh size or unit. Quadrics sum the planes of every merged
    face, so a big reduction can stall short of the target: the stalled mesh is then simplified
    further with the scale widened (x16), rather than again from the input (measured: the redo
    from the input doubled the time of a 300k-face mesh)."""
    import fast_simplification

    if target >= len(f):
        return v, f
    center = v.mean(axis=0)
    base = 0.005 / error_scale if error_scale > 0 else 1.0
    pv, pf = (v - center) * base, f.astype(np.int64)
    for widen in (1.0, 16.0, 256.0, 4096.0):
        pv, pf = fast_simplification.simplify((pv / widen).astype(np.float32), pf, target_count=int(target), agg=AGG)
        pv, pf = pv.astype(np.float64) * widen, pf.astype(np.int64)
        if len(pf) <= 1.2 * target + 4:
            break
    return pv / base + center, pf


@dataclass
class SearchResult:
    vertices: np.ndarray
    faces: np.ndarray
    error: float  # Hausdorff estimate vs the reference (absolute)
    trials: list[dict]
    passing: list[tuple[np.ndarray, np.ndarray, float]] = field(default_factory=list)  # fewest faces first


Mesh = tuple[np.ndarray, np.ndarray]


def error_bounded_simplify(
    v: np.ndarray,
    f: np.ndarray,
    max_error_abs: float,
    max_faces: int | None = None,
    is_valid: Callable[[np.ndarray, np.ndarray], bool] | None = None,
    probe: ErrorProbe | None = None,
    repair: Callable[[np.ndarray, np.ndarray], Mesh] | None = None,
    min_faces: int = 4,
    ratio_stop: float = 1.25,  # bisection stops at this hi/lo ratio: at most 25% more faces than needed
) -> SearchResult:
    """Fewest faces within max_error_abs (two-sided Hausdorff) of (v, f), capped at max_faces.

    repair(v, f) -> (v, f): applied to every simplified mesh (fast-simplification can leave
    non-manifold edges and vertices; the cleanup splits and closes them).
    is_valid(v, f) -> bool: an extra acceptance test (closed oriented manifold); a trial that
    fails it counts as too aggressive, so the search backs off to a milder target.
    `passing` lists every accepted trial, fewest faces first, for a final check by the caller.
    """
    probe = probe or ErrorProbe(v, f)
    n0 = len(f)
    trials: list[dict] = []
    passing: list[tuple[np.ndarray, np.ndarray, float]] = []
    best = (v, f, 0.0)  # the cleaned mesh itself: error 0, always valid
    cap = n0 if max_faces is None else min(n0, max_faces)

    def make(src, target, scale):
        sv, sf = simplify_to_count(src[0], src[1], target, scale)
        if repair is not None:
            sv, sf = repair(sv, sf)
        return sv, sf

    def trial(src, target):
        sv, sf = make(src, target, max_error_abs)
        err = probe(sv, sf, stop_above=max_error_abs)
        ok = err <= max_error_abs and (is_valid is None or is_valid(sv, sf))
        trials.append({"target": int(target), "faces": int(len(sf)), "error": err, "ok": bool(ok)})
        stalled = len(sf) > 1.5 * target
        if src[1] is not f and ((not ok and err <= max_error_abs) or (ok and stalled)):
            # invalid but not too coarse, or stuck short of the target, from a cascaded source:
            # retry from the cleaned mesh
            return trial((v, f), target)
        if ok:
            passing.append((sv, sf, err))
        return ok, (sv, sf, err)

    def result(b):
        passing.sort(key=lambda m: len(m[1]))
        return SearchResult(b[0], b[1], b[2], trials, passing + [(v, f, 0.0)])

    if cap < n0:  # the face cap binds first: that mesh is the starting point whatever its error
        sv, sf = make((v, f), cap, max(max_error_abs, 1e-12))
        err = probe(sv, sf)
        trials.append({"target": int(cap), "faces": int(len(sf)), "error": err, "ok": True})
        best = (sv, sf, err)
        passing.append(best)
        if err > max_error_abs:
            return result(best)
    if max_error_abs <= 0:
        return result(best)

    # gallop down
    hi = len(best[1])  # passing face count
    lo = None  # failing face count
    while True:
        # a big mesh first drops 64x (a noisy 300k-face surface is far finer than its error bound;
        # if that is too coarse, the bisection runs from the cleaned mesh)
        target = max(min_faces, hi // (64 if hi > 50000 and not trials else 4))
        if target >= hi:
            break
        ok, res = trial(best, target)
        if ok:
            best, hi = res, len(res[1])
            if len(res[1]) > target * 1.5:  # the simplifier can go no further
                break
        else:
            lo = target
            break
    # bisect in log face count between lo (fail) and hi (pass)
    while lo is not None and hi / lo > ratio_stop:
        target = int(round(np.sqrt(hi * lo)))
        if target >= hi or target <= lo:
            break
        ok, res = trial(best, target)
        if ok and len(res[1]) < hi:
            best, hi = res, len(res[1])
        else:  # too coarse, invalid, or the simplifier stalled at no fewer faces than hi
            lo = target
    return result(best)
