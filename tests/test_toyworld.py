"""The toy world in code: shapes against toyworld.md, held-out set, renderer output for known cameras."""

import math

import numpy as np
import pytest

from meshfusion.cameras import Cameras, light_directions
from meshfusion.toyworld.dataset import random_caption, sample_objects
from meshfusion.toyworld.shapes import ground_truth_mesh, shape_mesh
from meshfusion.toyworld.world import ALBEDO, HELD_OUT, ToyPrompt, is_held_out, training_prompts


@pytest.mark.parametrize(
    "shape, bounds, volume",
    [
        ("cube", ((-0.4, -0.4, -0.4), (0.4, 0.4, 0.4)), 0.8**3),
        ("sphere", ((-0.5,) * 3, (0.5,) * 3), 4 / 3 * math.pi * 0.5**3),
        ("cylinder", ((-0.4, -0.45, -0.4), (0.4, 0.45, 0.4)), math.pi * 0.4**2 * 0.9),
        ("cone", ((-0.45, -0.45, -0.45), (0.45, 0.45, 0.45)), math.pi * 0.45**2 * 0.9 / 3),
        ("torus", ((-0.5, -0.5, -0.15), (0.5, 0.5, 0.15)), 2 * math.pi**2 * 0.35 * 0.15**2),
        ("pyramid", ((-0.4, -0.4, -0.4), (0.4, 0.4, 0.4)), 0.8**2 * 0.8 / 3),
    ],
)
def test_shapes_match_the_spec(shape, bounds, volume):
    m = shape_mesh(shape, detail=3)
    assert m.is_watertight and m.volume > 0
    np.testing.assert_allclose(m.bounds, bounds, atol=2e-3)
    assert m.volume == pytest.approx(volume, rel=0.02)


def test_cone_apex_up_and_pyramid_apex():
    cone = shape_mesh("cone")
    top = cone.vertices[cone.vertices[:, 1].argmax()]
    np.testing.assert_allclose(top, (0, 0.45, 0), atol=1e-6)
    pyr = shape_mesh("pyramid")
    assert any(np.allclose(v, (0, 0.4, 0)) for v in pyr.vertices)


def test_torus_hole_faces_the_front():
    t = shape_mesh("torus")
    assert t.extents[2] == pytest.approx(0.3, abs=1e-3)  # thin along z: the axis is z


def test_held_out_combinations_never_in_training():
    train = set(training_prompts())
    assert not (train & set(HELD_OUT))
    objs = sample_objects(3000, __import__("random").Random(0))
    assert not any(is_held_out(o) for o in objs)
    assert len(train) == 6 * 7 - 4 + 2 * 7 * 6 - 1


def test_marked_share_sets_the_share_of_marked_objects():
    import random

    default = sample_objects(6000, random.Random(0))
    assert sum(o.mark is not None for o in default) / 6000 == pytest.approx(1 / 6, abs=0.02)
    half = sample_objects(6000, random.Random(0), marked_share=0.5)
    # a little over 0.5: the held-out draws that are thrown away are mostly plain ones
    assert sum(o.mark is not None for o in half) / 6000 == pytest.approx(0.5, abs=0.04)
    assert all(o.shape in ("cube", "sphere") and o.mark != o.colour for o in half if o.mark)
    assert {o.shape for o in half if not o.mark} == {"cube", "sphere", "cylinder", "cone", "torus", "pyramid"}
    assert not any(is_held_out(o) for o in half)


def test_ground_truth_marked_cube_colours_only_the_front():
    m = ground_truth_mesh("a white cube with a red front")
    cols = np.asarray(m.visual.vertex_colors)[:, :3] / 255
    front = m.vertices[:, 2] > 0.399
    is_red = np.all(np.abs(cols - ALBEDO["red"]) < 0.01, axis=1)
    # every red vertex lies on the +z face; the +z face is not all of the mesh
    assert is_red.any() and front[is_red].all() and not is_red.all()


def test_random_captions_parse_back():
    import random

    from meshfusion.prompt import parse_toy_prompt

    rng = random.Random(0)
    parsed = [(o, parse_toy_prompt(random_caption(o, "side", rng))) for o in sample_objects(200, rng)]
    for o, p in parsed:
        assert p.shape == o.shape and p.mark == o.mark and p.colour in (None, o.colour) and p.view in (None, "side")
    # The colour word and the view suffix are each dropped with probability 0.2, so most captions keep them.
    assert 130 <= sum(p.colour == o.colour for o, p in parsed) <= 190
    assert 130 <= sum(p.view == "side" for _, p in parsed) <= 190


@pytest.fixture(scope="module")
def renderer():
    from meshfusion.toyworld.renderer import ToyRenderer

    return ToyRenderer(size=32, max_batch=8)


def test_renderer_centre_colour_and_background(renderer):
    cams = Cameras.from_lists([0, 180], [0, 0], [2.3, 2.3])
    light = light_directions(cams, None, max_angle_deg=0.0).numpy()  # straight from the camera
    img = renderer.render([("cube", "white", "red"), ("cube", "white", "red")], cams, light, np.array([0.5, 0.3]))
    assert img.shape == (2, 32, 32, 4)
    # front view: the red mark, fully lit (n·l = 1 → albedo · 1.0); back view: white
    np.testing.assert_allclose(img[0, 16, 16, :3], ALBEDO["red"], atol=0.01)
    np.testing.assert_allclose(img[1, 16, 16, :3], ALBEDO["white"], atol=0.01)
    np.testing.assert_allclose(img[0, 0, 0, :3], 0.5, atol=0.01)
    np.testing.assert_allclose(img[1, 0, 0, :3], 0.3, atol=0.01)
    assert img[0, 16, 16, 3] == pytest.approx(1.0) and img[0, 0, 0, 3] == pytest.approx(0.0)


def test_renderer_shading_formula(renderer):
    # Light perpendicular to the front face: only the ambient term 0.35 remains.
    cams = Cameras.from_lists([0], [0], [2.3])
    img = renderer.render([("cube", "blue", None)], cams, np.array([[1.0, 0.0, 0.0]]), np.array([0.5]))
    np.testing.assert_allclose(img[0, 16, 16, :3], 0.35 * np.array(ALBEDO["blue"]), atol=0.01)


def test_renderer_object_size_matches_projection(renderer):
    # A sphere of radius 0.5 at distance 2.3 with a 40° field of view covers a disc of known area.
    cams = Cameras.from_lists([0], [0], [2.3])
    img = renderer.render([("sphere", "green", None)], cams, np.array([[0.0, 0.0, 1.0]]), np.array([0.5]))
    half_angle = math.asin(0.5 / 2.3)
    radius_px = math.tan(half_angle) / math.tan(math.radians(20)) * 16
    assert img[0, ..., 3].sum() == pytest.approx(math.pi * radius_px**2, rel=0.06)
