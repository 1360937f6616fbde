"""The toy world's shapes as triangle meshes in the world frame (y up, front +z), and ground truth for prompts."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from meshfusion.toyworld.world import ALBEDO, SPHERE_MARK_CAP_Z, ToyPrompt

CUBE_SIDE = 0.8
SPHERE_RADIUS = 0.5
CYLINDER_RADIUS, CYLINDER_HEIGHT = 0.4, 0.9
CONE_RADIUS, CONE_HEIGHT = 0.45, 0.9
TORUS_MAJOR, TORUS_MINOR = 0.35, 0.15
PYRAMID_SIDE = 0.8

# Rotation about x by -90°: trimesh builds cylinders and cones along +z; the toy world wants them along +y.
_Z_TO_Y = np.array([[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]], dtype=np.float64)


def _pyramid():
    import trimesh

    h = PYRAMID_SIDE / 2
    v = np.array([[-h, -0.4, -h], [h, -0.4, -h], [h, -0.4, h], [-h, -0.4, h], [0, 0.4, 0]])
    f = np.array([[0, 1, 2], [0, 2, 3], [0, 4, 1], [1, 4, 2], [2, 4, 3], [3, 4, 0]])
    m = trimesh.Trimesh(v, f, process=True)
    m.fix_normals()
    return m


@lru_cache(maxsize=None)
def _shape_mesh_cached(shape: str, detail: int):
    import trimesh

    sections = 24 * detail
    if shape == "cube":
        m = trimesh.creation.box(extents=(CUBE_SIDE,) * 3)
    elif shape == "sphere":
        m = trimesh.creation.icosphere(subdivisions=2 + detail, radius=SPHERE_RADIUS)
    elif shape == "cylinder":
        m = trimesh.creation.cylinder(CYLINDER_RADIUS, CYLINDER_HEIGHT, sections=sections, transform=_Z_TO_Y)
    elif shape == "cone":
        m = trimesh.creation.cone(CONE_RADIUS, CONE_HEIGHT, sections=sections)
        m.apply_transform(_Z_TO_Y)
        m.apply_translation((0, -CONE_HEIGHT / 2, 0))
    elif shape == "torus":
        m = trimesh.creation.torus(TORUS_MAJOR, TORUS_MINOR, major_sections=sections, minor_sections=12 * detail)
    elif shape == "pyramid":
        m = _pyramid()
    else:
        raise ValueError(f"unknown shape {shape!r}")
    m.fix_normals()
    return m


def shape_mesh(shape: str, detail: int = 2):
    """The shape as a watertight trimesh.Trimesh (a copy). ``detail`` scales the tessellation of curved shapes."""
    return _shape_mesh_cached(shape, detail).copy()


def shading_normals(shape: str, points: np.ndarray, face_normals: np.ndarray) -> np.ndarray:
    """Analytic surface normals [N, 3] at ``points`` [N, 3] on faces with ``face_normals`` [N, 3].

    Curved parts get their true normal (so renders are smooth), flat parts their face normal.
    """
    p = points
    if shape == "sphere":
        n = p.copy()
    elif shape == "torus":  # axis z: the tube's centre circle lies in the xy-plane
        radial = p * np.array([1.0, 1.0, 0.0])
        centre = TORUS_MAJOR * radial / np.linalg.norm(radial, axis=1, keepdims=True).clip(1e-9)
        n = p - centre
    elif shape in ("cylinder", "cone"):
        side = np.abs(face_normals[:, 1]) < 0.99
        radial = p * np.array([1.0, 0.0, 1.0])
        radial = radial / np.linalg.norm(radial, axis=1, keepdims=True).clip(1e-9)
        if shape == "cylinder":
            smooth = radial
        else:  # the cone's side normal leans up by atan(R / H)
            smooth = radial * CONE_HEIGHT + np.array([0.0, CONE_RADIUS, 0.0])
        n = np.where(side[:, None], smooth, face_normals)
    else:
        n = face_normals.copy()
    return n / np.linalg.norm(n, axis=1, keepdims=True).clip(1e-9)


def mark_mask(shape: str, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Which surface points [N] carry the mark: the cube's +z face, the sphere's cap z > 0.2."""
    if shape == "cube":
        return normals[:, 2] > 0.5
    if shape == "sphere":
        return points[:, 2] > SPHERE_MARK_CAP_Z
    return np.zeros(len(points), dtype=bool)


def prompt_albedo(prompt: ToyPrompt, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Albedo [N, 3] of the prompt's object at surface points. A prompt with no colour uses white."""
    body = np.array(ALBEDO[prompt.colour or "white"])
    out = np.tile(body, (len(points), 1))
    if prompt.mark:
        out[mark_mask(prompt.shape, points, normals)] = ALBEDO[prompt.mark]
    return out


def ground_truth_mesh(prompt: ToyPrompt | str, detail: int = 3):
    """The exact ground-truth mesh of a toy prompt, with vertex colours (for evaluation)."""
    import trimesh

    if isinstance(prompt, str):
        from meshfusion.prompt import parse_toy_prompt

        prompt = parse_toy_prompt(prompt)
    m = shape_mesh(prompt.shape, detail)
    if prompt.mark and prompt.shape == "cube":
        # Split the vertices so the +z face gets its own colour without bleeding into the sides.
        m = trimesh.Trimesh(m.vertices[m.faces].reshape(-1, 3), np.arange(len(m.faces) * 3).reshape(-1, 3), process=False)
        normals = np.repeat(m.face_normals, 3, axis=0)
    else:
        normals = m.vertex_normals
    albedo = prompt_albedo(prompt, m.vertices, normals)
    m.visual.vertex_colors = (np.concatenate([albedo, np.ones((len(albedo), 1))], axis=1) * 255).round().astype(np.uint8)
    return m
