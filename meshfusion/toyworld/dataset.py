"""Training batches of the toy world rendered on the fly (toyworld.md: cameras, light, background, captions)."""

from __future__ import annotations

import random

import numpy as np
import torch

from meshfusion.cameras import Cameras, light_directions, sample_cameras
from meshfusion.prompt import parse_toy_prompt
from meshfusion.toyworld.world import (
    COLOUR_SYNONYMS,
    COLOURS,
    MARKABLE_SHAPES,
    SHAPE_SYNONYMS,
    SHAPES,
    ToyPrompt,
    is_held_out,
    view_word,
)


def sample_objects(n: int, rng: random.Random, mark_probability: float = 0.5, marked_share: float | None = None) -> list[ToyPrompt]:
    """Objects of the training set, held-out combinations excluded; colours uniform.

    By default the shape is uniform and a cube or sphere is marked with ``mark_probability`` (so
    1/6 of the objects are marked). With ``marked_share`` that share of the objects is a marked
    cube or sphere and the rest are plain objects of a uniform shape.
    """
    out = []
    while len(out) < n:
        mark = None
        if marked_share is None:  # the draws in the order of the first recipe, so that its stream is unchanged
            shape = rng.choice(SHAPES)
            colour = rng.choice(COLOURS)
            if shape in MARKABLE_SHAPES and rng.random() < mark_probability:
                mark = rng.choice([c for c in COLOURS if c != colour])
        else:
            marked = rng.random() < marked_share
            shape = rng.choice(MARKABLE_SHAPES if marked else SHAPES)
            colour = rng.choice(COLOURS)
            if marked:
                mark = rng.choice([c for c in COLOURS if c != colour])
        p = ToyPrompt(shape, colour, mark)
        if not is_held_out(p):
            out.append(p)
    return out


def random_caption(obj: ToyPrompt, view: str, rng: random.Random, drop_colour: float = 0.2, drop_view: float = 0.2) -> str:
    """A training caption for an object seen from a view: colour and view dropped at random, synonyms at random."""
    shape = rng.choice((obj.shape,) + SHAPE_SYNONYMS[obj.shape])
    words = []
    if rng.random() >= drop_colour:
        words.append(rng.choice((obj.colour,) + COLOUR_SYNONYMS[obj.colour]))
    words.append(shape)
    text = ("an " if words[0][0] in "aeiou" else "a ") + " ".join(words)
    if obj.mark:
        text += f" with a {rng.choice((obj.mark,) + COLOUR_SYNONYMS[obj.mark])} front"
    if rng.random() >= drop_view:
        text += f", {view} view"
    return text


class TrainingBatches:
    """Yields (images [B, 3, H, W] in [0, 1], captions as ToyPrompt, cameras) from a seeded stream."""

    def __init__(self, renderer, seed: int, marked_share: float | None = None):
        self.renderer = renderer
        self.marked_share = marked_share
        self.rng = random.Random(seed)
        self.gen = torch.Generator().manual_seed(seed)

    def next(self, batch: int) -> tuple[torch.Tensor, list[ToyPrompt], Cameras]:
        objs = sample_objects(batch, self.rng, marked_share=self.marked_share)
        cams = sample_cameras(batch, self.gen)
        lights = light_directions(cams, self.gen).numpy()
        backgrounds = (0.25 + 0.75 * torch.rand(batch, generator=self.gen)).numpy()
        images = self.renderer.render([(o.shape, o.colour, o.mark) for o in objs], cams, lights, backgrounds)
        captions = [
            parse_toy_prompt(random_caption(o, view_word(float(a), float(e)), self.rng))
            for o, a, e in zip(objs, cams.azimuth_deg, cams.elevation_deg)
        ]
        x = torch.from_numpy(np.ascontiguousarray(images[..., :3].transpose(0, 3, 1, 2)))
        return x, captions, cams

    def state(self) -> dict:
        return {"rng": list(self.rng.getstate()[1]), "rng_version": self.rng.getstate()[0], "rng_gauss": self.rng.getstate()[2]}

    def set_state(self, st: dict, gen_state: torch.Tensor) -> None:
        self.rng.setstate((st["rng_version"], tuple(st["rng"]), st["rng_gauss"]))
        self.gen.set_state(gen_state)
