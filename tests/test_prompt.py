"""Prompt normalisation against toyworld.md ("Prompts users type") and the view words."""

import pytest

from meshfusion.errors import UserError
from meshfusion.prompt import parse_toy_prompt, view_prompt
from meshfusion.toyworld.world import ToyPrompt, view_word


@pytest.mark.parametrize(
    "text, expected",
    [
        ("a red cube", ToyPrompt("cube", "red")),
        ("A RED CUBE!!!", ToyPrompt("cube", "red")),
        ("a DSLR photo of a violet donut, highly detailed", ToyPrompt("torus", "purple")),
        ("a 3d model of a ball", ToyPrompt("sphere")),
        ("a render of the blue box, high quality", ToyPrompt("cube", "blue")),
        ("an orange ring", ToyPrompt("torus", "orange")),
        ("a photo of a white cube with a red front", ToyPrompt("cube", "white", "red")),
        ("a green sphere with a violet front, side view", ToyPrompt("sphere", "green", "purple", "side")),
        ("a yellow pyramid, overhead view", ToyPrompt("pyramid", "yellow", None, "overhead")),
    ],
)
def test_normalises_case_punctuation_filler_and_synonyms(text, expected):
    assert parse_toy_prompt(text) == expected


@pytest.mark.parametrize("text", ["a dragon", "a red teapot", "a shiny red cube"])
def test_out_of_vocabulary_is_refused_with_the_known_words(text):
    with pytest.raises(UserError) as e:
        parse_toy_prompt(text)
    msg = str(e.value)
    assert "\n" not in msg
    for word in ("cube", "torus/donut/ring", "purple/violet", "--prior sd:DIR"):
        assert word in msg


@pytest.mark.parametrize(
    "text",
    ["", "   ", "x" * 501, "red", "a cube cube", "a red cone with a blue front", "a red cube with a red front", "a red cube with a front"],
)
def test_malformed_prompts_are_refused(text):
    with pytest.raises(UserError):
        parse_toy_prompt(text)


def test_caption_grammar_round_trips():
    for p in [ToyPrompt("cube", "orange"), ToyPrompt("sphere", "white", "red", "back"), ToyPrompt("torus")]:
        assert parse_toy_prompt(p.caption()) == p
    assert ToyPrompt("cube", "orange").caption() == "an orange cube"
    assert ToyPrompt("sphere", "white", "red", "back").caption() == "a white sphere with a red front, back view"


@pytest.mark.parametrize(
    "az, el, word",
    [(0, 10, "front"), (45, 0, "front"), (315, 0, "front"), (46, 0, "side"), (90, 30, "side"), (180, 0, "back"),
     (135, 0, "back"), (225, 0, "back"), (270, 0, "side"), (0, 61, "overhead"), (180, 60, "back"), (-30, 0, "front")],
)
def test_view_words_follow_dreamfusion(az, el, word):
    assert view_word(az, el) == word


def test_view_prompt_adds_the_camera_view():
    assert view_prompt(ToyPrompt("cube", "red"), 180, 5).caption() == "a red cube, back view"
