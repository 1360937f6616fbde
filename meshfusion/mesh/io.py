"""Reading and writing meshes (issue 3 items 4, 5, 7). Bad input -> MeshInputError (one line).

trimesh is imported lazily so that `meshfusion --help` stays instant.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from meshfusion.atomic import atomic_write_bytes, is_writable_dir
from meshfusion.errors import UserError

READ_EXTENSIONS = (".obj", ".ply", ".stl", ".glb", ".gltf", ".off")
WRITE_EXTENSIONS = (".glb", ".obj", ".ply")
MAX_FACES = 5_000_000


class MeshInputError(UserError):
    """A mesh file that cannot be read or written, or a mesh that cannot be cleaned."""


def _one_line(e: BaseException) -> str:
    s = str(e).strip().splitlines()
    return (s[0] if s else type(e).__name__)[:200]


def _color_of(geom) -> np.ndarray | None:
    """[V, 4] uint8 vertex colours of one trimesh geometry (texture and face colours converted)."""
    vis = geom.visual
    kind = getattr(vis, "kind", None)
    if kind is None:
        return None
    try:
        if kind == "texture":
            vis = vis.to_color()  # samples the texture at each vertex's UV
        c = np.asarray(vis.vertex_colors, dtype=np.uint8)
    except Exception:  # noqa: BLE001 - colour is optional; geometry is what must survive
        return None
    return c if c.shape == (len(geom.vertices), 4) else None


def load_mesh(path) -> "trimesh.Trimesh":  # noqa: F821
    """Read OBJ, PLY, STL, GLB/glTF or OFF into one Trimesh (a scene is concatenated with its
    transforms applied); vertex colours kept, texture/face colours converted to vertex colours."""
    import trimesh

    path = Path(path)
    ext = path.suffix.lower()
    if not path.exists():
        raise MeshInputError(f"no such file: {path}")
    if path.is_dir():
        raise MeshInputError(f"is a directory, not a mesh file: {path}")
    if ext not in READ_EXTENSIONS:
        raise MeshInputError(f"unsupported mesh extension {ext or '(none)'!r} for {path.name} (supported: {', '.join(READ_EXTENSIONS)})")
    if path.stat().st_size == 0:
        raise MeshInputError(f"empty file: {path}")
    try:
        loaded = trimesh.load(str(path), file_type=ext[1:], process=False, force=None)
    except Exception as e:  # noqa: BLE001 - any parser failure is a user's bad file
        raise MeshInputError(f"could not read {path.name} as {ext[1:].upper()}: {_one_line(e)}") from None
    if isinstance(loaded, trimesh.Scene):
        geoms = []
        for name in loaded.graph.nodes_geometry:
            transform, geom_name = loaded.graph[name]
            g = loaded.geometry.get(geom_name)
            if isinstance(g, trimesh.Trimesh) and len(g.faces):
                g = g.copy()
                g.apply_transform(transform)
                geoms.append(g)
    elif isinstance(loaded, trimesh.Trimesh):
        geoms = [loaded] if len(loaded.faces) else []
    else:
        geoms = []
    if not geoms:
        if isinstance(loaded, trimesh.PointCloud) or (isinstance(loaded, trimesh.Trimesh) and len(loaded.vertices)):
            raise MeshInputError(f"{path.name} has vertices but no faces (a point cloud?); a triangle mesh is needed")
        raise MeshInputError(f"{path.name} contains no triangle mesh")
    n_faces = sum(len(g.faces) for g in geoms)
    if n_faces > MAX_FACES:
        raise MeshInputError(f"{path.name} has {n_faces:,} faces; at most {MAX_FACES:,} are supported (decimate it first)")
    colors = [_color_of(g) for g in geoms]
    has_color = any(c is not None for c in colors)
    verts = np.concatenate([np.asarray(g.vertices, dtype=np.float64) for g in geoms])
    offsets = np.cumsum([0] + [len(g.vertices) for g in geoms[:-1]])
    faces = np.concatenate([np.asarray(g.faces, dtype=np.int64) + o for g, o in zip(geoms, offsets)])
    if not np.isfinite(verts).all():
        raise MeshInputError(f"{path.name} has NaN or infinite vertex coordinates")
    if faces.min() < 0 or faces.max() >= len(verts):
        raise MeshInputError(f"{path.name} has faces that index missing vertices")
    vc = None
    if has_color:
        grey = np.array([200, 200, 200, 255], dtype=np.uint8)
        vc = np.concatenate([c if c is not None else np.tile(grey, (len(g.vertices), 1)) for c, g in zip(colors, geoms)])
    return trimesh.Trimesh(verts, faces, vertex_colors=vc, process=False)


def check_writable(path) -> None:
    """Raise MeshInputError unless `path` has a supported extension and can be written."""
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in WRITE_EXTENSIONS:
        raise MeshInputError(f"unsupported output extension {ext or '(none)'!r} (supported: {', '.join(WRITE_EXTENSIONS)})")
    if path.is_dir():
        raise MeshInputError(f"output path is a directory: {path}")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise MeshInputError(f"output folder does not exist: {parent}")
    if not is_writable_dir(parent) or (path.exists() and not os.access(path, os.W_OK)):
        raise MeshInputError(f"cannot write to {path}")


def export_mesh(mesh, path) -> None:
    """Write .glb (vertex colours as COLOR_0), .obj or .ply atomically (temp file + rename)."""
    path = Path(path)
    check_writable(path)
    ext = path.suffix.lower()[1:]
    try:
        data = mesh.export(file_type=ext)
    except Exception as e:  # noqa: BLE001
        raise MeshInputError(f"could not encode the mesh as {ext.upper()}: {_one_line(e)}") from None
    if isinstance(data, str):
        data = data.encode()
    try:
        atomic_write_bytes(path, data)
    except OSError as e:
        raise MeshInputError(f"cannot write {path}: {_one_line(e)}") from None


def write_report(report: dict, path) -> None:
    """Write a quality/cleanup report as indented JSON, atomically."""
    path = Path(path)
    try:
        atomic_write_bytes(path, (json.dumps(report, indent=2, sort_keys=True, default=_json_default) + "\n").encode())
    except OSError as e:
        raise MeshInputError(f"cannot write {path}: {_one_line(e)}") from None


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
