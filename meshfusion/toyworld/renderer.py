"""Headless moderngl renderer of the toy world (EGL; llvmpipe on a CPU).

Renders a batch of toy objects into tiles of one framebuffer (one readback per batch), at
``supersample``× the output size, then box-filters down for anti-aliasing. Shading follows
toyworld.md: ``albedo * (0.35 + 0.65 * max(0, n·l))``, no specular, a solid grey background.
"""

from __future__ import annotations

import math

import numpy as np

from meshfusion.cameras import Cameras
from meshfusion.render.gl import create_egl_context
from meshfusion.toyworld.shapes import shading_normals, shape_mesh
from meshfusion.toyworld.world import ALBEDO, SHAPES

_VERTEX_SHADER = """
#version 330
uniform mat4 mvp;
in vec3 in_pos;
in vec3 in_normal;
in vec3 in_fnormal;
out vec3 v_pos;
out vec3 v_normal;
out vec3 v_fnormal;
void main() {
    gl_Position = mvp * vec4(in_pos, 1.0);
    v_pos = in_pos;
    v_normal = in_normal;
    v_fnormal = in_fnormal;
}
"""

_FRAGMENT_SHADER = """
#version 330
uniform vec3 albedo;
uniform vec3 mark_albedo;
uniform int mark_mode;   // 0 none, 1 cube +z face, 2 sphere cap z > 0.2
uniform vec3 light_dir;
uniform int shaded;      // 0: albedo only
in vec3 v_pos;
in vec3 v_normal;
in vec3 v_fnormal;
out vec4 f_color;
void main() {
    vec3 n = normalize(v_normal);
    bool marked = (mark_mode == 1 && v_fnormal.z > 0.5) || (mark_mode == 2 && v_pos.z > 0.2);
    vec3 a = marked ? mark_albedo : albedo;
    float s = shaded == 1 ? 0.35 + 0.65 * max(0.0, dot(n, light_dir)) : 1.0;
    f_color = vec4(a * s, 1.0);
}
"""


class ToyRenderer:
    """Renders toy-world objects: ``render(items, cameras, light_dirs, backgrounds) -> [B, H, W, 4]`` float32."""

    def __init__(self, size: int = 32, supersample: int = 2, max_batch: int = 64, detail: int = 2):
        self.size = size
        self.ss = supersample
        self.tile = size * supersample
        self.cols = math.ceil(math.sqrt(max_batch))
        self.max_batch = max_batch
        self.ctx = create_egl_context()
        ctx = self.ctx
        self.prog = ctx.program(vertex_shader=_VERTEX_SHADER, fragment_shader=_FRAGMENT_SHADER)
        side = self.cols * self.tile
        self.fbo = ctx.framebuffer(
            color_attachments=[ctx.renderbuffer((side, side), 4, dtype="f1")],
            depth_attachment=ctx.depth_renderbuffer((side, side)),
        )
        self.vaos = {}
        for shape in SHAPES:
            m = shape_mesh(shape, detail)
            corners = m.vertices[m.faces].reshape(-1, 3)  # [3F, 3] unmerged so flat faces stay flat
            fnormals = np.repeat(m.face_normals, 3, axis=0)
            normals = shading_normals(shape, corners, fnormals)
            data = np.concatenate([corners, normals, fnormals], axis=1).astype("f4")
            vbo = ctx.buffer(data.tobytes())
            self.vaos[shape] = ctx.vertex_array(self.prog, [(vbo, "3f 3f 3f", "in_pos", "in_normal", "in_fnormal")])

    def render(
        self,
        items: list[tuple[str, str, str | None]],
        cameras: Cameras,
        light_dirs: np.ndarray,
        backgrounds: np.ndarray,
        textureless: bool = False,
        shaded: bool = True,
    ) -> np.ndarray:
        """Render ``items`` = [(shape, colour, mark or None)] → [B, H, W, 4] float32 (RGB linear, alpha coverage).

        light_dirs: [B, 3] unit vectors towards the light; backgrounds: [B] grey levels.
        ``textureless`` renders white albedo (DreamFusion's textureless shading).
        """
        import moderngl

        out = []
        for start in range(0, len(items), self.max_batch):
            sl = slice(start, start + self.max_batch)
            out.append(self._render_chunk(items[sl], Cameras(cameras.azimuth_deg[sl], cameras.elevation_deg[sl], cameras.distance[sl], cameras.fov_deg), np.asarray(light_dirs)[sl], np.asarray(backgrounds)[sl], textureless, shaded, moderngl))
        return np.concatenate(out, axis=0)

    def _render_chunk(self, items, cameras, light_dirs, backgrounds, textureless, shaded, moderngl) -> np.ndarray:
        ctx, T = self.ctx, self.tile
        self.fbo.use()
        ctx.enable(moderngl.DEPTH_TEST)
        mvps = cameras.full_projection().numpy()  # [B, 4, 4]
        for k, (shape, colour, mark) in enumerate(items):
            row, col = divmod(k, self.cols)
            viewport = (col * T, row * T, T, T)
            g = float(backgrounds[k])
            self.fbo.clear(g, g, g, 0.0, depth=1.0, viewport=viewport)
            ctx.viewport = viewport
            self.prog["mvp"].write(mvps[k].T.astype("f4").tobytes())  # GLSL is column-major
            white = (1.0, 1.0, 1.0) if textureless else None
            self.prog["albedo"].value = white or ALBEDO[colour]
            self.prog["mark_albedo"].value = white or ALBEDO[mark or colour]
            self.prog["mark_mode"].value = 0 if (mark is None or textureless) else (1 if shape == "cube" else 2)
            self.prog["light_dir"].value = tuple(float(x) for x in light_dirs[k])
            self.prog["shaded"].value = 1 if shaded else 0
            self.vaos[shape].render(moderngl.TRIANGLES)
        side = self.cols * T
        raw = np.frombuffer(self.fbo.read(components=4, dtype="f1"), dtype=np.uint8).reshape(side, side, 4)
        raw = raw[::-1]  # OpenGL row 0 is the bottom row
        images = np.empty((len(items), self.size, self.size, 4), dtype=np.float32)
        for k in range(len(items)):
            row, col = divmod(k, self.cols)
            top = side - (row + 1) * T
            tile = raw[top : top + T, col * T : (col + 1) * T].astype(np.float32) / 255.0
            images[k] = tile.reshape(self.size, self.ss, self.size, self.ss, 4).mean(axis=(1, 3))
        return images
