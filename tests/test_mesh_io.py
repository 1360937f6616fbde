"""Issue 3 item 7 (bad input: one-line MeshInputError, nothing written) and item 4 (export)."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import trimesh

from meshfusion.errors import UserError
from meshfusion.mesh.io import MeshInputError, check_writable, export_mesh, load_mesh, write_report


def _cube(colors=True):
    m = trimesh.creation.box(extents=(1, 1, 1))
    if colors:
        c = np.zeros((len(m.vertices), 4), dtype=np.uint8)
        c[:, 0] = np.arange(len(m.vertices)) * 30
        c[:, 3] = 255
        m.visual.vertex_colors = c
    return m


def _one_line(excinfo):
    msg = str(excinfo.value)
    assert "\n" not in msg and msg
    assert isinstance(excinfo.value, UserError)
    return msg


@pytest.mark.parametrize("ext", ["obj", "ply", "stl", "glb", "off"])
def test_load_every_format(tmp_path, ext):
    p = tmp_path / f"cube.{ext}"
    _cube(colors=False).export(p)
    m = load_mesh(p)
    assert len(m.faces) == 12
    assert np.allclose(np.ptp(m.vertices, axis=0), 1.0)


@pytest.mark.parametrize("ext", ["glb", "ply", "obj"])
def test_export_keeps_vertex_colors(tmp_path, ext):
    src = _cube()
    p = tmp_path / f"out.{ext}"
    export_mesh(src, p)
    back = load_mesh(p)
    assert back.visual.kind == "vertex"
    # colours follow positions (formats may reorder or split vertices)
    key = {tuple(np.round(v, 6)): tuple(c) for v, c in zip(src.vertices, src.visual.vertex_colors)}
    for v, c in zip(back.vertices, back.visual.vertex_colors):
        assert key[tuple(np.round(v, 6))][:3] == tuple(c)[:3]
    assert not [f for f in os.listdir(tmp_path) if f.endswith(".tmp")]  # atomic: no temp left


def test_glb_writes_color_0(tmp_path):
    p = tmp_path / "c.glb"
    export_mesh(_cube(), p)
    data = p.read_bytes()
    n = int.from_bytes(data[12:16], "little")
    gltf = json.loads(data[20 : 20 + n])
    assert "COLOR_0" in gltf["meshes"][0]["primitives"][0]["attributes"]


def test_scene_is_concatenated(tmp_path):
    a, b = _cube(False), _cube(False)
    b.apply_translation((3, 0, 0))
    p = tmp_path / "scene.glb"
    trimesh.Scene([a, b]).export(p)
    m = load_mesh(p)
    assert len(m.faces) == 24
    assert np.isclose(np.ptp(m.vertices[:, 0]), 4.0)


def test_missing_file(tmp_path):
    with pytest.raises(MeshInputError) as e:
        load_mesh(tmp_path / "nope.obj")
    assert "no such file" in _one_line(e)


def test_unsupported_extension(tmp_path):
    p = tmp_path / "mesh.xyz"
    p.write_text("1 2 3\n")
    with pytest.raises(MeshInputError) as e:
        load_mesh(p)
    assert "unsupported" in _one_line(e)


@pytest.mark.parametrize("ext,content", [("obj", b""), ("ply", b"\x00\xff garbage \x13" * 50), ("stl", b"solid x\nnot really\n"), ("glb", b"glTF" + b"\x00" * 40), ("off", b"OFF\nbanana\n")])
def test_garbage_or_empty_file(tmp_path, ext, content):
    p = tmp_path / f"bad.{ext}"
    p.write_bytes(content)
    with pytest.raises(MeshInputError) as e:
        load_mesh(p)
    _one_line(e)


def test_point_cloud_without_faces(tmp_path):
    p = tmp_path / "pc.ply"
    trimesh.PointCloud(np.random.default_rng(0).random((50, 3))).export(p)
    with pytest.raises(MeshInputError) as e:
        load_mesh(p)
    assert "no faces" in _one_line(e)


def test_nan_vertices(tmp_path):
    p = tmp_path / "nan.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n")
    with pytest.raises(MeshInputError) as e:
        load_mesh(p)
    assert "NaN" in _one_line(e)


def test_inf_vertices(tmp_path):
    p = tmp_path / "inf.off"
    p.write_text("OFF\n3 1 0\n0 0 0\n1 0 0\ninf 1 0\n3 0 1 2\n")
    with pytest.raises(MeshInputError) as e:
        load_mesh(p)
    _one_line(e)


def test_too_many_faces_refused(tmp_path, monkeypatch):
    import meshfusion.mesh.io as mio

    monkeypatch.setattr(mio, "MAX_FACES", 10)  # the real limit is 5M; the check is the same
    p = tmp_path / "cube.obj"
    _cube(False).export(p)
    with pytest.raises(MeshInputError) as e:
        load_mesh(p)
    assert "at most 10" in _one_line(e)


def test_unwritable_output(tmp_path):
    with pytest.raises(MeshInputError):
        check_writable(tmp_path / "no_such_dir" / "out.glb")
    with pytest.raises(MeshInputError):
        check_writable(tmp_path / "out.fbx")
    with pytest.raises(MeshInputError):
        check_writable(tmp_path)
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:  # refused for root too: a folder whose mode grants nobody write access is left alone
        with pytest.raises(MeshInputError):
            export_mesh(_cube(), ro / "out.glb")
        assert not list(ro.iterdir())
    finally:
        ro.chmod(0o700)


def test_write_report_is_json(tmp_path):
    p = tmp_path / "r.json"
    write_report({"faces": np.int64(12), "x": np.float32(0.5), "ok": True}, p)
    assert json.loads(p.read_text()) == {"faces": 12, "x": 0.5, "ok": True}
