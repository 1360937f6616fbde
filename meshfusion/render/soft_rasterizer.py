"""A differentiable soft rasterizer in pure torch (SoftRas, Liu et al. 2019, "Soft Rasterizer").

For every pixel ``p`` and triangle ``j`` SoftRas defines a soft coverage (§3.2, eq. 1)

    D_j(p) = sigmoid(δ_j(p) · d²(p, j) / σ)

where ``d`` is the distance from the pixel centre to the triangle's edges (in NDC units, as
SoftRas) and ``δ = +1`` inside the triangle, ``-1`` outside. The silhouette is
``A(p) = 1 - Π_j (1 - D_j(p))`` (eq. 4) and attributes are blended with a depth softmax (eq. 2-3)

    w_j = D_j exp(z_j / γ) / (Σ_k D_k exp(z_k / γ) + exp(ε / γ)),   I = Σ_j w_j C_j + w_b C_b

with ``z = (far - depth) / (far - near)`` (larger = closer). ``C_j(p)`` interpolates the
per-vertex attributes with perspective-correct barycentrics, clamped to the triangle for pixels
outside it (as SoftRas). Like SoftRas' kernel, a pair is dropped when ``D < dist_eps``, which
bounds each triangle's reach to ``sqrt(σ · ln(1/dist_eps - 1))``.

Cost. SoftRas' kernel loops over all faces for every pixel. Here each triangle's screen bounding
box, dilated by its reach, enumerates its candidate (pixel, triangle) pairs; everything after
that runs on the pairs only, and per-pixel sums are ``index_add`` (the softmax shift is a
``scatter_reduce`` max). Cost grows with the pixels the triangles cover, plus a constant per
triangle. :func:`soft_rasterize_reference` is the dense (all pixels × all faces) twin for tests.

Seams (``SoftRasterSettings.contour_only``, default on). Read literally, eq. 1 measures ``d`` to
every edge of a triangle, so a pixel centre on an edge that two front faces share gets
``D = 0.5`` from both and ``A = 0.75``: every interior edge leaves a seam of width ~sqrt(σ). On a
dense mesh the seams cover most pixels (a 15k-face DMTet sphere at 64 px: 61% of its interior
pixels below 0.95, mean 0.89 with back faces culled), so the object is rendered part transparent,
by an amount that depends on its tessellation. With ``contour_only`` a pixel inside a triangle
measures ``d`` only to the triangle's contour edges: those whose neighbour across the edge faces
the other way on screen, is dropped, or does not exist (open or non-manifold edges). An interior
pixel of a closed mesh is then covered, and the coverage falls off only across the silhouette,
which is where SoftRas wants its gradient. Pixels outside a triangle keep the distance to the
whole triangle.

Silhouette (``SoftRasterSettings.silhouette``). ``"union"`` (default) is eq. 4. It adds up the outer
tails of every triangle near a pixel, so a finely tessellated round object renders a little larger
than it is (a 5k-face sphere 2% in area at σ = 3e-5, 0.5% at 3e-6). ``"nearest"`` takes the largest
single coverage ``max_j D_j``, which removes most of that; measured through stage 2 in
docs/stage2_experiments.md.

Two aggregations (``SoftRasterSettings.aggregation``):

* ``"alpha"`` (default): ``I = A · fg + (1 - A) · background`` with ``fg`` the depth softmax over
  triangles only. The image's edges then move smoothly with the geometry, which is what SDS needs.
* ``"softras"``: the paper's eq. 2-3 with the background term ``exp(ε / γ)``. With the usual small
  ``γ`` the triangles win wherever they reach, so the image carries little silhouette gradient.

Conventions and simplifications (documented limits):

* Cameras: ``meshfusion.cameras.Cameras`` (``full_projection()``, OpenGL clip space) or any
  world → clip matrices [B, 4, 4]. Square images; row 0 is the top (NDC y = +1); pixel ``(i, j)``
  has its centre at NDC ``x = (j + 0.5) / W · 2 - 1``, ``y = 1 - (i + 0.5) / H · 2``.
* Near plane: a triangle with any vertex at view depth ``<= near`` is dropped whole (no
  clipping). Toy-world cameras are ≥ 2 units from objects of radius < 0.8, so it never happens.
* Back faces: rendered by default, as SoftRas (they are behind the front faces of a closed mesh,
  so the depth softmax hides them); ``cull_backfaces=True`` drops triangles that are clockwise on
  screen (normals away from the camera for counter-clockwise-outward meshes), halving the work.
* ``depth`` is the foreground's softmax-weighted view depth (0 where no triangle reaches).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import torch
import torch.nn.functional as F


@dataclass
class SoftRasterSettings:
    """Settings of :func:`soft_rasterize` (defaults follow SoftRas where it has one)."""

    image_size: int = 64
    """Square image side in pixels."""
    sigma: float = 1e-4
    """Sharpness of the coverage sigmoid, in squared NDC units (SoftRas: 1e-4)."""
    gamma: float = 1e-4
    """Temperature of the depth softmax (SoftRas: 1e-4); smaller = harder z-buffer."""
    dist_eps: float = 1e-4
    """Pairs with coverage below this are dropped (SoftRas' ``dist_eps``); sets each triangle's reach."""
    near: float = 0.1
    """View depth of the near plane: triangles with a vertex nearer are dropped (no clipping)."""
    far: float = 10.0
    """View depth used to normalise z for the depth softmax."""
    cull_backfaces: bool = False
    """Drop triangles facing away from the camera (clockwise on screen)."""
    aggregation: Literal["alpha", "softras"] = "alpha"
    """``alpha``: A·fg + (1-A)·background; ``softras``: the paper's softmax with a background term."""
    background_eps: float = 1e-3
    """SoftRas' ε: the normalised depth of the background in the ``softras`` aggregation."""
    contour_only: bool = True
    """Inside a triangle, measure the distance to its contour edges only (no seams along edges
    shared by two faces that face the same way; see the module doc). False: SoftRas literally."""
    silhouette: Literal["union", "nearest"] = "union"
    """How the triangles' coverages make a pixel's silhouette A: ``union``, SoftRas' eq. 4,
    1 − Π(1 − D_j); ``nearest``, the largest D_j (the triangle nearest the pixel, see the module doc)."""


@dataclass
class SoftRasterOutput:
    image: torch.Tensor  # [B, H, W, C] blended attributes
    mask: torch.Tensor  # [B, H, W] soft silhouette A
    depth: torch.Tensor  # [B, H, W] foreground view depth (0 where nothing reaches)


def _check_settings(s: SoftRasterSettings) -> None:
    """Refuse unknown choices before any work (one clear error, the same in both renderers)."""
    if s.silhouette not in ("union", "nearest"):
        raise ValueError(f"unknown silhouette {s.silhouette!r}; use 'union' or 'nearest'")
    if s.aggregation not in ("alpha", "softras"):
        raise ValueError(f"unknown aggregation {s.aggregation!r}; use 'alpha' or 'softras'")


def _mvp(cameras, dtype: torch.dtype, device: torch.device) -> torch.Tensor:  # [B, 4, 4]
    mvp = cameras if isinstance(cameras, torch.Tensor) else cameras.full_projection()
    if mvp.ndim == 2:
        mvp = mvp[None]
    return mvp.to(dtype=dtype, device=device)


def _project(vertices: torch.Tensor, mvp: torch.Tensor, size: int):
    """World vertices [V, 3] -> screen positions in pixels [B, V, 2] (y down) and view depth [B, V]."""
    v_h = torch.cat([vertices, torch.ones_like(vertices[:, :1])], dim=-1)  # [V, 4]
    clip = torch.einsum("bij,vj->bvi", mvp, v_h)  # [B, V, 4]
    w = clip[..., 3]  # = view depth for a perspective projection
    w_safe = torch.where(w.abs() > 1e-12, w, torch.ones_like(w))
    ndc = clip[..., :2] / w_safe[..., None]
    screen = torch.stack([(ndc[..., 0] + 1) * (0.5 * size), (1 - ndc[..., 1]) * (0.5 * size)], dim=-1)
    return screen, w


def _face_attributes(attributes: torch.Tensor, faces: torch.Tensor, batch: int) -> torch.Tensor:
    """[V, C] or [B, V, C] -> [B, F, 3, C]."""
    if attributes.ndim == 2:
        return attributes[faces][None].expand(batch, -1, -1, -1)
    return attributes[:, faces]


def _reach(settings: SoftRasterSettings) -> tuple[float, float]:
    """(sigma in squared pixels, squared-distance cutoff in squared pixels)."""
    half = 0.5 * settings.image_size
    sigma_px = settings.sigma * half * half
    logit_cut = math.log(1.0 / settings.dist_eps - 1.0)  # D = sigmoid(-x) < dist_eps  <=>  x > logit_cut
    return sigma_px, sigma_px * logit_cut


def _rows_sum(a: torch.Tensor) -> torch.Tensor:  # [3, ...] -> [...]
    # Explicit adds: torch's CPU reductions over a leading dim of size 3 are several times slower.
    return a[0] + a[1] + a[2]


def _gather_columns(table: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``table`` [R, M] (one column per face) at ``index`` [N] -> [R, N].

    Measured on CPU (R = 18, N = 100k): ``index_select`` along dim 1 (and its ``index_add``
    backward) beats gathering rows of a [M, R] table, whose transpose copy and row-wise
    ``index_add`` each cost more than the whole dim-1 gather.
    """
    return table.index_select(1, index)


_FREE = 1e12  # squared distance (pixels²) of a pair whose pixel no contour edge bounds: D = 1


def edge_neighbours(faces: torch.Tensor) -> torch.Tensor:
    """[F, 3] index of the face across edge k (corner k -> k + 1) of each face; -1 where the edge
    has no neighbour or more than one (open or non-manifold edges)."""
    n = faces.shape[0]
    nxt = faces[:, [1, 2, 0]]
    lo, hi = torch.minimum(faces, nxt), torch.maximum(faces, nxt)  # [F, 3]
    key = (lo * (int(hi.max()) + 1 if n else 1) + hi).t().reshape(-1)  # [3F], slot k·F + f
    k, order = key.sort()
    same = k[1:] == k[:-1]  # [3F - 1] entries i and i + 1 share the edge
    before = torch.cat([same.new_zeros(1), same[:-1]])
    after = torch.cat([same[1:], same.new_zeros(1)])
    first = (same & ~before & ~after).nonzero()[:, 0]  # runs of exactly two
    a, b = order[first], order[first + 1]
    out = torch.full((3 * n,), -1, dtype=torch.int64, device=faces.device)
    out[a], out[b] = b % n, a % n
    return out.reshape(3, n).t()


def _seams(faces: torch.Tensor, valid: torch.Tensor, area2: torch.Tensor, batch: int) -> torch.Tensor:
    """[3, B*F] bool: edge k of face f in view b is a seam, not a contour: the face across it is
    drawn too (``valid``, [B*F]) and turns the same way on screen (sign of ``area2``, [B*F])."""
    n = faces.shape[0]
    nbr = edge_neighbours(faces).t()  # [3, F]
    code = (valid.to(torch.int8) * (1 + (area2 < 0).to(torch.int8))).reshape(batch, n)  # 0 dropped, 1 back, 2 front
    across = code.index_select(1, nbr.clamp_min(0).reshape(-1)).reshape(batch, 3, n)  # [B, 3, F]
    seam = (nbr >= 0)[None] & (across == code[:, None]) & (code[:, None] > 0)  # [B, 3, F]
    return seam.permute(1, 0, 2).reshape(3, batch * n)


class _PairGeometry(torch.autograd.Function):
    """Signed squared distance to the triangle boundary and barycentrics of each pair's pixel.

    Inputs: ``xy`` [6, N] corner screen positions (x0 x1 x2 y0 y1 y2, differentiable),
    ``consts`` [16, N] = (xy, ex, ey, 1/|e|², 1/(2 area)) of the same corners (detached, the
    gradient flows through ``xy``), pixel centres ``cx``, ``cy`` [N], and ``seam`` [3, N] (bool, or
    None): edges that do not bound the silhouette, ignored for pixels inside the triangle. Outputs
    ``signed_dist2`` [N] (+ inside, - outside, pixels²; ``_FREE`` inside a triangle with no contour
    edge, where nothing moves it) and raw ``bary`` [3, N].

    A hand-written backward: autograd on the ~40 elementwise ops costs 2-3x the forward.
    * distance: with ``q = (1 - t) a_k + t a_(k+1)`` the nearest point on the nearest edge k and
      ``r = p - q``, ``d|r|²/da_k = -2 (1 - t) r`` and ``d|r|²/da_(k+1) = -2 t r`` (the ``dt`` term
      vanishes: ``r ⊥ e`` for interior t, ``dt = 0`` when clamped).
    * barycentrics: from ``p = Σ b_j a_j``, ``∂b_i/∂a_j = -b_j ∇_p b_i`` with
      ``∇_p b_i = (-ey, ex)_(i+1) / (2 area)`` (the edge opposite corner i).
    """

    @staticmethod
    def forward(ctx, xy, consts, cx, cy, seam):
        x, y = consts[0:3], consts[3:6]
        ex, ey, inv_len2, inv_area2 = consts[6:9], consts[9:12], consts[12:15], consts[15]
        dx, dy = cx - x, cy - y  # [3, N] pixel relative to each corner
        cross = ex * dy - ey * dx  # [3, N] edge functions; corner k+2 is opposite edge k
        bary = cross[[1, 2, 0]] * inv_area2  # [3, N]
        inside = (bary[0] >= 0) & (bary[1] >= 0) & (bary[2] >= 0)  # [N]
        t = ((dx * ex + dy * ey) * inv_len2).clamp_(0, 1)  # [3, N] nearest point on each edge
        rx = dx - t * ex
        ry = dy - t * ey
        d2 = rx * rx + ry * ry  # [3, N]
        if seam is not None:
            d2 = torch.where(seam & inside, _FREE, d2)
        # nearest edge k, without a reduction over the size-3 dim (slow on CPU)
        is1 = d2[1] < d2[0]
        dist2 = torch.where(is1, d2[1], d2[0])
        is2 = d2[2] < dist2
        dist2 = torch.where(is2, d2[2], dist2)
        k = torch.where(is2, 2, is1.to(torch.int64))  # [N]
        pick = lambda a: torch.where(is2, a[2], torch.where(is1, a[1], a[0]))  # noqa: E731
        sign = inside.to(xy.dtype) * 2 - 1
        free = dist2 >= _FREE  # no contour edge: the distance is a constant
        prx, pry = torch.where(free, 0.0, pick(rx)), torch.where(free, 0.0, pick(ry))
        ctx.save_for_backward(prx, pry, pick(t), k, sign, bary, ex, ey, inv_area2)
        return sign * dist2, bary

    @staticmethod
    def backward(ctx, g_dist, g_bary):
        rx, ry, t, k, sign, bary, ex, ey, inv_area2 = ctx.saved_tensors
        n = rx.shape[0]
        grad_x = torch.zeros(3, n, dtype=rx.dtype, device=rx.device)
        grad_y = torch.zeros_like(grad_x)
        if g_dist is not None:
            weight = torch.zeros_like(grad_x)  # [3, N]: (1 - t) on corner k, t on corner k + 1
            weight.scatter_(0, k[None], (1 - t)[None])
            weight.scatter_add_(0, ((k + 1) % 3)[None], t[None])
            gd = -2.0 * g_dist * sign
            grad_x += weight * (gd * rx)
            grad_y += weight * (gd * ry)
        if g_bary is not None:
            gx = -_rows_sum(g_bary * ey[[1, 2, 0]]) * inv_area2  # [N] Σ_i g_i ∇b_i
            gy = _rows_sum(g_bary * ex[[1, 2, 0]]) * inv_area2
            grad_x -= bary * gx
            grad_y -= bary * gy
        return torch.cat([grad_x, grad_y], 0), None, None, None, None


def soft_rasterize(    vertices: torch.Tensor,  # [V, 3] world space
    faces: torch.Tensor,  # [F, 3] int64, counter-clockwise seen from outside
    attributes: torch.Tensor,  # [V, C] or [B, V, C]
    cameras,  # meshfusion.cameras.Cameras or world -> clip [B, 4, 4]
    settings: SoftRasterSettings | None = None,
    background: torch.Tensor | float = 0.0,  # [C], [B, C] or a scalar
) -> SoftRasterOutput:
    """Render soft attribute, mask and depth images; cost ∝ covered pixels (see module doc)."""
    s = settings or SoftRasterSettings()
    _check_settings(s)
    size = s.image_size
    dtype, device = vertices.dtype, vertices.device
    mvp = _mvp(cameras, dtype, device)
    batch, n_faces = mvp.shape[0], faces.shape[0]
    screen, w = _project(vertices, mvp, size)  # [B, V, 2], [B, V]
    sigma_px, cut2 = _reach(s)
    reach = math.sqrt(cut2)

    tri = screen[:, faces]  # [B, F, 3, 2]
    tri_w = w[:, faces]  # [B, F, 3]
    attr = _face_attributes(attributes, faces, batch)  # [B, F, 3, C]
    n_chan = attr.shape[-1]

    # --- per-face rows (structure of arrays: every per-pair op below is a contiguous 1-D op;
    # reductions over tiny [.., 3, 2] dims are several times slower)
    xy = tri.reshape(batch * n_faces, 3, 2).permute(2, 1, 0).reshape(6, -1)  # [6, B*F]: x0 x1 x2 y0 y1 y2
    w_safe = torch.where(tri_w > s.near, tri_w, torch.ones_like(tri_w))  # dropped faces: no inf in backward
    inv_w = (1.0 / w_safe).reshape(batch * n_faces, 3).t()  # [3, B*F]
    with torch.no_grad():  # constants of the pair geometry; _PairGeometry differentiates through them
        fx, fy = xy[:3], xy[3:]
        ex, ey = fx[[1, 2, 0]] - fx, fy[[1, 2, 0]] - fy  # [3, B*F] edge k: corner k -> k + 1
        inv_len2 = 1.0 / (ex * ex + ey * ey).clamp_min(1e-20)
        area2 = ex[0] * ey[1] - ey[0] * ex[1]  # [B*F] 2 x signed area, y down
        inv_area2 = 1.0 / torch.where(area2.abs() > 1e-12, area2, torch.ones_like(area2))
        consts = torch.cat([xy, ex, ey, inv_len2, inv_area2[None]], 0)  # [16, B*F]

    # --- candidate (pixel, triangle) pairs from dilated bounding boxes (integer work, no grad)
    with torch.no_grad():
        keep = (tri_w > s.near).all(-1).reshape(-1) & (area2.abs() > 1e-12)  # [B*F]
        seam_rows = _seams(faces, keep, area2, batch) if s.contour_only else None  # [3, B*F]
        if s.cull_backfaces:
            keep &= area2 < 0  # counter-clockwise in NDC (y up) = clockwise on screen (y down)
        lo = tri.amin(2).reshape(-1, 2) - reach  # [B*F, 2]
        hi = tri.amax(2).reshape(-1, 2) + reach
        first = torch.ceil(lo - 0.5)
        last = torch.floor(hi - 0.5)
        keep &= (first <= size - 1).all(-1) & (last >= 0).all(-1) & torch.isfinite(lo).all(-1)
        first = first.clamp(0, size - 1).long()
        last = last.clamp(-1, size - 1).long()
        count = (last - first + 1).clamp_min(0)  # [B*F, 2]
        n_pix = count[:, 0] * count[:, 1] * keep  # [B*F]
        face_id = n_pix.nonzero()[:, 0]  # [Fk] flat (b, f) ids with candidates
        per_face = n_pix[face_id]
        pair_face = torch.repeat_interleave(face_id, per_face)  # [N0] flat (b, f)
        start = torch.repeat_interleave(torch.cumsum(per_face, 0) - per_face, per_face)
        # int32 for the pixel arithmetic: integer division is several times faster than int64
        local = (torch.arange(pair_face.shape[0], device=device) - start).int()
        box = torch.cat([first, count[:, :1]], 1).int().index_select(0, pair_face)  # [N0, 3]: x0, y0, width
        row = torch.div(local, box[:, 2], rounding_mode="floor")
        px = box[:, 0] + (local - row * box[:, 2])
        py = box[:, 1] + row
        # Drop candidates farther than the reach outside one of the edge lines (the bounding-box
        # corners of slanted triangles): about half of them for small triangles.
        c0 = _gather_columns(consts, pair_face)  # [16, N0]
        cx, cy = px.to(dtype) + 0.5, py.to(dtype) + 0.5
        line = (c0[6:9] * (cy - c0[3:6]) - c0[9:12] * (cx - c0[0:3])) * torch.sign(c0[15])  # [3, N0] inside > 0
        near = line * line.abs() * c0[12:15] > -cut2  # [3, N0] signed distance² > -reach²
        near_all = near[0] & near[1] & near[2]
        sel = near_all.nonzero()[:, 0]
        pair_bf = pair_face.index_select(0, sel)  # [N]
        c = c0.index_select(1, sel)  # [16, N]
        px, py = px.index_select(0, sel).long(), py.index_select(0, sel).long()
        pixel = torch.div(pair_bf, n_faces, rounding_mode="floor") * (size * size) + py * size + px  # [N] (b, y, x)
        cx, cy = cx.index_select(0, sel), cy.index_select(0, sel)
        seam = None if seam_rows is None else seam_rows.index_select(1, pair_bf)  # [3, N]

    # --- per-pair geometry (differentiable): one gather of the rows that carry gradients
    attr_rows = attr.reshape(batch * n_faces, 3 * n_chan).t()  # [3C, B*F]
    g = _gather_columns(torch.cat([xy, inv_w, attr_rows], 0), pair_bf)  # [9 + 3C, N]
    g_xy, giw, g_attr = torch.split(g, [6, 3, 3 * n_chan], dim=0)
    signed_dist2, bary = _PairGeometry.apply(g_xy, c, cx, cy, seam)  # [N] (+ inside), [3, N]
    with torch.no_grad():
        inside = signed_dist2 > 0
        inside |= (bary[0] >= 0) & (bary[1] >= 0) & (bary[2] >= 0)  # on an edge: distance 0 counts as inside
        reached = inside | (signed_dist2 > -cut2)
    logit = signed_dist2 / sigma_px  # [N]
    coverage = torch.where(reached, torch.sigmoid(logit), torch.zeros_like(logit))  # [N] D_j(p)
    log_uncovered = torch.where(reached, -F.softplus(logit), torch.zeros_like(logit))  # [N] log(1 - D)

    bc = bary.clamp(0, 1)
    q = bc * giw  # perspective-correct interpolation: 1/w is affine on screen
    q_sum = _rows_sum(q)  # [N]
    depth = _rows_sum(bc) / q_sum  # [N] view depth (bc normalised to sum 1)
    bp = q / q_sum  # [3, N]
    attr_k = g_attr.reshape(3, n_chan, -1)  # [3, C, N]
    value = _rows_sum(bp[:, None] * attr_k).t()  # [N, C]
    z = (s.far - depth) / (s.far - s.near)  # [N] larger = closer

    # --- per-pixel aggregation
    n_pixels = batch * size * size
    with torch.no_grad():
        z_fill = torch.where(reached, z, torch.full_like(z, -1e30))
        z_max = torch.full((n_pixels,), -1e30, dtype=dtype, device=device)
        if s.aggregation == "softras":
            z_max.fill_(s.background_eps)
        z_max = z_max.scatter_reduce(0, pixel, z_fill, reduce="amax", include_self=True)
    # Un-normalised softmax weights; unreached pairs get exp(-inf) = 0 (and no inf * 0 = nan).
    shift = torch.where(reached, z - z_max[pixel], torch.full_like(z, -math.inf))
    u = coverage * torch.exp(shift / s.gamma)  # [N]
    # One scatter for all per-pixel sums (its backward is one gather): [N, C + 3] -> [B*H*W, C + 3]
    per_pair = torch.cat([u[:, None] * value, (u * depth)[:, None], u[:, None], log_uncovered[:, None]], 1)
    sums = torch.zeros(n_pixels, n_chan + 3, dtype=dtype, device=device).index_add(0, pixel, per_pair)
    num, dnum, den, log_unc = sums[:, :n_chan], sums[:, n_chan], sums[:, n_chan + 1], sums[:, n_chan + 2]
    if s.silhouette == "nearest":
        mask = coverage.new_zeros(n_pixels).scatter_reduce(0, pixel, coverage, reduce="amax", include_self=True)
    else:
        mask = 1.0 - torch.exp(log_unc)  # [B*H*W]  SoftRas eq. 4 as a sum of logs

    bg = torch.as_tensor(background, dtype=dtype, device=device)
    bg = bg.reshape(-1, 1, n_chan if bg.numel() > 1 else 1).expand(batch, size * size, n_chan).reshape(n_pixels, n_chan)
    safe_den = den.clamp_min(1e-30)
    depth_img = dnum / safe_den
    if s.aggregation == "alpha":
        image = mask[:, None] * (num / safe_den[:, None]) + (1.0 - mask[:, None]) * bg
    else:  # "softras"
        w_bg = torch.exp((s.background_eps - z_max) / s.gamma)  # [B*H*W]
        image = (num + w_bg[:, None] * bg) / (den + w_bg)[:, None]
    return SoftRasterOutput(
        image=image.reshape(batch, size, size, n_chan),
        mask=mask.reshape(batch, size, size),
        depth=depth_img.reshape(batch, size, size),
    )


def soft_rasterize_reference(
    vertices: torch.Tensor,
    faces: torch.Tensor,
    attributes: torch.Tensor,
    cameras,
    settings: SoftRasterSettings | None = None,
    background: torch.Tensor | float = 0.0,
) -> SoftRasterOutput:
    """Brute-force twin of :func:`soft_rasterize`: every pixel against every face, [B, F, H, W].

    Written independently (explicit loops over the 3 edges, dense tensors) so that the tests
    compare two implementations of the same definition. Memory ∝ B·F·H·W: tiny inputs only.
    """
    s = settings or SoftRasterSettings()
    _check_settings(s)
    size = s.image_size
    dtype, device = vertices.dtype, vertices.device
    mvp = _mvp(cameras, dtype, device)
    batch = mvp.shape[0]
    screen, w = _project(vertices, mvp, size)
    sigma_px, cut2 = _reach(s)
    tri = screen[:, faces]  # [B, F, 3, 2]
    tri_w = w[:, faces]  # [B, F, 3]
    attr = _face_attributes(attributes, faces, batch)  # [B, F, 3, C]

    ij = torch.arange(size, dtype=dtype, device=device) + 0.5
    py, px = torch.meshgrid(ij, ij, indexing="ij")  # [H, W]
    P = torch.stack([px, py], -1)[None, None]  # [1, 1, H, W, 2]
    corner = [tri[:, :, k, None, None, :] for k in range(3)]  # each [B, F, 1, 1, 2]

    def edge_fn(p0, p1):  # [B, F, H, W] (p1 - p0) x (P - p0)
        return (p1[..., 0] - p0[..., 0]) * (P[..., 1] - p0[..., 1]) - (p1[..., 1] - p0[..., 1]) * (P[..., 0] - p0[..., 0])

    def seg_dist2(p0, p1):
        ev, dv = p1 - p0, P - p0
        t = ((ev * dv).sum(-1) / (ev * ev).sum(-1)).clamp(0, 1)
        return ((dv - t[..., None] * ev) ** 2).sum(-1)

    area2 = edge_fn(corner[0], corner[1]) + edge_fn(corner[1], corner[2]) + edge_fn(corner[2], corner[0])
    b0 = edge_fn(corner[1], corner[2]) / area2
    b1 = edge_fn(corner[2], corner[0]) / area2
    b2 = edge_fn(corner[0], corner[1]) / area2
    bary = torch.stack([b0, b1, b2], -1)  # [B, F, H, W, 3]
    inside = (b0 >= 0) & (b1 >= 0) & (b2 >= 0)
    face_ok = (tri_w > s.near).all(-1)  # [B, F]
    e0, e1 = tri[:, :, 1] - tri[:, :, 0], tri[:, :, 2] - tri[:, :, 0]
    signed = e0[..., 0] * e1[..., 1] - e0[..., 1] * e1[..., 0]
    face_ok &= signed.abs() > 1e-12
    per_edge = [seg_dist2(corner[k], corner[(k + 1) % 3]) for k in range(3)]  # each [B, F, H, W]
    if s.contour_only:  # a face's edge is a seam where the face across it is drawn and turns the same way
        owners: dict[tuple[int, int], list[tuple[int, int]]] = {}
        for f, tri_idx in enumerate(faces.tolist()):
            for k in range(3):
                owners.setdefault(tuple(sorted((tri_idx[k], tri_idx[(k + 1) % 3]))), []).append((f, k))
        seam = torch.zeros(batch, faces.shape[0], 3, dtype=torch.bool, device=device)
        for pair in owners.values():
            if len(pair) == 2:
                (f, k), (g, m) = pair
                both = face_ok[:, f] & face_ok[:, g] & ((signed[:, f] < 0) == (signed[:, g] < 0))
                seam[:, f, k] |= both
                seam[:, g, m] |= both
        per_edge = [torch.where(seam[:, :, k, None, None] & inside, 1e12, per_edge[k]) for k in range(3)]
    dist2 = torch.minimum(torch.minimum(per_edge[0], per_edge[1]), per_edge[2])
    if s.cull_backfaces:
        face_ok &= signed < 0
    reached = (inside | (dist2 < cut2)) & face_ok[..., None, None]
    sign = inside.to(dtype) * 2 - 1
    D = torch.sigmoid(sign * dist2 / sigma_px) * reached  # [B, F, H, W]
    if s.silhouette == "nearest":
        mask = D.amax(dim=1)  # [B, H, W]
    else:
        mask = 1 - torch.prod(1 - D, dim=1)  # [B, H, W]  (SoftRas eq. 4, literally)

    bc = bary.clamp(0, 1)
    bc = bc / bc.sum(-1, keepdim=True)
    q = bc / tri_w[:, :, None, None, :]
    depth = 1 / q.sum(-1)  # [B, F, H, W]
    bp = q * depth[..., None]
    value = torch.einsum("bfhwk,bfkc->bfhwc", bp, attr)
    z = (s.far - depth) / (s.far - s.near)
    z = torch.where(reached, z, torch.full_like(z, -1e30))
    z_bg = torch.full_like(z[:, :1], s.background_eps if s.aggregation == "softras" else -1e30)
    z_max = torch.cat([z, z_bg], 1).amax(1, keepdim=True).detach()
    u = D * torch.exp((z - z_max) / s.gamma)  # [B, F, H, W]
    bg = torch.as_tensor(background, dtype=dtype, device=device).reshape(-1)
    bg = bg.expand(attr.shape[-1]) if bg.numel() == 1 else bg
    bg = bg.reshape(-1, 1, 1, attr.shape[-1])
    den = u.sum(1)
    fg = (u[..., None] * value).sum(1) / den.clamp_min(1e-30)[..., None]
    depth_img = (u * depth).sum(1) / den.clamp_min(1e-30)
    if s.aggregation == "alpha":
        image = mask[..., None] * fg + (1 - mask[..., None]) * bg
    else:
        w_bg = torch.exp((s.background_eps - z_max[:, 0]) / s.gamma)
        image = ((u[..., None] * value).sum(1) + w_bg[..., None] * bg) / (den + w_bg)[..., None]
    return SoftRasterOutput(image=image, mask=mask, depth=depth_img)


class SoftRasterizer:
    """Callable wrapper: ``SoftRasterizer(settings)(vertices, faces, attributes, cameras, background)``."""

    def __init__(self, settings: SoftRasterSettings | None = None):
        self.settings = settings or SoftRasterSettings()

    def __call__(self, vertices, faces, attributes, cameras, background=0.0) -> SoftRasterOutput:
        return soft_rasterize(vertices, faces, attributes, cameras, self.settings, background)
