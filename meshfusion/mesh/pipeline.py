"""clean_mesh: cleanup -> manifold3d round trip -> error-bounded simplification -> colours.

The output is guaranteed (or the call raises MeshInputError) to be watertight, an oriented
2-manifold that manifold3d accepts, with no self-intersecting triangle pairs: the final mesh
is the manifold3d round trip of the accepted simplification, and a trial simplification that
breaks any of this counts as too aggressive (the search backs off).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from meshfusion.mesh import repair
from meshfusion.mesh.distance import SurfaceQuery, face_areas
from meshfusion.mesh.intersect import self_intersecting_pairs
from meshfusion.mesh.io import MeshInputError
from meshfusion.mesh.simplify import ErrorProbe, error_bounded_simplify


SEARCH_SAFETY = 0.85
REFIT_SHARES = (1.0, 0.5, 0.25)  # the parts of the refit's move tried in turn until one is within the bounds
REFIT_UNDO_ROUNDS = 4  # rounds of putting back the corners of faces that the refit made cross others


@dataclass(frozen=True)
class PlanarSettings:
    """Flattening of planar regions before simplification (meshfusion.mesh.planar); lengths are
    fractions of the mesh's bounding-box diagonal."""

    max_angle_deg: float = 20.0
    min_area_fraction: float = 0.05
    max_deviation: float = 0.012
    max_move: float = 0.05
    absorb_angle_deg: float = 45.0
    absorb_distance: float = 0.02
    settle_soft_rims: bool = True  # soft-rimmed flat sides go to their inward 5% quantile (planar.settle_soft_rimmed_planes)
    polyhedron: bool = True  # where four or more flat sides close a convex polyhedron near the mesh, it is the result
    # The polyhedron's own search for flat sides lets them bow out 2.5 times as far (3% of the
    # diagonal): what it gives is kept only within the error bound of the mesh, and a pyramid's
    # sides, which SDS leaves a little convex, pass it (docs/stage3_flatten.md: 2.5% from the
    # twenty-third session, 3% since the thirty-third).
    polyhedron_max_deviation: float = 0.03
    # Flat sides within this angle of level are made level (planar.level_planes; 0: none). On the
    # thirty-sixth session's 42 stage-2 meshes (stage 2 at guidance 3) it lowered Chamfer-L1 on 17
    # by 0.0001–0.0006 and raised it on none by more than 0.0001 (docs/stage3_flatten.md).
    level_within_deg: float = 5.0


# The polyhedron's mean-distance bound is max_error, but never under 1% of the diagonal: SDS leaves a
# box's sides further than that from their planes on average, so a tighter simplification bound
# (the quality preset's 0.3%) refused every box and its cube kept 712 faces (docs/stage3_flatten.md).
POLYHEDRON_MIN_ERROR = 0.01
# Corners of the polyhedron closer than this fraction of the diagonal are first tried merged into
# one: four planes of a pyramid's sides seldom meet at one point, and at the error bound's 1% the
# apex could stay a short ridge (1.2% of the diagonal on the thirty-fifth session's yellow pyramid).
# The merged polyhedron is kept only where it is within the same bounds of the mesh.
POLYHEDRON_CORNER_MERGE = 0.03
POLYHEDRON_SAMPLES = 20000  # surface samples per direction when a polyhedron is measured against the dense mesh
SHORT_EDGE = 1e-4  # edges of the flattened mesh shorter than this fraction of the diagonal are collapsed
# Colour boundaries (meshfusion.mesh.colour_fit): faces whose fitted colour misses the cleaned mesh's
# by more than COLOUR_TOL on average, where that colour spans at least COLOUR_CONTRAST (colours in
# [0, 1]), are split, down to edges of COLOUR_MIN_EDGE of the diagonal, in up to COLOUR_ROUNDS
# rounds, adding at most as many faces as the mesh had or COLOUR_MIN_EXTRA, whichever is more (and
# never going over max_faces). On the eighteenth session's meshes (docs/stage3_colour.md) the two
# conditions together split the marked cubes' red rims and left plain objects within 16 faces.
COLOUR_TOL = 0.05
COLOUR_CONTRAST = 0.3
COLOUR_MIN_EDGE = 0.02
COLOUR_ROUNDS = 6
COLOUR_MIN_EXTRA = 256


def planar_settings(flatten: bool, max_angle_deg: float, max_move: float, polyhedron: bool) -> PlanarSettings | None:
    """The PlanarSettings of stage 3's config keys (flatten_planes, planar_angle_deg, planar_max_move,
    polyhedron_from_planes)."""
    return PlanarSettings(max_angle_deg=max_angle_deg, max_move=max_move, polyhedron=polyhedron) if flatten else None


@dataclass
class CleanResult:
    mesh: "trimesh.Trimesh"  # noqa: F821  final: cleaned and simplified
    report: dict = field(default_factory=dict)  # what each step did, timings, achieved error
    cleaned: "trimesh.Trimesh | None" = None  # noqa: F821  the mesh before simplification


def _vertex_colors(mesh) -> np.ndarray | None:
    """[V, 4] uint8 vertex colours, or None when the mesh carries no colour."""
    vis = getattr(mesh, "visual", None)
    if vis is None or vis.kind is None:
        return None
    try:
        if vis.kind == "texture":
            vis = vis.to_color()
        c = np.asarray(vis.vertex_colors)
    except Exception:  # noqa: BLE001 - a broken visual is dropped, the geometry is what matters
        return None
    if c.shape != (len(mesh.vertices), 4):
        return None
    return c.astype(np.uint8)


def _from_manifold(man) -> tuple[np.ndarray, np.ndarray]:
    m = man.to_mesh64()
    return np.asarray(m.vert_properties, dtype=np.float64)[:, :3], np.asarray(m.tri_verts, dtype=np.int64)


def is_closed_oriented_manifold(v: np.ndarray, f: np.ndarray) -> bool:
    """Every edge used by exactly two faces in opposite directions, every vertex one fan."""
    if len(f) == 0:
        return False
    e = repair.group_edges(f, len(v))
    if not (e.count == 2).all():
        return False
    h1 = e.order[e.start]
    h2 = e.order[e.start + 1]
    if (e.u[h1] == e.u[h2]).any():
        return False
    # one fan per vertex <=> Euler characteristic per vertex star; check via the corner split
    _, f2, _, _, n_new, _, _ = repair.split_nonmanifold(v, f, None)
    return n_new == 0


def manifold_round_trip(v: np.ndarray, f: np.ndarray, union: bool) -> tuple[np.ndarray, np.ndarray, str]:
    """manifold3d validation (+ union of the components when they may overlap)."""
    import manifold3d as m3

    from meshfusion.mesh.manifold import status_name, to_manifold

    man, status = to_manifold(v, f)
    if man is None:
        return v, f, status
    if union:
        parts = man.decompose()
        if len(parts) > 1:
            man = m3.Manifold.batch_boolean(parts, m3.OpType.Add)
    if man.is_empty():
        return v, f, "Empty"
    nv, nf = _from_manifold(man)
    return nv, nf, status_name(man)


def _boxes_overlap(v, f, label, n_comp) -> bool:
    if n_comp < 2:
        return False
    lo = np.full((n_comp, 3), np.inf)
    hi = np.full((n_comp, 3), -np.inf)
    fl = np.repeat(label, 3)
    np.minimum.at(lo, fl, v[f.ravel()])
    np.maximum.at(hi, fl, v[f.ravel()])
    ov = np.all((lo[:, None] <= hi[None]) & (lo[None] <= hi[:, None]), axis=2)
    np.fill_diagonal(ov, False)
    return bool(ov.any())


def cleanup(v, f, colors, min_component_fraction: float, report: dict):
    """Issue 3 item 1 up to (not including) the manifold3d step. Returns (v, f, colors)."""
    diag = float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))
    if diag <= 0:
        raise MeshInputError("mesh has zero extent (all vertices coincide)")
    n_in = len(f)
    v, f, colors = repair.merge_vertices(v, f, colors, tol=diag * 2.0**-21)
    f, n_deg, n_dup = repair.drop_degenerate_and_duplicate_faces(f)
    v, f, colors = repair.compact(v, f, colors)
    if len(f) == 0:
        raise MeshInputError("mesh has no non-degenerate faces")
    v, f, colors, n_nm_edges, n_split, pairs, same_dir = repair.split_nonmanifold(v, f, colors)
    f, n_flipped = repair.fix_winding(f, pairs, same_dir)
    n_comp, label = repair.face_components(len(f), pairs)
    area = np.bincount(label, weights=face_areas(v, f), minlength=n_comp)
    keep_comp = area >= min_component_fraction * area.max()
    n_floaters = int((~keep_comp).sum())
    if n_floaters:
        keep = keep_comp[label]
        f = f[keep]
        v, f, colors = repair.compact(v, f, colors)
    v, f, colors, n_holes, n_patch = repair.fill_holes(v, f, colors)
    # components again (patches joined nothing new, but floaters went) and outward orientation
    e = repair.group_edges(f, len(v))
    two = e.start[e.count == 2]
    n_comp, label = repair.face_components(len(f), np.stack([e.order[two] // 3, e.order[two + 1] // 3], axis=1))
    # closed oriented manifold: every edge twice, in opposite directions (vertex fans were made
    # single by the split, and hole patches only add fans of their own)
    closed = bool((e.count == 2).all()) and not (e.u[e.order[two]] == e.u[e.order[two + 1]]).any()
    vol = repair.signed_volumes(v, f, label, n_comp)
    inward = vol < 0
    if inward.any():
        fl = inward[label]
        f = f.copy()
        f[fl] = f[fl][:, ::-1]
    report.update(
        faces_in=n_in,
        degenerate_faces_removed=n_deg,
        duplicate_faces_removed=n_dup,
        nonmanifold_edges_split=n_nm_edges,
        vertices_split=n_split,
        faces_flipped=n_flipped,
        floaters_removed=n_floaters,
        holes_filled=n_holes,
        hole_patch_faces=n_patch,
        components_inward_flipped=int(inward.sum()),
    )
    return v, f, colors, label, n_comp, closed


def _transfer_colors(src_v, src_f, src_c, dst_v, query: SurfaceQuery | None = None) -> np.ndarray:
    """Colours at dst_v: barycentric interpolation at the closest point on the source surface."""
    query = query or SurfaceQuery(src_v, src_f)
    _, fid, bary = query.closest(dst_v)
    c = np.einsum("nk,nkc->nc", bary, src_c[src_f[fid]].astype(np.float64))
    return np.clip(np.round(c), 0, 255).astype(np.uint8)


def _valid_final(v: np.ndarray, f: np.ndarray) -> bool:
    if not is_closed_oriented_manifold(v, f):
        return False
    if len(self_intersecting_pairs(v, f)):
        return False
    return True


@dataclass
class FlatSides:
    """The flat sides found on a CleanResult's dense (cleaned) mesh (meshfusion.mesh.planar)."""

    vertices: np.ndarray  # [V, 3] float64, the dense mesh
    faces: np.ndarray  # [F, 3] int64
    diag: float  # its bounding-box diagonal
    face_region: np.ndarray  # [F] int64: the flat side of each dense face, -1 for none
    planes: np.ndarray  # [R, 4] float64: unit outward normal n and offset d of each side (n · x = d)
    report: dict  # regions, soft-rimmed regions, the share of the area on a flat side
    least_squares_planes: np.ndarray | None = None  # [R, 4] the planes before soft-rimmed ones were settled (None: none were)


def find_flat_sides(first: CleanResult, settings: PlanarSettings, normals: np.ndarray | None = None) -> FlatSides:
    """The flat sides of `first.cleaned`: regions, planes (soft-rimmed ones settled inward) and the
    faces beside them that join them. normals [F, 3]: planar.smoothed_normals of `first.cleaned`,
    where the caller has them already."""
    from meshfusion.mesh import planar as pl

    dense_v = np.asarray(first.cleaned.vertices, dtype=np.float64)
    dense_f = np.asarray(first.cleaned.faces, dtype=np.int64)
    diag = float(np.linalg.norm(dense_v.max(axis=0) - dense_v.min(axis=0)))
    if normals is None:  # once, for finding and for growing the regions
        normals = pl.smoothed_normals(dense_v, dense_f)
    dense_region, planes = pl.find_planar_regions(
        dense_v, dense_f, settings.max_angle_deg, settings.min_area_fraction, settings.max_deviation * diag, normals=normals
    )
    soft_rims, least_squares = 0, None
    if len(planes) and settings.settle_soft_rims:
        settled, soft_rims = pl.settle_soft_rimmed_planes(dense_v, dense_f, dense_region, planes, normals)
        least_squares, planes = (planes if soft_rims else None), settled
    if len(planes) and settings.absorb_angle_deg > 0:
        dense_region = pl.absorb_into_regions(
            dense_v, dense_f, dense_region, planes, settings.absorb_angle_deg, settings.absorb_distance * diag, normals=normals
        )
    levelled = 0
    if len(planes) and settings.level_within_deg > 0:
        planes, levelled = pl.level_planes(dense_v, dense_f, dense_region, planes, settings.level_within_deg)
        if least_squares is not None:
            least_squares, _ = pl.level_planes(dense_v, dense_f, dense_region, least_squares, settings.level_within_deg)
    areas = face_areas(dense_v, dense_f)
    report = {
        "regions": int(len(planes)),
        "soft_rimmed_regions": soft_rims,
        "levelled_regions": levelled,
        "area_fraction": float(areas[dense_region >= 0].sum() / max(float(areas.sum()), 1e-30)),
    }
    return FlatSides(dense_v, dense_f, diag, dense_region, planes, report, least_squares)


def polyhedron_of_flat_sides(first: CleanResult, sides: FlatSides, max_error: float, max_distance: float,
                             max_faces: int | None) -> tuple["trimesh.Trimesh | None", dict]:  # noqa: F821
    """The convex polyhedron that the flat sides' planes close (planar.polyhedron_of_planes), with
    the dense mesh's colours, when it stands in for the dense mesh: the average of its two one-sided
    mean distances to it is within `max_error`, and no point of either lies farther than
    `max_distance` from the other (fractions of the diagonal). So single points may differ by far
    more than `max_error`: a rounded corner filled in, a bump cut off, or a small feature of a box
    (a knob under `max_distance`) lost. It needs four or more flat sides and no more faces than
    `max_faces`. If the planes leave it open, planes through the surface they do not cover may
    close it: one through all of it (planar.plane_of_uncovered_surface), else one opposite each
    flat side without an opposite (planar.planes_opposite_unpaired_sides); report["added_planes"]
    counts them. Soft-rimmed sides are tried settled first, then at their least-squares planes
    (report["soft_rims_settled"]); if they close one but none near enough, each side is left out in
    turn (a wrong side found along a rounded edge) and the nearest polyhedron within the bounds is
    taken (report["dropped_plane"]; the settled planes). None otherwise, and a report of the measures."""
    import trimesh

    from meshfusion.mesh import planar as pl
    from meshfusion.mesh.distance import one_sided_distances

    report: dict = {"planes": int(len(sides.planes)), "accepted": False}
    if len(sides.planes) < 4:
        return None, report | {"reason": "fewer than four flat sides"}
    report["added_planes"] = 0
    cleaned = first.cleaned
    inside = np.asarray(cleaned.center_mass if cleaned.is_volume else sides.vertices.mean(axis=0), dtype=np.float64)
    diag = max(sides.diag, 1e-30)

    def with_distances(closed: tuple[np.ndarray, np.ndarray]) -> tuple[tuple[np.ndarray, np.ndarray], float, float]:
        """A polyhedron and its mean and largest distance to the mesh (fractions of the diagonal)."""
        to_poly = one_sided_distances((sides.vertices, sides.faces), closed, n=POLYHEDRON_SAMPLES)
        to_dense = one_sided_distances(closed, (sides.vertices, sides.faces), n=POLYHEDRON_SAMPLES)
        return closed, float(0.5 * (to_poly.mean() + to_dense.mean()) / diag), float(max(to_poly.max(), to_dense.max()) / diag)

    def measured(planes: np.ndarray) -> tuple[tuple[np.ndarray, np.ndarray], float, float] | None:
        """The polyhedron of `planes` with its distances: its corners within POLYHEDRON_CORNER_MERGE
        merged where that one is near enough, else those within max_error (the same polyhedron
        where that merges no fewer corners)."""
        coarse = pl.polyhedron_of_planes(planes, inside, max(POLYHEDRON_CORNER_MERGE, max_error) * sides.diag)
        trial = with_distances(coarse) if coarse is not None else None
        if trial is not None and near_enough(trial):
            return trial
        fine = pl.polyhedron_of_planes(planes, inside, max_error * sides.diag)
        if fine is None or (coarse is not None and len(fine[0]) == len(coarse[0])):
            return trial
        return with_distances(fine)

    def near_enough(trial) -> bool:
        return trial[1] <= max_error and trial[2] <= max_distance

    # The plane through the surface no flat side covers depends on the regions only: found once for
    # every plane set tried below.
    uncovered = pl.plane_of_uncovered_surface(sides.vertices, sides.faces, sides.face_region)

    def nearest(planes: np.ndarray) -> tuple[tuple | None, int]:
        """The polyhedron of `planes` (or of them and planes added to close it) and how many were added."""
        trial = measured(planes)
        if trial is not None:
            return trial, 0
        # Sides not found (SDS rounds a box's bottom off, and the front under a painted mark):
        # planes through the surface that no flat side covers may close it. First one plane
        # through all of it, where it faces one way; if that does not close a polyhedron near
        # enough to the mesh, one opposite each flat side that has no opposite. (Where both
        # close one, the single plane sits higher in a bulging bottom, nearer the true side.)
        def candidates():
            if uncovered is not None:
                yield uncovered[None]
            yield pl.planes_opposite_unpaired_sides(sides.vertices, sides.faces, sides.face_region, planes)

        best, added = None, 0
        for extra in candidates():
            trial = measured(np.vstack([planes, extra])) if len(extra) else None
            if trial is None:
                continue
            if near_enough(trial) or best is None or trial[1] < best[1]:  # else the nearest, for the report
                best, added = trial, int(len(extra))
            if near_enough(trial):
                break
        return best, added

    # The soft-rimmed sides settled inward first (their least-squares planes lie in SDS's bulge below
    # a base); where that polyhedron is not near enough, the least-squares planes (a rounded cube
    # bottom that qualified as soft-rimmed: settled, it cut off the bottom's edges).
    best = None
    plane_sets = [sides.planes] + ([sides.least_squares_planes] if sides.least_squares_planes is not None else [])
    for settled, planes in zip((True, False), plane_sets):
        trial, added = nearest(planes)
        if trial is None:
            continue
        if best is None or near_enough(trial) or (not near_enough(best) and trial[1] < best[1]):
            best, report["added_planes"] = trial, added
            if sides.least_squares_planes is not None:
                report["soft_rims_settled"] = settled
        if near_enough(best):
            break
    if best is not None and not near_enough(best) and len(sides.planes) >= 5:
        # One wrong side (a bevel found along a rounded bottom edge instead of the bottom) keeps the
        # polyhedron off the mesh: without it, the planes added to close it may fit. The nearest
        # polyhedron of those within the bounds.
        for i in range(len(sides.planes)):
            trial, added = nearest(np.delete(sides.planes, i, axis=0))
            if trial is not None and near_enough(trial) and (not near_enough(best) or trial[1] < best[1]):
                best, report["added_planes"], report["dropped_plane"] = trial, added, i
                if sides.least_squares_planes is not None:
                    report["soft_rims_settled"] = True
    if best is None:
        return None, report | {"reason": "the planes do not close a convex polyhedron"}
    (v, f), mean_distance, hausdorff = best
    report |= {"faces": int(len(f)), "mean_distance_relative": mean_distance, "hausdorff_relative": hausdorff}
    if not near_enough(best):
        return None, report | {"reason": "too far from the mesh"}
    if not _valid_final(v, f):
        return None, report | {"reason": "not a valid closed manifold"}
    if max_faces is not None and len(f) > max_faces:
        return None, report | {"reason": f"more faces than max_faces ({max_faces})"}
    colors = _vertex_colors(cleaned)
    if colors is not None:
        colors = _transfer_colors(sides.vertices, sides.faces, colors, v)
    report["accepted"] = True
    return trimesh.Trimesh(v, f, vertex_colors=colors, process=False), report


def flatten_planar_regions(first: CleanResult, sides: FlatSides, settings: PlanarSettings) -> tuple["trimesh.Trimesh | None", dict]:  # noqa: F821
    """The simplified mesh of `first` with its vertices on the flat sides of `first.cleaned`
    put onto their planes (None when there is none), and a report of what was done."""
    import trimesh

    from meshfusion.mesh import planar as pl

    v = np.asarray(first.mesh.vertices, dtype=np.float64)
    f = np.asarray(first.mesh.faces, dtype=np.int64)
    planes, diag = sides.planes, sides.diag
    report = dict(sides.report)
    if len(planes) == 0:
        return None, report | {"max_move": 0.0, "max_move_relative": 0.0, "reverted_vertices": 0}
    region = pl.regions_of_faces(sides.vertices, sides.faces, sides.face_region, v, f)
    res = pl.flatten_onto_planes(v, f, region, planes, settings.max_move * diag)
    report |= {
        "max_move": res.max_move,
        "max_move_relative": res.max_move / diag if diag > 0 else 0.0,
        "reverted_vertices": res.reverted_vertices,
        "gave_up": res.gave_up,
    }
    if res.gave_up:
        return None, report
    flat_f, report["collapsed_edges"] = pl.collapse_short_edges(res.vertices, f, SHORT_EDGE * diag)
    colors = _vertex_colors(first.mesh)
    return trimesh.Trimesh(res.vertices, flat_f, vertex_colors=colors, process=False), report


def clean_mesh(
    mesh,
    max_error: float = 0.005,
    max_faces: int | None = None,
    min_component_fraction: float = 0.02,
    planar: PlanarSettings | None = None,
    refit: bool = False,
) -> CleanResult:
    """Clean, make manifold and simplify `mesh` (a trimesh.Trimesh).

    max_error: Hausdorff bound as a fraction of the cleaned mesh's bounding-box diagonal.
    max_faces: an upper bound on the output face count (it wins over max_error).
    min_component_fraction: components with less surface area than this fraction of the
        largest component's are floaters and are removed.
    planar: when given, the flat sides of the cleaned mesh are found (meshfusion.mesh.planar),
        the simplified mesh's vertices on them are put onto their planes, and that flattened mesh
        is simplified again with the same bound. The second bound holds against the flattened
        mesh; report["planar"] gives how far flattening moved vertices, and
        report["hausdorff_vs_cleaned"] is then the result's own distance to the cleaned mesh, which
        may exceed max_error by about that move plus another max_error (each simplification keeps
        the bound against its own input). Before that, where four
        or more flat sides (found again with planar.polyhedron_max_deviation as their bowing
        bound) close a convex polyhedron whose mean distance to the cleaned mesh is within
        max_error, or POLYHEDRON_MIN_ERROR where max_error is tighter (and none farther than twice
        planar.max_move), that polyhedron is the result
        instead (a box comes out with 12 triangles); report["polyhedron"] says why or why not.
        Like flattening, it does not keep the Hausdorff bound against the cleaned mesh: single
        points may differ by up to twice planar.max_move (a rounded corner filled in, a small
        knob on a box lost); report["hausdorff_vs_cleaned"] is then the polyhedron's.
    """
    first = clean_and_simplify(mesh, max_error, max_faces, min_component_fraction)
    if planar is None:
        return fit_colours(refit_result(first, max_error) if refit else first, max_faces)
    from meshfusion.mesh import planar as pl

    t0 = time.perf_counter()
    normals = pl.smoothed_normals(np.asarray(first.cleaned.vertices, dtype=np.float64), np.asarray(first.cleaned.faces, dtype=np.int64))
    poly_settings = dataclasses.replace(planar, max_deviation=planar.polyhedron_max_deviation)
    poly_sides = find_flat_sides(first, poly_settings, normals) if planar.polyhedron else None
    if poly_sides is None:
        first.report["polyhedron"] = {"accepted": False, "reason": "turned off"}
    else:
        poly, first.report["polyhedron"] = polyhedron_of_flat_sides(first, poly_sides, max(max_error, POLYHEDRON_MIN_ERROR), 2 * planar.max_move, max_faces)
        _add_seconds(first.report, "flat_sides", time.perf_counter() - t0)
        t0 = time.perf_counter()
        if poly is not None:
            haus = first.report["polyhedron"]["hausdorff_relative"]
            report = first.report | {
                "planar": poly_sides.report,
                "faces_before_polyhedron": first.report["faces_out"],
                "faces_out": int(len(poly.faces)),
                "vertices_out": int(len(poly.vertices)),
                "hausdorff_vs_cleaned": haus * poly_sides.diag,  # the polyhedron's, not the first simplification's
                "hausdorff_vs_cleaned_relative": haus,
            }
            return fit_colours(CleanResult(mesh=poly, report=report, cleaned=first.cleaned), max_faces)
    sides = poly_sides if poly_sides is not None and poly_settings == planar else find_flat_sides(first, planar, normals)
    flat, planar_report = flatten_planar_regions(first, sides, planar)
    first.report["planar"] = planar_report
    _add_seconds(first.report, "flat_sides", time.perf_counter() - t0)
    if flat is None:
        return fit_colours(refit_result(first, max_error) if refit else first, max_faces)
    second = clean_and_simplify(flat, max_error, max_faces, 0.0)
    report = first.report | {
        "faces_before_flattening": first.report["faces_out"],
        "faces_out": second.report["faces_out"],
        "vertices_out": second.report["vertices_out"],
        "hausdorff_vs_flattened": second.report["hausdorff_vs_cleaned"],
        "hausdorff_vs_flattened_relative": second.report["hausdorff_vs_cleaned_relative"],
    }
    report["seconds"] = {k: v + second.report["seconds"].get(k, 0.0) for k, v in first.report["seconds"].items()}
    result = CleanResult(mesh=second.mesh, report=report, cleaned=first.cleaned)
    if refit:
        result = refit_result(result, max_error, sides)
    return fit_colours(with_hausdorff_vs_cleaned(result), max_faces)


def with_hausdorff_vs_cleaned(result: CleanResult) -> CleanResult:
    """`result` with report["hausdorff_vs_cleaned"] (and its _relative) measured again, for its
    mesh against the cleaned one. On the flattened path the first simplification's figure is no
    longer the mesh's: flattening moved it (by up to planar.max_move of the diagonal), and the
    second simplification's bound holds against the flattened mesh."""
    t0 = time.perf_counter()
    dense_v, dense_f = np.asarray(result.cleaned.vertices, dtype=np.float64), np.asarray(result.cleaned.faces, dtype=np.int64)
    v, f = np.asarray(result.mesh.vertices, dtype=np.float64), np.asarray(result.mesh.faces, dtype=np.int64)
    haus = ErrorProbe(dense_v, dense_f)(v, f)
    diag = result.report["bbox_diagonal"]
    report = result.report | {"hausdorff_vs_cleaned": haus, "hausdorff_vs_cleaned_relative": haus / diag if diag > 0 else 0.0}
    report["seconds"] = dict(report["seconds"])
    _add_seconds(report, "hausdorff", time.perf_counter() - t0)
    return CleanResult(mesh=result.mesh, report=report, cleaned=result.cleaned)


def _add_seconds(report: dict, step: str, seconds: float) -> None:
    """Adds `seconds` to report["seconds"][step] and to its total."""
    spent = report.setdefault("seconds", {})
    spent[step] = spent.get(step, 0.0) + seconds
    spent["total"] = spent.get("total", 0.0) + seconds


def flattened_dense(sides: FlatSides) -> np.ndarray:
    """[V, 3] the dense mesh's vertices with those of one flat side's faces put onto its plane (a
    vertex beside two sides stays where it is)."""
    v = sides.vertices.copy()
    region = np.full(len(v), -1, dtype=np.int64)
    count = np.zeros(len(v), dtype=np.int64)
    for k in range(3):
        vk, rk = sides.faces[:, k], sides.face_region
        on = rk >= 0
        first_time = on & (region[vk] == -1)
        region[vk[first_time]] = rk[first_time]
        np.add.at(count, vk[on & (region[vk] != rk)], 1)
    one = (region >= 0) & (count == 0)
    n, d = sides.planes[region[one], :3], sides.planes[region[one], 3]
    v[one] -= ((v[one] * n).sum(axis=1) - d)[:, None] * n
    return v


def refit_result(result: CleanResult, max_error: float, sides: FlatSides | None = None) -> CleanResult:
    """`result` with its simplified mesh's vertices refitted to the cleaned (dense) mesh
    (meshfusion.mesh.refit), the faces unchanged. Where `sides` are given (the flattened path),
    the reference is the dense mesh with its flat sides put onto their planes, and the vertices on
    a plane move only within it. Kept only where the mesh is still a closed oriented manifold
    without self-intersections, its two-sided mean distance to the reference went down, and its
    Hausdorff distance to the reference (ErrorProbe) stays within what the simplification search
    aims at (SEARCH_SAFETY of max_error of the diagonal), or within what it was before, where that is
    more (flattening may have taken it further); else half the move is tried, then a quarter.
    report["refit"] says what was done: its hausdorff_vs_reference and max_move are the accepted
    mesh's. A mesh that simplification left as it was is not refitted."""
    import trimesh

    from meshfusion.mesh.refit import mean_distance, refit_to_surface

    t0 = time.perf_counter()
    v, f = np.asarray(result.mesh.vertices, dtype=np.float64), np.asarray(result.mesh.faces, dtype=np.int64)  # [V, 3], [F, 3]
    dense_v = np.asarray(result.cleaned.vertices, dtype=np.float64)  # [Vd, 3]
    dense_f = np.asarray(result.cleaned.faces, dtype=np.int64)  # [Fd, 3]
    out = dict(result.report)
    if len(f) >= len(dense_f):
        out["refit"] = {"accepted": False, "reason": "not simplified"}
        return CleanResult(mesh=result.mesh, report=out, cleaned=result.cleaned)
    planes = None
    if sides is not None:  # flattened: the reference's flat sides flat too, and the vertices on them stay there
        planes, dense_v = sides.planes, flattened_dense(sides)
    fit = refit_to_surface(v, f, dense_v, dense_f, planes=planes)
    report = {"mean_distance_before": fit.mean_distance_before, "accepted": False}
    # Faces that now cross others (folded slivers: the simplification leaves a few triangles with
    # edges of 1e-5 of the diagonal, and their corners move apart) get their corners back where
    # they were, a few rounds, until none crosses.
    fitted, kept_back = fit.vertices.copy(), np.zeros(len(v), dtype=bool)
    for _ in range(REFIT_UNDO_ROUNDS):
        pairs = self_intersecting_pairs(fitted, f)
        if len(pairs) == 0:
            break
        undo = np.unique(f[pairs.ravel()])
        fitted[undo], kept_back[undo] = v[undo], True
    report["vertices_kept_back"] = int(kept_back.sum())
    diag = float(np.linalg.norm(np.ptp(dense_v, axis=0)))
    probe = ErrorProbe(dense_v, dense_f)
    bound = max(SEARCH_SAFETY * max_error * diag, probe(v, f))
    accepted = None
    for share in REFIT_SHARES:  # the whole move, else a part of it where the whole one is too far somewhere
        moved = v + share * (fitted - v)
        after = fit.mean_distance_after if share == 1.0 and not kept_back.any() else mean_distance(moved, f, dense_v, dense_f)
        if not after < fit.mean_distance_before:
            report["reason"] = "no closer"
        elif not _valid_final(moved, f):
            report["reason"] = "not a valid closed manifold"
        else:
            haus = probe(moved, f, stop_above=bound)
            if haus <= bound:
                accepted = moved
                report |= {"accepted": True, "share": share, "mean_distance_after": after, "hausdorff_vs_reference": haus,
                           "max_move": float(np.linalg.norm(moved - v, axis=1).max())}
                report.pop("reason", None)
                break
            report["reason"] = "beyond the error bound"
    out["seconds"], out["refit"] = dict(out.get("seconds", {})), report  # a copy: result.report keeps its own
    _add_seconds(out, "refit", time.perf_counter() - t0)
    if accepted is None:
        return CleanResult(mesh=result.mesh, report=out, cleaned=result.cleaned)
    if sides is None:  # the reference is the cleaned mesh: its Hausdorff distance is the refitted mesh's now
        out["hausdorff_vs_cleaned"] = report["hausdorff_vs_reference"]
        out["hausdorff_vs_cleaned_relative"] = report["hausdorff_vs_reference"] / diag if diag > 0 else 0.0
    else:  # against the flattened mesh it was measured before the refit: no longer this mesh's
        out.pop("hausdorff_vs_flattened", None)
        out.pop("hausdorff_vs_flattened_relative", None)
    mesh = trimesh.Trimesh(accepted, f, vertex_colors=_vertex_colors(result.mesh), process=False)
    return CleanResult(mesh=mesh, report=out, cleaned=result.cleaned)


def fit_colours(result: CleanResult, max_faces: int | None) -> CleanResult:
    """`result` with its vertex colours (RGBA) fitted to those of `result.cleaned` (the dense mesh
    before simplification) over the whole surface, and the faces along colour boundaries split (meshfusion.mesh.colour_fit);
    unchanged when either mesh has no colours. The splits do not move the surface, so it stays
    closed, manifold and free of self-intersections. report["colours"] says what was split."""
    import trimesh

    from meshfusion.mesh.colour_fit import refine_colour_boundaries

    source = result.cleaned
    src_c = _vertex_colors(source) if source is not None else None  # [Vs, 4] uint8
    if src_c is None or _vertex_colors(result.mesh) is None:
        return result
    t0 = time.perf_counter()
    src_v, src_f = np.asarray(source.vertices, dtype=np.float64), np.asarray(source.faces, dtype=np.int64)
    src_rgba = src_c.astype(np.float64) / 255.0  # [Vs, 4]
    query = SurfaceQuery(src_v, src_f)

    def colour_at(points: np.ndarray) -> np.ndarray:
        """points [n, 3] -> RGBA [n, 4] in [0, 1] at the closest point of the source."""
        _, fid, bary = query.closest(points)
        return np.einsum("nk,nkc->nc", bary, src_rgba[src_f[fid]])

    v, f = np.asarray(result.mesh.vertices, dtype=np.float64), np.asarray(result.mesh.faces, dtype=np.int64)
    diag = float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))
    cap = len(f) + max(len(f), COLOUR_MIN_EXTRA)
    cap = cap if max_faces is None else min(cap, max(max_faces, len(f)))
    fit = refine_colour_boundaries(v, f, colour_at, COLOUR_TOL, COLOUR_CONTRAST, COLOUR_MIN_EDGE * diag, COLOUR_ROUNDS, cap)
    rgba = np.clip(np.round(fit.colours * 255.0), 0, 255).astype(np.uint8)  # [V, 4]
    mesh = trimesh.Trimesh(fit.vertices, fit.faces, vertex_colors=rgba, process=False)
    report = dict(result.report)
    report["colours"] = {"split_edges": fit.split_edges, "rounds": fit.rounds, "faces_before": int(len(f)),
                         "mean_residual": float(fit.residual.mean()) if len(fit.residual) else 0.0}
    report["faces_out"], report["vertices_out"] = int(len(fit.faces)), int(len(fit.vertices))
    seconds = dict(report.get("seconds", {}))
    seconds["colour_fit"] = time.perf_counter() - t0
    seconds["total"] = seconds.get("total", 0.0) + seconds["colour_fit"]
    report["seconds"] = seconds
    return CleanResult(mesh=mesh, report=report, cleaned=result.cleaned)


def clean_and_simplify(mesh, max_error: float, max_faces: int | None, min_component_fraction: float) -> CleanResult:
    """clean_mesh without flattening: cleanup, manifold3d, the error-bounded simplification search."""
    import trimesh

    t0 = time.perf_counter()
    report: dict = {"max_error": max_error, "max_faces": max_faces, "min_component_fraction": min_component_fraction}
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces, dtype=np.int64)
    if len(f) == 0:
        raise MeshInputError("mesh has no faces")
    if not np.isfinite(v).all():
        raise MeshInputError("mesh has NaN or infinite vertex coordinates")
    colors = _vertex_colors(mesh)
    src_v, src_f, src_c = v, f, colors

    v, f, colors, label, n_comp, closed = cleanup(v, f, colors, min_component_fraction, report)
    t1 = time.perf_counter()

    # manifold3d: validation, and a union when components may overlap (removes intersections)
    need_union = _boxes_overlap(v, f, label, n_comp)
    if need_union or not closed:
        v2, f2, status = manifold_round_trip(v, f, union=need_union)
        if status != "NoError":
            raise MeshInputError(f"could not repair the mesh into a manifold (manifold3d: {status})")
        if len(v2) != len(v) or len(f2) != len(f) or need_union:
            if colors is not None:
                colors = _transfer_colors(v, f, colors, v2)
            v, f = v2, f2
    report["union_of_components"] = bool(need_union)
    t2 = time.perf_counter()

    diag = float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))
    cleaned = (v, f, colors)
    probe = ErrorProbe(v, f)

    def repair_trial(tv, tf):
        """Split/close what the simplifier left non-manifold (no floater removal: fraction 0).
        Skipped when every edge already has two opposite faces (bow-tie vertices, rare here, are
        caught by the final manifold3d check)."""
        e = repair.group_edges(tf, len(tv))
        if (e.count == 2).all() and not (e.u[e.order[e.start]] == e.u[e.order[e.start + 1]]).any():
            return tv, tf
        try:
            rv, rf, _, _, _, _ = cleanup(tv, tf, None, 0.0, {})
        except MeshInputError:
            return tv, tf
        return rv, rf

    # the search's Hausdorff is sample-based (it can miss the worst point by a few %): aim at
    # 85% of the bound so that a dense independent measurement stays within it (at 90% one
    # 100k-sample measurement read 0.504% against a 0.5% bound)
    search = error_bounded_simplify(
        v, f, SEARCH_SAFETY * max_error * diag, max_faces=max_faces, is_valid=is_closed_oriented_manifold, probe=probe, repair=repair_trial
    )
    # final guarantee: the fewest-faces passing trial whose manifold3d round trip is valid and
    # free of self-intersections (checked here, on small meshes, not in every trial)
    fv, ff, err, backoffs = v, f, 0.0, 0
    for cv, cf, cerr in search.passing:
        if cf is f:
            break
        rv, rf, status = manifold_round_trip(cv, cf, union=False)
        if status == "NoError" and _valid_final(rv, rf):
            fv, ff, err = rv, rf, cerr
            break
        backoffs += 1
    report["final_check_backoffs"] = backoffs
    t3 = time.perf_counter()
    fc = None
    if colors is not None:
        fc = colors if fv is v else _transfer_colors(v, f, colors, fv, probe.query)
    t4 = time.perf_counter()

    out = trimesh.Trimesh(fv, ff, vertex_colors=fc, process=False)
    cleaned_mesh = trimesh.Trimesh(v, f, vertex_colors=colors, process=False)
    report.update(
        faces_cleaned=int(len(f)),
        faces_out=int(len(ff)),
        vertices_out=int(len(fv)),
        bbox_diagonal=diag,
        hausdorff_vs_cleaned=float(err),
        hausdorff_vs_cleaned_relative=float(err) / diag if diag > 0 else 0.0,
        search_trials=search.trials,
        seconds={
            "cleanup": t1 - t0,
            "manifold": t2 - t1,
            "simplify": t3 - t2,
            "colors": t4 - t3,
            "total": t4 - t0,
        },
    )
    del src_v, src_f, src_c
    return CleanResult(mesh=out, report=report, cleaned=cleaned_mesh)
