"""Preview renders of any vertex-coloured mesh (moderngl, headless): 4-view PNGs and turntable GIFs.

Shading matches the toy world (``albedo * (0.35 + 0.65 * max(0, n·l))`` with the light at the camera),
so the evaluator can judge previews as it judges toy-world renders. ``textureless`` uses white albedo.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from meshfusion.cameras import Cameras, four_views
from meshfusion.render.gl import create_egl_context

_VS = """
#version 330
uniform mat4 mvp;
in vec3 in_pos;
in vec3 in_normal;
in vec3 in_color;
out vec3 v_normal;
out vec3 v_color;
void main() { gl_Position = mvp * vec4(in_pos, 1.0); v_normal = in_normal; v_color = in_color; }
"""
_FS = """
#version 330
uniform vec3 light_dir;
uniform int textureless;
in vec3 v_normal;
in vec3 v_color;
out vec4 f_color;
void main() {
    vec3 a = textureless == 1 ? vec3(1.0) : v_color;
    // two-sided: a flipped face still shades, so previews show broken winding as shading, not holes
    float s = 0.35 + 0.65 * abs(dot(normalize(v_normal), light_dir));
    f_color = vec4(a * s, 1.0);
}
"""


def render_mesh(
    vertices: np.ndarray,  # [N, 3]
    faces: np.ndarray,  # [M, 3]
    colors: np.ndarray | None,  # [N, 3] in [0, 1] or None (grey)
    cameras: Cameras,
    size: int = 128,
    background: float = 0.6,
    textureless: bool = False,
    supersample: int = 2,
) -> np.ndarray:
    """Images [B, size, size, 3] float32 of a mesh seen from ``cameras`` (flat shading, light at the camera)."""
    import moderngl

    ctx = create_egl_context()
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if colors is None:
        colors = np.full((len(vertices), 3), 0.7)
    tri = vertices[faces]  # [M, 3, 3]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    fn /= np.linalg.norm(fn, axis=1, keepdims=True).clip(1e-12)
    data = np.concatenate([tri.reshape(-1, 3), np.repeat(fn, 3, axis=0), np.asarray(colors)[faces].reshape(-1, 3)], axis=1).astype("f4")
    prog = ctx.program(vertex_shader=_VS, fragment_shader=_FS)
    vbo = ctx.buffer(data.tobytes()) if len(data) else None
    vao = ctx.vertex_array(prog, [(vbo, "3f 3f 3f", "in_pos", "in_normal", "in_color")]) if vbo else None
    side = size * supersample
    fbo = ctx.framebuffer(color_attachments=[ctx.renderbuffer((side, side), 4)], depth_attachment=ctx.depth_renderbuffer((side, side)))
    fbo.use()
    ctx.enable(moderngl.DEPTH_TEST)
    ctx.viewport = (0, 0, side, side)
    mvps = cameras.full_projection().numpy()
    eyes = cameras.positions().numpy()
    out = np.empty((len(cameras), size, size, 3), dtype=np.float32)
    for k in range(len(cameras)):
        fbo.clear(background, background, background, 1.0, depth=1.0)
        if vao is not None:
            prog["mvp"].write(mvps[k].T.astype("f4").tobytes())
            prog["light_dir"].value = tuple(float(x) for x in eyes[k] / np.linalg.norm(eyes[k]))
            prog["textureless"].value = int(textureless)
            vao.render(moderngl.TRIANGLES)
        raw = np.frombuffer(fbo.read(components=3), dtype=np.uint8).reshape(side, side, 3)[::-1]
        out[k] = raw.astype(np.float32).reshape(size, supersample, size, supersample, 3).mean(axis=(1, 3)) / 255.0
    for obj in (vao, vbo, fbo, prog):
        if obj is not None:
            obj.release()
    return out


def mesh_colors(mesh) -> np.ndarray | None:
    """Vertex colours [N, 3] in [0, 1] of a trimesh mesh, or None."""
    vc = getattr(mesh.visual, "vertex_colors", None)
    if vc is None or len(vc) != len(mesh.vertices):
        return None
    return np.asarray(vc)[:, :3].astype(np.float32) / 255.0


def save_four_views(mesh, path: Path, size: int = 128) -> Path:
    """front, side, back, overhead in one PNG (colour row, textureless row)."""
    from PIL import Image

    cams = four_views()
    col = render_mesh(mesh.vertices, mesh.faces, mesh_colors(mesh), cams, size)
    tex = render_mesh(mesh.vertices, mesh.faces, None, cams, size, textureless=True)
    grid = np.concatenate([np.concatenate(list(col), axis=1), np.concatenate(list(tex), axis=1)], axis=0)
    path = Path(path)
    Image.fromarray((grid * 255).round().astype(np.uint8)).save(path)
    return path


def save_turntable(mesh, path: Path, size: int = 128, frames: int = 24, elevation_deg: float = 20.0) -> Path:
    """A turntable GIF around the y axis."""
    from PIL import Image

    az = np.linspace(0, 360, frames, endpoint=False)
    cams = Cameras.from_lists(az, [elevation_deg] * frames, [2.3] * frames)
    imgs = render_mesh(mesh.vertices, mesh.faces, mesh_colors(mesh), cams, size)
    pil = [Image.fromarray((im * 255).round().astype(np.uint8)) for im in imgs]
    path = Path(path)
    pil[0].save(path, save_all=True, append_images=pil[1:], duration=80, loop=0)
    return path


def save_stage_mesh(mesh, stage_dir: Path, stats: dict) -> Path:
    """A stage's artifact: mesh.glb + mesh.ply (vertex colours), preview.png, turntable.gif, stats.json."""
    import json

    stage_dir = Path(stage_dir)
    out = stage_dir / "mesh.glb"
    mesh.export(out)
    mesh.export(stage_dir / "mesh.ply")
    save_four_views(mesh, stage_dir / "preview.png")
    save_turntable(mesh, stage_dir / "turntable.gif")
    (stage_dir / "stats.json").write_text(json.dumps(stats, indent=2) + "\n")
    return out
