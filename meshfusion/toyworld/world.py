"""The toy world exactly as docs/toyworld.md (the spec, a copy of ../shared/toyworld.md) gives it: words, synonyms, albedos, marks, held-out set."""

from __future__ import annotations

from dataclasses import dataclass

WORLD_SPEC_VERSION = "toyworld.md 2026-12 (6 shapes, 7 colours, cube/sphere marks, 5 held-out prompts)"

SHAPES: tuple[str, ...] = ("cube", "sphere", "cylinder", "cone", "torus", "pyramid")
SHAPE_SYNONYMS: dict[str, tuple[str, ...]] = {
    "cube": ("box",),
    "sphere": ("ball",),
    "cylinder": (),
    "cone": (),
    "torus": ("donut", "ring"),
    "pyramid": (),
}

COLOURS: tuple[str, ...] = ("red", "green", "blue", "yellow", "purple", "orange", "white")
COLOUR_SYNONYMS: dict[str, tuple[str, ...]] = {c: () for c in COLOURS} | {"purple": ("violet",)}
ALBEDO: dict[str, tuple[float, float, float]] = {  # linear RGB in [0, 1]
    "red": (0.80, 0.10, 0.10),
    "green": (0.15, 0.65, 0.20),
    "blue": (0.15, 0.30, 0.85),
    "yellow": (0.90, 0.80, 0.15),
    "purple": (0.55, 0.20, 0.70),
    "orange": (0.95, 0.50, 0.10),
    "white": (0.90, 0.90, 0.90),
}

MARKABLE_SHAPES: tuple[str, ...] = ("cube", "sphere")
SPHERE_MARK_CAP_Z = 0.2  # the sphere's mark covers the cap z > 0.2

VIEWS: tuple[str, ...] = ("front", "side", "back", "overhead")


@dataclass(frozen=True)
class ToyPrompt:
    """A parsed toy-world prompt. ``colour`` None means any colour; ``view`` None means no view suffix."""

    shape: str
    colour: str | None = None
    mark: str | None = None
    view: str | None = None

    def caption(self) -> str:
        """The canonical caption: ``{a|an} {colour} {shape}[ with a {mark} front][, {view} view]``."""
        words = " ".join(w for w in (self.colour, self.shape) if w)
        text = f"{'an' if words[0] in 'aeiou' else 'a'} {words}"
        if self.mark:
            text += f" with a {self.mark} front"
        if self.view:
            text += f", {self.view} view"
        return text

    def without_view(self) -> "ToyPrompt":
        return ToyPrompt(self.shape, self.colour, self.mark, None)

    def with_view(self, view: str | None) -> "ToyPrompt":
        return ToyPrompt(self.shape, self.colour, self.mark, view)


HELD_OUT: frozenset[ToyPrompt] = frozenset(
    {
        ToyPrompt("torus", "purple"),
        ToyPrompt("cone", "orange"),
        ToyPrompt("pyramid", "green"),
        ToyPrompt("cylinder", "yellow"),
        ToyPrompt("sphere", "blue", "yellow"),
    }
)


def is_held_out(p: ToyPrompt) -> bool:
    return p.without_view() in HELD_OUT


def plain_prompts() -> list[ToyPrompt]:
    """All 6 × 7 plain prompts (held-out ones included)."""
    return [ToyPrompt(s, c) for s in SHAPES for c in COLOURS]


def marked_prompts() -> list[ToyPrompt]:
    """All marked prompts: cube and sphere, every body colour, every mark ≠ body colour."""
    return [ToyPrompt(s, c, m) for s in MARKABLE_SHAPES for c in COLOURS for m in COLOURS if m != c]


def training_prompts() -> list[ToyPrompt]:
    """Every full prompt (shape, colour, mark) the prior and the evaluator may see in training."""
    return [p for p in plain_prompts() + marked_prompts() if not is_held_out(p)]


def view_word(azimuth_deg: float, elevation_deg: float) -> str:
    """DreamFusion's view word: overhead if elevation > 60°, else front/back within 45° of azimuth 0/180, else side."""
    if elevation_deg > 60.0:
        return "overhead"
    az = azimuth_deg % 360.0
    dist_front = min(az, 360.0 - az)
    if dist_front <= 45.0:
        return "front"
    if abs(az - 180.0) <= 45.0:
        return "back"
    return "side"
