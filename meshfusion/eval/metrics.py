"""Accuracy of a generated mesh against the toy world's ground truth.

Chamfer-L1 is symmetric: the mean of the two mean point-to-surface distances (world units), on
seeded area-weighted samples. The same definition gives cube–cylinder 0.049, cube–sphere 0.050,
cone–pyramid 0.034 between true primitives, so a shape is also checked by the evaluator.

Alignment: the plain cube and pyramid look the same after a quarter turn, and nothing in a plain
prompt fixes their yaw, so the mesh is first turned about the up axis (y) by the angle in
[0°, 90°) that fits the ground truth best. Sphere, cylinder, cone and torus are round about y (yaw
changes nothing), and a marked object's front fixes its yaw: no search for those.
"""

from __future__ import annotations

import numpy as np

from meshfusion.toyworld.world import ALBEDO, COLOURS, ToyPrompt


def fscore(a, b, threshold: float, n: int = 50000, seed: int = 0) -> float:
    """F-score at a distance threshold (Tatarchenko et al. 2019): harmonic mean of precision and recall."""
    from meshfusion.mesh.distance import SurfaceQuery, _as_vf, sample_surface

    va, fa = _as_vf(a)
    vb, fb = _as_vf(b)
    precision = float((SurfaceQuery(vb, fb).distances(sample_surface(va, fa, n, seed)) < threshold).mean())
    recall = float((SurfaceQuery(va, fa).distances(sample_surface(vb, fb, n, seed + 1)) < threshold).mean())
    return 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)


def normal_consistency(a, b, n: int = 20000, seed: int = 0) -> float:
    """Mean |cos| between each sample's face normal and the normal of the closest point on the
    other surface, both ways averaged (Mescheder et al. 2019). 1.0: the same surface orientation."""
    from meshfusion.mesh.distance import SurfaceQuery, _as_vf, sample_surface_faces

    va, fa = _as_vf(a)
    vb, fb = _as_vf(b)
    if len(fa) == 0 or len(fb) == 0:
        return 0.0
    na, nb = _face_normals(va, fa), _face_normals(vb, fb)
    out = []
    for (vs, fs, ns), (vt, ft, nt), sd in (((va, fa, na), (vb, fb, nb), seed), ((vb, fb, nb), (va, fa, na), seed + 1)):
        pts, fid = sample_surface_faces(vs, fs, n, sd)
        _, face, _ = SurfaceQuery(vt, ft).closest(pts)
        out.append(float(np.abs((ns[fid] * nt[face]).sum(axis=1)).mean()))
    return 0.5 * (out[0] + out[1])


def _face_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)


def volumetric_iou(a, b) -> float | None:
    """Exact volumetric IoU of two closed meshes: manifold3d's intersection and union volumes.
    None when either mesh is not a valid manifold (no inside to measure)."""
    from meshfusion.mesh.manifold import to_manifold

    def solid(m):
        man, _ = to_manifold(m.vertices, m.faces)
        return man if man is not None and man.volume() > 0 else None

    sa, sb = solid(a), solid(b)
    if sa is None or sb is None:
        return None
    union = (sa + sb).volume()
    return float((sa ^ sb).volume() / union) if union > 0 else None


YAW_PERIOD = {"cube": 90.0, "pyramid": 90.0}  # degrees: shapes whose yaw a plain prompt leaves open


def turned_about_y(mesh, degrees: float):
    """A copy of `mesh` turned by `degrees` about the up axis (y)."""
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    rot = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    out = mesh.copy()
    out.vertices = np.asarray(mesh.vertices) @ rot.T
    return out


def align_yaw(mesh, gt, prompt: ToyPrompt, steps: int = 18, refine: int = 8, n: int = 4000) -> tuple[object, float]:
    """(mesh turned to fit gt best, the angle in degrees); the mesh itself and 0 where yaw is fixed.

    The Chamfer distance is searched over ``steps`` angles across the shape's yaw period, then
    over ``refine`` finer steps each side of the best one (5° and then 0.625° for a cube): a box
    left 2.5° off its best yaw loses about 0.04 of normal consistency, only to the search."""
    from meshfusion.mesh.distance import chamfer_l1

    period = YAW_PERIOD.get(prompt.shape)
    if period is None or prompt.mark:
        return mesh, 0.0
    coarse = period / steps
    angles = [coarse * i for i in range(steps)]
    scores = [chamfer_l1(turned_about_y(mesh, a), gt, n=n) for a in angles]
    centre = angles[int(np.argmin(scores))]
    best, best_score = centre, float(min(scores))
    for a in [(centre + k * coarse / refine) % period for k in range(-refine, refine + 1) if k]:
        score = chamfer_l1(turned_about_y(mesh, a), gt, n=n)
        best, best_score = (a, score) if score < best_score else (best, best_score)
    return (turned_about_y(mesh, best) if best else mesh), best


def genus(mesh) -> int | None:
    """Genus of a closed mesh from its Euler characteristic (per component: 2 − 2g), None if not watertight."""
    if not mesh.is_watertight:
        return None
    comps = max(1, len(mesh.split(only_watertight=False)))
    return int(round((2 * comps - mesh.euler_number) / 2))


def surface_colours(mesh, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Seeded samples on the mesh: points [n, 3], face normals [n, 3], colours [n, 3] in [0, 1] (vertex colours interpolated)."""
    import trimesh

    pts, fid = trimesh.sample.sample_surface(mesh, n, seed=seed)
    vc = np.asarray(mesh.visual.vertex_colors)[:, :3].astype(np.float64) / 255.0
    bary = trimesh.triangles.points_to_barycentric(mesh.triangles[fid], pts)
    cols = np.einsum("nk,nkc->nc", bary, vc[mesh.faces[fid]])
    return pts, mesh.face_normals[fid], np.clip(cols, 0, 1)


def nearest_colour(c: np.ndarray) -> np.ndarray:
    """Index into COLOURS of the nearest toy albedo for each colour [n, 3]."""
    table = np.array([ALBEDO[k] for k in COLOURS])
    return np.argmin(((c[:, None, :] - table[None]) ** 2).sum(-1), axis=1)


def mark_placement(mesh, prompt: ToyPrompt, n: int = 20000) -> dict:
    """Where the mark colour lies: its share of the surface on each side (front +z, back −z, left, right, top).

    Janus: the mark colour covers a large share (≥ 25%) of a side other than the front.
    """
    pts, normals, cols = surface_colours(mesh, n)
    is_mark = nearest_colour(cols) == COLOURS.index(prompt.mark)
    sides = {"front": normals[:, 2] > 0.7, "back": normals[:, 2] < -0.7, "right": normals[:, 0] > 0.7,
             "left": normals[:, 0] < -0.7, "top": normals[:, 1] > 0.7}
    share = {k: float(is_mark[m].mean()) if m.any() else 0.0 for k, m in sides.items()}
    others = [v for k, v in share.items() if k != "front"]
    return {"mark_share": share, "mark_on_front": share["front"] >= 0.5, "janus": max(others) >= 0.25,
            "mark_front_only": share["front"] >= 0.5 and max(others) < 0.25}


def evaluate_toy_mesh(mesh, prompt: ToyPrompt, evaluator=None, n: int = 100000, light: bool = False) -> dict:
    """Geometry, colour, evaluator verdict (and mark placement) of a mesh for a toy prompt.
    light: only Chamfer, F-scores and genus (the per-stage numbers of `meshfusion eval`)."""
    from meshfusion.mesh.distance import chamfer_l1
    from meshfusion.toyworld.shapes import ground_truth_mesh, prompt_albedo

    gt = ground_truth_mesh(prompt.without_view())
    diag = float(np.linalg.norm(gt.extents))
    out = {"prompt": prompt.caption(), "faces": int(len(mesh.faces))}
    if len(mesh.faces) == 0:
        return out | {"chamfer_l1": float("inf"), "success": False}
    mesh, out["yaw_aligned_deg"] = align_yaw(mesh, gt, prompt)
    out["chamfer_l1"] = chamfer_l1(mesh, gt, n=n)
    out["fscore_1pct"] = fscore(mesh, gt, 0.01 * diag, n=n // 2)
    out["fscore_2pct"] = fscore(mesh, gt, 0.02 * diag, n=n // 2)
    out["genus"] = genus(mesh)
    if light:
        return out
    out["normal_consistency"] = normal_consistency(mesh, gt, n=n // 5)
    out["volumetric_iou"] = volumetric_iou(mesh, gt)
    pts, normals, cols = surface_colours(mesh, 20000)
    if prompt.colour:
        # Colour error against the true albedo at the closest ground-truth point's region.
        truth = prompt_albedo(prompt, pts, normals)
        out["albedo_error"] = float(np.abs(cols - truth).mean())
    if evaluator is not None:
        from meshfusion.cameras import four_views
        from meshfusion.eval.evaluator import judge

        views = four_view_images(mesh)  # [4, 3, 32, 32]: the verdict and R@1 see the same renders
        out["judged"] = judge(evaluator, views, four_views())
        out["shape_right"] = out["judged"]["shape"] == prompt.shape
        out["colour_right"] = prompt.colour is None or out["judged"]["colour"] == prompt.colour
        out |= r_precision(views, four_view_images(mesh, textureless=True), prompt, evaluator)
    if prompt.mark:
        out |= mark_placement(mesh, prompt)
    return out


def four_view_images(mesh, size: int = 32, textureless: bool = False):
    """The four preview views [4, 3, size, size] as a torch tensor, the way the evaluator sees them."""
    import torch

    from meshfusion.cameras import four_views
    from meshfusion.render.preview import mesh_colors, render_mesh

    imgs = render_mesh(mesh.vertices, mesh.faces, mesh_colors(mesh), four_views(), size=size, textureless=textureless)
    return torch.from_numpy(imgs).permute(0, 3, 1, 2).contiguous()


def r_precision(views, textureless_views, prompt: ToyPrompt, evaluator) -> dict:
    """R@1 as DreamFusion's Table 1 computes it: does the evaluator rank the true prompt first?

    views [4, 3, H, W]: the colour renders, which rank all plain and marked toy prompts;
    textureless_views [4, 3, H, W]: shading only, which rank the six shapes.
    Both are seen from cameras.four_views() (front, side, back, overhead).
    """
    from meshfusion.cameras import four_views
    from meshfusion.eval.evaluator import prompt_log_scores
    from meshfusion.toyworld.world import SHAPES, marked_prompts, plain_prompts

    everything = plain_prompts() + marked_prompts()
    scores = prompt_log_scores(evaluator, views, everything, cameras=four_views())
    colour_hit = everything[int(scores.argmax())] == prompt.without_view()
    shapes = [ToyPrompt(s) for s in SHAPES]
    tex = prompt_log_scores(evaluator, textureless_views, shapes, use_colour=False, cameras=four_views())
    return {"r_at_1_colour": float(colour_hit), "r_at_1_textureless": float(shapes[int(tex.argmax())].shape == prompt.shape)}
