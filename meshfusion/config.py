"""Typed run configuration: one dataclass per stage plus the run, loaded from YAML presets.

Each field carries a docstring (the string literal under it); ``field_docs`` reads them from this
file's source, so they are the ``--help`` and error text (the nerfstudio ``base_config.py`` idea).
Adding an option means adding one field with a default and a docstring; loading, type checking,
``--set`` overrides, ``info`` and the resume comparison all follow from the dataclass.

Layering (later wins): ``configs/default.yaml`` -> ``configs/<preset>.yaml`` -> ``--config FILE`` ->
``--set a.b=value`` items. An unknown key is a UserError naming the nearest valid key.

No torch here: ``meshfusion --help`` must stay instant.
"""

from __future__ import annotations

import ast
import dataclasses
import difflib
import functools
import inspect
import math
import types
import textwrap
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from meshfusion.errors import UserError

CONFIGS_DIR = Path(__file__).resolve().parent.parent / "configs"
"""The top-level ``configs/`` folder of the (editable) install."""


@dataclass
class Stage1Config:
    """Stage 1: a coarse NeRF trained by score distillation (DreamFusion, Poole et al. 2022)."""

    steps: int = 1000
    """Optimisation steps (SDS updates)."""
    resolution: int = 32
    """Render resolution in pixels (square); renders are resized to the prior's resolution."""
    grid_res: int = 33
    """Final voxel-grid vertices per axis (2^k + 1); the grid grows to it from grid_res_start."""
    grid_res_start: int = 17
    """Voxel-grid vertices per axis at the start (coarse-to-fine)."""
    grow_at: float = 0.3
    """Fraction of the steps after which the grid grows from grid_res_start to grid_res."""
    n_samples: int = 48
    """Samples per ray."""
    views_per_step: int = 4
    """Random cameras (renders) per SDS step; the SDS gradient is their mean."""
    lr: float = 0.05
    """Adam learning rate of the voxel grids (decays to lr_final_ratio · lr)."""
    lr_final_ratio: float = 0.2
    """The learning rate at the last step, as a fraction of lr (exponential decay)."""
    guidance_scale: float = 10.0
    """Classifier-free guidance scale of the SDS gradient (at the first step). 10 since the
    thirty-sixth session (20 before): guidance pulls the true shape away from itself, about in
    proportion to (g - 1) (bench/bench_sds_bias.py: cones lower and taller, spheres smaller), and
    the shape is set in the early steps; at 1 from the first step nothing forms."""
    guidance_scale_final: float | None = 2.0
    """Guidance scale at the last step, reached by linear annealing from guidance_scale (null: constant).
    10 -> 2 since the thirty-sixth session (20 -> 7.5 before): over the 42 plain prompts (default,
    seed 0) stage 1's mean Chamfer-L1 0.0205 -> 0.0195 and successes 32 -> 34 (the white torus keeps
    its hole); cubes and pyramids are all sharp after stage 3 (docs/stage1_experiments.md). The fast
    preset keeps a constant 20 (not measured with annealing)."""
    t_min: float = 0.2
    """Lower end of the diffusion time range t ~ U(t_min, t_max) (fractions of the 1000 steps)."""
    t_max: float = 0.98
    """Upper end of the time range at the start."""
    t_max_final: float = 0.6
    """Upper end of the time range at the last step (linear annealing from t_max)."""
    sds_weighting: str = "sds"
    """w(t) of the SDS gradient: sds (1 - alphas_cumprod, DreamFusion), uniform or snr."""
    grad_clip: float = 0.0
    """Clip each image's SDS gradient norm to this (0: no clipping)."""
    view_prompts: bool = True
    """Append the view word (front/side/back/overhead) of each camera to the prompt (DreamFusion §3.2)."""
    body_first_fraction: float = 0.0
    """The first fraction of the steps use the prompt without its mark ("a white cube" for "a white cube with a red front"; toy prior only), the rest the full prompt. 0 (since the eighteenth session): with prior D the full prompt from the first step paints the mark, on the front in 9 of 10 default seeds after stage 2; drawing the body first for 20% or 70% of the steps left the mark unpainted in every seed tried (docs/stage1_experiments.md). Kept for priors whose marked samples have no shape (the second prior's were blown-out blobs, and a shape drawn from them was a slab)."""
    camera_condition: bool = True
    """Give the toy prior the continuous camera too (MVDream-style); text-only priors ignore it."""
    albedo_probability: float = 0.2
    """Probability that a step renders unshaded albedo (else shaded, see textureless_probability)."""
    textureless_probability: float = 0.0
    """Probability of a textureless (white, shaded) render (DreamFusion §3.2; the toy prior never saw white versions of coloured prompts)."""
    background_max: float = 1.0
    """Brightest grey of the random backgrounds, drawn from U[0.25, background_max] (toyworld.md's range is 1.0). Darker backgrounds help white objects start from a light blob (docs/stage1_experiments.md)."""
    dark_background_fraction: float = 0.3
    """For this fraction of the steps from the start, backgrounds are capped at 0.4 grey, so a white object stands out from them while its shape forms; later steps use the full range."""
    lambda_opacity: float = 0.1
    """Weight of the opacity sparsity loss (at the first step). Light, so thin parts (a torus's tube) are not eroded; the frame-fill cap bounds bulky objects instead."""
    lambda_opacity_final: float | None = None
    """Weight of the opacity sparsity loss at the last step, reached by linear annealing from lambda_opacity (null: constant)."""
    lambda_frame_fill: float = 1.0
    """Weight of the frame-fill cap: a penalty on the batch's mean silhouette area (scaled to distance 2.3) above frame_fill_max; 0 turns it off."""
    frame_fill_max: float = 0.36
    """The frame-fill cap (0..1). The toy world's largest object, the cube, fills 0.37 of a 32² view from distance 2.3 on average (0.33 hollowed the cube out)."""
    lambda_entropy: float = 0.1
    """Weight of the entropy loss on the accumulated alpha (pushes alpha to 0 or 1; it ramps in over
    the first half of the run). 0.1 since the thirty-ninth session (0.3 before; fast keeps 0.3). It
    makes every silhouette pixel above half alpha opaque, so it also makes solid what the guided
    score draws a little too low: at 0.3 the skirt under a cone grew denser to the last step. Over
    the 42 plain prompts (default, seed 0) stage 1 succeeds on 38 at 0.1 against 35 at 0.3, and the
    final meshes score about the same (mean 0.0142 against 0.0138; docs/stage1_experiments.md)."""
    lambda_orientation: float = 0.05
    """Weight of DreamFusion's orientation loss (normals facing away from the camera)."""
    lambda_tv: float = 0.02
    """Weight of the total variation of the density grid."""
    blob_density: float = 2.0
    """Strength of the initial centred density blob (DreamFusion appendix A.2): raw density += blob_density · (1 − ‖x‖ / blob_radius). With 5 the blob is opaque and SDS cannot thin it, so a torus's hole never opens; 2 with 600 steps opens it (genus 1), and dark early backgrounds (dark_background_fraction) keep white objects from failing (docs/stage1_experiments.md)."""
    blob_radius: float = 0.5
    """Radius of the initial density blob, world units."""
    close_tunnels: int = 2
    """Before meshing, fill tunnels and slits narrower than about twice this many voxels (a morphological closing of the solid; 0: off). A torus's hole is wider and stays."""
    fill_unseen_colours: bool = True
    """Give the mesh's vertices that no camera of the run's distribution sees (a cube's bottom) the colour of the seen surface around them, by harmonic interpolation over the mesh (meshfusion.mesh.unseen_colours); SDS leaves their colour as it was before the run."""
    inject_nan_at: int = -1
    """Test hook of the stability suite: poison the density with NaN after this step (-1: never)."""
    checkpoint_every: int = 100
    """Checkpoint every N steps (and at the end)."""


@dataclass
class Stage2Config:
    """Stage 2: a deformable tetrahedral surface (DMTet) refined through a soft rasterizer (Magic3D)."""

    steps: int = 200
    """Optimisation steps (SDS updates of the SDF, vertex offsets and colour field). 200 of 8 cameras on a 32³ grid since the fortieth session, the quality preset's stage 2 until then (default had 120 of 4 on 24³): over the 42 plain prompts (seed 0, the thirty-ninth session's default stage-1 meshes) the mean Chamfer-L1 after stages 2 and 3 went from 0.0142 to 0.0111, better on 36 and worse on 4, all 42 succeed (41 before), the stage-2 target (−30% and ≤ 0.015) is met on 19 (10 before), and every cube and pyramid has normal consistency ≥ 0.95; stage 2 takes about 55 s on one core instead of 17 s. 300 steps, 12 cameras or a 96-pixel raster were no better on the core prompts, and a 24³ grid with 200 of 8 was worse over the 42 (0.0117, 14 of 42) (docs/stage2_experiments.md)."""
    resolution: int = 64
    """Soft-rasterizer resolution in pixels (renders are resized to the prior's resolution)."""
    tet_grid: Literal["regular", "adaptive"] = "regular"
    """Tetrahedral grid: "regular" (a cube split into tets) or "adaptive" (pytetwild around the stage-1 surface)."""
    tet_res: int = 32
    """Regular grid: cubes per axis over stage 1's occupied box (6 tets each). 32 (197k tets) since the fortieth session, with 200 steps of 8 cameras (see ``steps``): over the 42 plain prompts 32 gave 0.0111 and 24 gave 0.0117 after stage 3. At 120 steps of 4 cameras 24 was the better one (fourteenth session: 16 / 20 / 24 / 32 gave 0.0237 / 0.0221 / 0.0215 / 0.0226 on the bench's 9 default fixtures, docs/bench_tetgrid.md)."""
    fine_edge: float = 0.08
    """Adaptive grid: target tet edge length near the stage-1 surface, world units. 0.08 (26k tets) since the twenty-first session: through stages 2 and 3 on 8 default fixtures × 3 seeds it gave a final Chamfer-L1 of 0.0195, against 0.0191 for the regular 24³ grid (83k tets) and 0.0203 for the regular 16³ (25k); the old 0.035 (107k tets) was no better than the regular 24³ grid in the fourteenth session's single-seed run (docs/bench_tetgrid.md)."""
    coarse_edge: float = 0.2
    """Adaptive grid: target tet edge length far from the surface, world units."""
    sdf_init: Literal["mesh", "density"] = "mesh"
    """Initial SDF: "mesh" (signed distance to stage 1's coarse mesh: stage 2 starts from stage 1's surface) or "density" (log threshold − log density, Magic3D)."""
    views_per_step: int = 8
    """Random cameras (renders) per SDS step (8 since the fortieth session, 4 before; see ``steps``)."""
    lr: float = 0.08
    """Learning rate of the SDF and vertex offsets (decays to 0.3 · lr). Raised from 0.01 once the rasterizer had no seams: on the bench's 9 default fixtures (seed 0) 0.01 / 0.02 / 0.04 / 0.08 gave a mean Chamfer-L1 of 0.0281 / 0.0263 / 0.0239 / 0.0230 and a normal consistency of 0.900 / 0.902 / 0.896 / 0.876 with 10 smoothing iterations; 0.08 with 20 gave 0.0230 / 0.893 (docs/stage2_experiments.md)."""
    optimizer: Literal["adam", "uniform_adam"] = "adam"
    """Optimizer of the SDF and vertex offsets: "adam", or "uniform_adam" (one step size per tensor, meshfusion.optim)."""
    colour_lr: float = 0.02
    """Adam learning rate of the colour field."""
    guidance_scale: float = 3.0
    """Classifier-free guidance scale of the SDS gradient. 3 since the thirty-seventh session (7.5
    before): guidance pulls the true shape away from itself, about in proportion to (g - 1)
    (bench/bench_sds_bias.py: spheres smaller, cones lower and taller), and stage 2 only refines a
    shape that is already there. On the 42 plain prompts' default stage-1 folders (seed 0), after
    stages 2 and 3, 7.5 / 3 / 1 gave a mean Chamfer-L1 of 0.0166 / 0.0159 / 0.0159 and 34 / 39 / 38
    successes (docs/stage2_experiments.md). The fast preset keeps 7.5."""
    t_min: float = 0.02
    """Lower end of the diffusion time range (refinement uses smaller t than stage 1)."""
    t_max: float = 0.4
    """Upper end of the diffusion time range at the start. 0.4 since the thirty-second session (0.6 before): on default stage-1 meshes (seed 0) 0.6 → 0.4 took the mean Chamfer-L1 after stages 2 and 3 from 0.0192 to 0.0174 on the 9 core prompts, where it was chosen, but only from 0.0197 to 0.0195 over all 42 plain prompts (better on 20, worse on 22: pyramids and tori gain, cones, cylinders and spheres lose); it was kept for the pyramids' normal consistency (≥ 0.95 on 4 of 7, none before). The fast preset keeps 0.6, which its coarser stage 1 did better with (docs/stage2_experiments.md)."""
    t_max_final: float = 0.2
    """Upper end of the time range at the last step (linear annealing; 0.3 before the thirty-second session)."""
    view_prompts: bool = True
    """Append each camera's view word to the prompt (DreamFusion §3.2)."""
    camera_condition: bool = True
    """Give the toy prior the continuous camera too; text-only priors ignore it."""
    sigma_start: float = 3e-5
    """Soft-rasterizer blur (SoftRas sigma, NDC units squared: 3e-5 is 0.17 px at 64 px) at the start; annealed to sigma_end (coarse to fine). A wider blur shrinks every object a little (docs/stage2_experiments.md)."""
    sigma_end: float = 3e-6
    """Soft-rasterizer blur at the last step."""
    silhouette: Literal["union", "nearest"] = "union"
    """How the soft rasterizer makes a pixel's silhouette from the triangles' coverages: "union" (SoftRas' 1 − Π(1 − D)) or "nearest" (the largest D); see meshfusion.render.soft_rasterizer."""
    max_deformation: float = 0.5
    """Vertex offsets are bounded by this fraction of the local tet edge length (DMTet)."""
    lambda_normal: float = 0.05
    """Weight of the normal consistency loss between adjacent faces."""
    lambda_laplacian: float = 0.5
    """Weight of the uniform Laplacian smoothing loss on the surface vertices."""
    grad_smoothing: int = 20
    """Diffuse the gradient of the SDF and the vertex offsets (SDS and regularisers together) over this many steps of the tet grid's edges before each Adam step (0: off; see geometry.tetgrid.smooth_on_edges). 20 with lr 0.08 keeps the surface as smooth as 10 did at lr 0.04."""
    lambda_sdf_sign: float = 0.01
    """Weight of the SDF sign regulariser on crossing grid edges (Fantasia3D / Magic3D)."""
    lambda_volume: float = 0.0
    """Weight of the volume the surface encloses (world units cubed): a push inwards everywhere, which SDS resists only where the cameras see the surface (0: off). Tried against the cone's skirt below its base: on 12 default prompts at 1.0 the mean Chamfer-L1 after stage 3 was 0.0258 against 0.0254, worse on all 3 cubes, the skirt kept (docs/stage2_experiments.md)."""
    denoise_iterations: int = 0
    """Smooth the final surface with this many rounds of bilateral normal filtering and as many of the vertex update (0: off; meshfusion.mesh.denoise): flat and evenly curved parts lose SDS's bumps, creases are kept, and no vertex move may make the surface cross itself. Off by default: at 20, over 34 default prompts, normal consistency after stage 3 rose from 0.901 to 0.913 at the same mean Chamfer-L1 (0.0226), but on 3 of them stage 3's simplified meshes crossed themselves and it kept 2,700 to 11,000 faces (docs/stage2_experiments.md)."""
    denoise_sigma_normal: float = 0.2
    """How different (|n_i − n_j|) two neighbouring faces' normals may be and still be smoothed together: about 0.2 smooths bumps of up to ~12° and keeps a cube's 90° edges."""
    fill_unseen_colours: bool = True
    """As stage 1's: the vertices no camera sees get the colour of the seen surface around them. Without it stage 3 split faces along the colours of the unseen bottoms: over the 43 default prompts of the thirty-third session 268 faces on average after stages 1+2+3 against 232 with it, a pyramid's 98 against 7 (docs/stage3_colour.md)."""
    checkpoint_every: int = 40
    """Checkpoint every N steps (and at the end)."""


@dataclass
class Stage3Config:
    """Stage 3: clean, repair and simplify the mesh into a manifold, coloured triangle mesh."""

    max_error: float = 0.01
    """Largest allowed surface deviation of the simplified mesh, as a fraction of the bounding-box diagonal.
    1% sits below what SDS resolves with the toy prior (stage 1's Chamfer-L1 is about 3% of the
    diagonal): on the bench's 9 default stage-1 meshes it kept a median 2.4× fewer faces than 0.5%
    at the same Chamfer-L1 (±0.0003 per prompt)."""
    max_faces: int | None = None
    """Upper bound on the face count after simplification (null: only max_error limits it)."""
    min_component_fraction: float = 0.02
    """Drop connected components whose area is below this fraction of the largest component's."""
    flatten_planes: bool = True
    """Find the flat sides of the mesh (a cube's, a pyramid's, a cylinder's caps), put their vertices
    onto their planes and simplify again (meshfusion.mesh.planar). SDS leaves flat sides bumpy by
    more than max_error, so without this a cube keeps hundreds of triangles. Curved surfaces are
    left as they are."""
    planar_angle_deg: float = 20.0
    """A flat side's faces have (smoothed) normals within this angle of the side's mean normal."""
    planar_max_move: float = 0.05
    """Flattening moves no vertex further than this fraction of the bounding-box diagonal."""
    polyhedron_from_planes: bool = True
    """Where four or more flat sides close a convex polyhedron (a box, a wedge) whose mean distance
    to the mesh is within max_error (1% where max_error is tighter), and no point farther than twice planar_max_move, that
    polyhedron is the result: a box's geometry ends with 12 triangles, its edges and corners sharp,
    where flattening left SDS's rounded edges and corners with 82–240 faces; one more plane through
    the surface no flat side covers may close it (a rounded-off bottom). Its mean distance keeps
    that bound, but single points may differ by up to twice planar_max_move: a small knob on a box
    is lost (turn this off for such meshes). Needs flatten_planes (docs/stage3_flatten.md)."""
    refit_vertices: bool = True
    """After simplification, move the vertices (faces unchanged) so that the simplified surface lies
    on the dense one on average instead of inside it (meshfusion.mesh.refit; vertices on a flat side
    stay on its plane; the polyhedron is left as it is). Simplification's chords put a 290-face sphere
    about 0.0015 inside stage 2's mesh; refitted, it is about as near the truth as stage 2's mesh. On
    the 42 default stage-2 meshes of two seeds (the fortieth and forty-first sessions') it lowered
    Chamfer-L1 after stage 3 by 0.0004 on average, on 23 and 24 prompts by more than 0.0001, and
    raised it on 1 (by 0.0001) and none (docs/stage3_flatten.md)."""


@dataclass
class RunConfig:
    """Everything that determines a run besides the prompt."""

    seed: int = 0
    """Random seed; same seed and thread count give the same mesh, also across an interrupted and resumed run."""
    device: str = "cpu"
    """Torch device: "cpu" or "cuda" (or "cuda:N")."""
    threads: int = 1
    """CPU threads for torch (results are reproducible for a fixed thread count; at these sizes 2 threads were no faster than 1)."""
    prior: str = "toy"
    """2D diffusion prior: "toy" (the embedded toy-world prior, no downloads), "sd:DIR" (a local Stable Diffusion folder) or "if:DIR" (DeepFloyd IF stage I)."""
    prior_dtype: str = "auto"
    """Diffusers priors: auto (fp32 on CPU, fp16 on CUDA), fp32, fp16 or bf16 (fp16/bf16 on CUDA only)."""
    prior_attention_slicing: bool = False
    """Diffusers priors: compute attention in slices (less memory, a little slower)."""
    prior_cpu_offload: bool = False
    """Diffusers priors: keep each model on the CPU until it runs (CUDA only, needs accelerate)."""
    prior_negative_prompt: str = ""
    """Diffusers priors: the negative prompt of classifier-free guidance."""
    prior_perp_neg: bool = False
    """Diffusers priors: Perp-Neg view guidance against the Janus problem (4 UNet calls per render instead of 2)."""
    report: bool = True
    """Write DIR/report.html and DIR/eval.json when the run ends (previews, loss curves, timings and, for toy prompts, the accuracy; a few seconds)."""
    stage1: Stage1Config = field(default_factory=Stage1Config)
    """Stage 1 settings (coarse NeRF)."""
    stage2: Stage2Config = field(default_factory=Stage2Config)
    """Stage 2 settings (DMTet refinement)."""
    stage3: Stage3Config = field(default_factory=Stage3Config)
    """Stage 3 settings (mesh cleanup)."""


RESUME_MAY_DIFFER: frozenset[str] = frozenset(
    {
        "stage1.steps",
        "stage2.steps",
        "stage1.checkpoint_every",
        "stage2.checkpoint_every",
        "report",
    }
)
"""Keys that may differ between the stored config and the one a resume asks for (step counts, the report)."""


# --- introspection ------------------------------------------------------------------------------


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """Field name -> the docstring written under it in the class body."""
    try:
        source = inspect.getsource(cls)
    except (OSError, TypeError):
        return {}
    body = ast.parse(textwrap.dedent(source)).body[0]
    docs: dict[str, str] = {}
    stmts = body.body  # type: ignore[attr-defined]
    for node, nxt in zip(stmts, stmts[1:]):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(nxt, ast.Expr)
            and isinstance(nxt.value, ast.Constant)
            and isinstance(nxt.value.value, str)
        ):
            docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def flat_fields(cls: type = RunConfig, prefix: str = "") -> dict[str, tuple[Any, str]]:
    """Dotted key -> (type, docstring) for every leaf option, e.g. ``"stage1.steps" -> (int, "...")``."""
    out: dict[str, tuple[Any, str]] = {}
    docs = field_docs(cls)
    for f in dataclasses.fields(cls):
        tp = _hints(cls)[f.name]
        key = prefix + f.name
        if dataclasses.is_dataclass(tp):
            out.update(flat_fields(tp, key + "."))
        else:
            out[key] = (tp, docs.get(f.name, ""))
    return out


def type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin is Literal:
        return " | ".join(repr(a) for a in typing.get_args(tp))
    if origin in (typing.Union, types.UnionType):
        return " | ".join("null" if a is type(None) else type_name(a) for a in typing.get_args(tp))
    return getattr(tp, "__name__", str(tp))


def nearest_key(key: str, valid: list[str]) -> str:
    """The valid key closest to ``key`` (difflib ratio), also matching on the last component."""
    best = difflib.get_close_matches(key, valid, n=1, cutoff=0.0)
    leaf = key.rsplit(".", 1)[-1]
    by_leaf = difflib.get_close_matches(leaf, [v.rsplit(".", 1)[-1] for v in valid], n=1, cutoff=0.8)
    if by_leaf and (not best or difflib.SequenceMatcher(None, key, best[0]).ratio() < 0.8):
        candidates = [v for v in valid if v.rsplit(".", 1)[-1] == by_leaf[0]]
        best = difflib.get_close_matches(key, candidates, n=1, cutoff=0.0) or candidates[:1]
    return best[0] if best else valid[0]


def check_value(key: str, tp: Any, value: Any, where: str) -> Any:
    """Type-check ``value`` for the field ``key`` of type ``tp``; returns the (possibly widened) value."""

    def bad() -> UserError:
        return UserError(f"{where}: {key} must be {type_name(tp)}, got {value!r}")

    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        for a in args:
            if a is type(None):
                continue
            try:
                return check_value(key, a, value, where)
            except UserError:
                pass
        raise bad()
    if origin is Literal:
        if value in typing.get_args(tp):
            return value
        raise bad()
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise bad()
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise bad()
    if tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        if isinstance(value, str):  # YAML 1.1 reads an exponent without a dot (3e-6) as a string
            try:
                number = float(value)
            except ValueError:
                raise bad() from None
            if math.isfinite(number):
                return number
        raise bad()
    if tp is str:
        if isinstance(value, str):
            return value
        raise bad()
    raise bad()


# --- dict <-> dataclass -------------------------------------------------------------------------


def config_to_dict(cfg: Any) -> dict[str, Any]:
    """Nested plain dict (JSON/YAML-able) of a config dataclass."""
    return dataclasses.asdict(cfg)


def _flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def flat_dict(cfg: RunConfig) -> dict[str, Any]:
    """Dotted key -> value."""
    return _flatten(config_to_dict(cfg))


RETIRED_KEYS: dict[str, Any] = {"stage2.lambda_mask": 0.0, "stage2.lr_warmup_fraction": 0.0}
"""Keys that were removed, with the value at which they did nothing: run folders written before keep
resuming when they hold that value (stage2.lambda_mask was never read by stage 2; a learning-rate
warm-up, stage2.lr_warmup_fraction, was tried in the twentieth session and removed)."""


def _apply(cfg: Any, data: dict[str, Any], where: str, prefix: str = "") -> None:
    """Apply a nested mapping onto the dataclass ``cfg`` in place, checking keys and types."""
    if not isinstance(data, dict):
        raise UserError(f"{where}: expected a mapping of config keys, got {type(data).__name__}")
    valid = list(flat_fields(RunConfig))
    hints = _hints(type(cfg))
    for name, value in data.items():
        key = f"{prefix}{name}"
        if key in RETIRED_KEYS and value == RETIRED_KEYS[key]:
            continue
        if not isinstance(name, str) or name not in hints:
            raise UserError(
                f"{where}: unknown config key '{key}' (did you mean '{nearest_key(str(key), valid)}'?)"
            )
        tp = hints[name]
        if dataclasses.is_dataclass(tp):
            if value is None:
                continue
            if not isinstance(value, dict):
                raise UserError(f"{where}: '{key}' is a section; give it keys, e.g. {key}.{dataclasses.fields(tp)[0].name}")
            _apply(getattr(cfg, name), value, where, key + ".")
        else:
            setattr(cfg, name, check_value(key, tp, value, where))


def config_from_dict(data: dict[str, Any], where: str = "config") -> RunConfig:
    """Build a RunConfig from a nested dict (missing keys keep their defaults; unknown keys are an error)."""
    cfg = RunConfig()
    _apply(cfg, data, where)
    validate_config(cfg, where)
    return cfg


def validate_config(cfg: RunConfig, where: str = "config") -> None:
    """Range checks that types cannot express."""
    for key, value in flat_dict(cfg).items():
        leaf = key.rsplit(".", 1)[-1]
        if leaf in ("steps", "resolution", "grid_res", "views_per_step", "tet_res", "checkpoint_every"):
            if value < 1:
                raise UserError(f"{where}: {key} must be at least 1, got {value}")
        if leaf in ("lr", "max_error") and value <= 0:
            raise UserError(f"{where}: {key} must be positive, got {value}")
    if not 0.0 <= cfg.stage1.t_min < cfg.stage1.t_max <= 1.0:
        raise UserError(f"{where}: need 0 <= stage1.t_min < stage1.t_max <= 1, got {cfg.stage1.t_min}, {cfg.stage1.t_max}")
    if not 0.0 <= cfg.stage1.body_first_fraction <= 1.0:
        raise UserError(f"{where}: stage1.body_first_fraction must be in [0, 1], got {cfg.stage1.body_first_fraction}")
    if not 0.0 <= cfg.stage1.dark_background_fraction <= 1.0:
        raise UserError(f"{where}: stage1.dark_background_fraction must be in [0, 1], got {cfg.stage1.dark_background_fraction}")
    if not 0.25 <= cfg.stage1.background_max <= 1.0:
        raise UserError(f"{where}: stage1.background_max must be in [0.25, 1], got {cfg.stage1.background_max}")
    if cfg.stage1.close_tunnels < 0:
        raise UserError(f"{where}: stage1.close_tunnels must be 0 or more, got {cfg.stage1.close_tunnels}")
    if cfg.stage2.grad_smoothing < 0:
        raise UserError(f"{where}: stage2.grad_smoothing must be 0 or more, got {cfg.stage2.grad_smoothing}")
    if cfg.stage3.max_faces is not None and cfg.stage3.max_faces < 4:
        raise UserError(f"{where}: stage3.max_faces must be at least 4 (or null), got {cfg.stage3.max_faces}")
    dev = cfg.device
    if not (dev == "cpu" or dev == "cuda" or (dev.startswith("cuda:") and dev[5:].isdigit())):
        raise UserError(f"{where}: device must be cpu, cuda or cuda:N, got {dev!r}")


# --- loading ------------------------------------------------------------------------------------


def available_presets() -> list[str]:
    return sorted(p.stem for p in CONFIGS_DIR.glob("*.yaml"))


def _read_yaml(path: Path, what: str) -> dict[str, Any]:
    import yaml

    try:
        text = Path(path).read_text()
    except FileNotFoundError:
        raise UserError(f"{what} not found: {path}") from None
    except IsADirectoryError:
        raise UserError(f"{what} is a folder, not a YAML file: {path}") from None
    except OSError as e:
        raise UserError(f"cannot read {what} {path}: {e.strerror}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        first = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise UserError(f"{what} {path} is not valid YAML ({first})") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise UserError(f"{what} {path} must be a mapping of config keys")
    return data


def parse_override(item: str) -> tuple[str, Any]:
    """``"stage1.steps=300"`` -> ``("stage1.steps", 300)``; the value is parsed as a YAML scalar."""
    import yaml

    key, sep, raw = item.partition("=")
    key = key.strip()
    if not sep or not key or any(not part.isidentifier() for part in key.split(".")):
        raise UserError(f"malformed --set '{item}': expected key=value, e.g. --set stage1.steps=300")
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError:
        value = raw
    if isinstance(value, (dict, list)):
        raise UserError(f"malformed --set '{item}': the value must be a single number, word or true/false")
    return key, value


def apply_overrides(cfg: RunConfig, overrides: list[str]) -> RunConfig:
    """Apply ``--set key=value`` items to a copy of ``cfg``."""
    cfg = config_from_dict(config_to_dict(cfg))
    fields_ = flat_fields(RunConfig)
    valid = list(fields_)
    for item in overrides:
        key, value = parse_override(item)
        sections = {k.split(".")[0] for k in fields_ if "." in k}
        if key in sections:
            first = next(k for k in fields_ if k.startswith(key + "."))
            raise UserError(f"--set: '{key}' is a section; set one of its keys, e.g. --set {first}=...")
        if key not in fields_:
            raise UserError(f"--set: unknown config key '{key}' (did you mean '{nearest_key(key, valid)}'?)")
        tp = fields_[key][0]
        raw = item.partition("=")[2].strip()
        optional = type(None) in typing.get_args(tp)
        if optional and raw.lower() in ("none", "null", "~"):
            value = None
        elif tp is str and value is not None and not isinstance(value, str):
            # A str field given a bare number ("--set prior=123") keeps the text the user typed.
            value = raw
        *path, leaf = key.split(".")
        target: Any = cfg
        for part in path:
            target = getattr(target, part)
        setattr(target, leaf, check_value(key, tp, value, "--set"))
    validate_config(cfg, "--set")
    return cfg


def load_config(preset: str | None, config_file: Path | None, overrides: list[str]) -> RunConfig:
    """default.yaml, then the preset's overrides, then ``config_file``, then ``--set`` items."""
    cfg = RunConfig()
    default = CONFIGS_DIR / "default.yaml"
    if default.exists():
        _apply(cfg, _read_yaml(default, "default config"), str(default))
    if preset is not None and preset != "default":
        path = CONFIGS_DIR / f"{preset}.yaml"
        if not path.is_file() or "/" in preset or preset.startswith("."):
            raise UserError(f"unknown preset '{preset}' (choose from: {', '.join(available_presets())})")
        _apply(cfg, _read_yaml(path, "preset"), f"preset {preset}")
    if config_file is not None:
        _apply(cfg, _read_yaml(Path(config_file), "config file"), str(config_file))
    validate_config(cfg, "config")
    return apply_overrides(cfg, overrides)


def config_diff(a: RunConfig, b: RunConfig) -> list[str]:
    """Dotted keys whose values differ between two configs, sorted."""
    fa, fb = flat_dict(a), flat_dict(b)
    return sorted(k for k in fa.keys() | fb.keys() if fa.get(k) != fb.get(k))


def resume_conflicts(stored: RunConfig, requested: RunConfig) -> list[str]:
    """Keys that differ and may not differ on resume (everything outside RESUME_MAY_DIFFER)."""
    return [k for k in config_diff(stored, requested) if k not in RESUME_MAY_DIFFER]


def describe_options() -> str:
    """Every option with its type, default and docstring (for ``--help``)."""
    defaults = flat_dict(RunConfig())
    lines = []
    for key, (tp, doc) in flat_fields(RunConfig).items():
        lines.append(f"  {key} ({type_name(tp)}, default {defaults[key]!r}): {doc}")
    return "\n".join(lines)
