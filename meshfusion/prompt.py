"""Prompt normalisation for the embedded toy prior (toyworld.md "Prompts users type") and view suffixes.

Case, punctuation, articles and filler phrases are ignored, synonyms map to their word, and any
other content word is refused with a one-line error that lists the known words.
"""

from __future__ import annotations

import re

from meshfusion.errors import UserError
from meshfusion.toyworld.world import (
    COLOUR_SYNONYMS,
    COLOURS,
    MARKABLE_SHAPES,
    SHAPE_SYNONYMS,
    SHAPES,
    VIEWS,
    ToyPrompt,
    view_word,
)

MAX_PROMPT_CHARS = 500
FILLER_PHRASES = ("a photo of", "a 3d model of", "a render of", "a dslr photo of", "high quality", "highly detailed")
ARTICLES = {"a", "an", "the"}

SHAPE_WORDS: dict[str, str] = {s: s for s in SHAPES} | {syn: s for s, syns in SHAPE_SYNONYMS.items() for syn in syns}
COLOUR_WORDS: dict[str, str] = {c: c for c in COLOURS} | {syn: c for c, syns in COLOUR_SYNONYMS.items() for syn in syns}


def known_words_text() -> str:
    shapes = ", ".join("/".join((s,) + SHAPE_SYNONYMS[s]) for s in SHAPES)
    colours = ", ".join("/".join((c,) + COLOUR_SYNONYMS[c]) for c in COLOURS)
    return (
        f"the embedded toy prior knows shapes {shapes}; colours {colours}; "
        f"'with a COLOUR front' (cube, sphere); views {', '.join(VIEWS)}"
    )


OPEN_VOCAB_HINT = "for other prompts use an open-vocabulary prior: --prior sd:DIR or --prior if:DIR"


def check_prompt_text(prompt: str) -> str:
    """Reject empty, blank and over-long prompts (any prior). Returns the stripped prompt."""
    if prompt is None or not prompt.strip():
        raise UserError("the prompt is empty")
    if len(prompt) > MAX_PROMPT_CHARS:
        raise UserError(f"the prompt has {len(prompt)} characters; at most {MAX_PROMPT_CHARS} are allowed")
    return prompt.strip()


def _tokens(prompt: str) -> list[str]:
    text = prompt.lower()
    text = re.sub(r"[^a-z0-9\s]", " ", text)  # punctuation is ignored
    text = " " + re.sub(r"\s+", " ", text).strip() + " "
    for phrase in FILLER_PHRASES:
        text = text.replace(" " + phrase + " ", " ")
    return [t for t in text.split() if t not in ARTICLES]


def parse_toy_prompt(prompt: str) -> ToyPrompt:
    """Parse a user prompt into a ToyPrompt or raise UserError (out of vocabulary or not a toy caption)."""
    prompt = check_prompt_text(prompt)
    tokens = _tokens(prompt)
    known = set(SHAPE_WORDS) | set(COLOUR_WORDS) | {"with", "front", "view"} | set(VIEWS)
    unknown = [t for t in tokens if t not in known]
    if unknown:
        raise UserError(f"unknown word '{unknown[0]}': {known_words_text()}; {OPEN_VOCAB_HINT}")
    i = 0
    colour = mark = view = None
    if i < len(tokens) and tokens[i] in COLOUR_WORDS:
        colour = COLOUR_WORDS[tokens[i]]
        i += 1
    if i >= len(tokens) or tokens[i] not in SHAPE_WORDS:
        raise UserError(f"'{prompt}' names no shape: write '[colour] shape [with a COLOUR front]'; {known_words_text()}")
    shape = SHAPE_WORDS[tokens[i]]
    i += 1
    if i < len(tokens) and tokens[i] == "with":
        if i + 2 >= len(tokens):
            raise UserError(f"'{prompt}': write the mark as 'with a COLOUR front'")
        m, f = tokens[i + 1], tokens[i + 2]
        if m not in COLOUR_WORDS or f != "front":
            raise UserError(f"'{prompt}': write the mark as 'with a COLOUR front'")
        mark = COLOUR_WORDS[m]
        if shape not in MARKABLE_SHAPES:
            raise UserError(f"'{prompt}': only {' and '.join(MARKABLE_SHAPES)} can have a marked front")
        if mark == colour:
            raise UserError(f"'{prompt}': the mark colour must differ from the body colour")
        i += 3
    if i < len(tokens) and tokens[i] in VIEWS:
        view = tokens[i]
        i += 1
        if i < len(tokens) and tokens[i] == "view":
            i += 1
    if i != len(tokens):
        raise UserError(f"'{prompt}' is not a toy-world caption (unexpected '{tokens[i]}'); {known_words_text()}")
    return ToyPrompt(shape, colour, mark, view)


def view_prompt(prompt: ToyPrompt, azimuth_deg: float, elevation_deg: float) -> ToyPrompt:
    """The prompt with the view-dependent suffix for a camera (DreamFusion §3.2)."""
    return prompt.with_view(view_word(azimuth_deg, elevation_deg))
