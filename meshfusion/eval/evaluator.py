"""An independent evaluator of prompt fidelity: a small CNN trained on toy-world renders (never on prior samples).

It predicts shape, body colour and mark from one 32×32 view; a multi-view judgement sums the
log-probabilities over views. Trained with another seed than the prior and extra jitter (light,
background, scale, blur, noise via kornia), with the held-out combinations left out, and with 25%
textureless renders (white albedo, shaded) whose colour and mark labels are ignored, so that it also
judges shape on textureless renders (DreamFusion's R-precision protocol).

Two branches. The shape branch sees only the image's luminance, standardised per image (zero mean,
unit deviation) and with a random gamma in training, so it cannot read shape off colour: with one
RGB network, measured on the held-out combinations (never in training), "a purple torus" was named
a torus in 0/100 renders and "an orange cone" a cone in 26/100, because each colour had been seen
with the other shapes only. The colour branch sees RGB and predicts body colour and mark.

The shipped evaluator is a region evaluator (``regions=True``, since the nineteenth session): its
colour branch also sees the view's camera, labels each cell of its 8×8 feature map background, body
or mark (trained on each render's true regions), and reads the body colour from the body cells and
the mark from the mark cells. One view of a marked object shows its front where the camera puts it,
so which colour is the mark cannot be told from the pixels alone. ``camera=True`` is the
seventeenth session's camera-attention variant, not shipped (docs/prior_experiments.md).
"""

from __future__ import annotations

import json
import random
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from meshfusion.priors.toy_model import CAMERA_DIM, camera_features
from meshfusion.toyworld.world import COLOURS, SHAPES, ToyPrompt

EVAL_RESOLUTION = 32
WEIGHTS = Path(__file__).parent.parent / "priors" / "weights" / "evaluator.safetensors"


def _cnn(cin: int, width: int, pooled: bool = True) -> nn.Sequential:
    """Three conv blocks, 32² → 8²; pooled: averaged to [B, 4·width], else the [B, 4·width, 8, 8] map."""
    def block(a, b):
        return nn.Sequential(nn.Conv2d(a, b, 3, padding=1), nn.GroupNorm(8, b), nn.SiLU(), nn.Conv2d(b, b, 3, padding=1), nn.GroupNorm(8, b), nn.SiLU())

    layers = [block(cin, width), nn.MaxPool2d(2), block(width, 2 * width), nn.MaxPool2d(2), block(2 * width, 4 * width)]
    if pooled:
        layers += [nn.AdaptiveAvgPool2d(1), nn.Flatten()]
    return nn.Sequential(*layers)


def standardised_luminance(images: torch.Tensor, gamma: torch.Tensor | None = None) -> torch.Tensor:
    """images [B, 3, H, W] in [0, 1] → luminance [B, 1, H, W] with zero mean and unit deviation per image
    (after the optional gamma [B]): what the shape branch sees."""
    y = (0.299 * images[:, 0] + 0.587 * images[:, 1] + 0.114 * images[:, 2]).clamp(0, 1).unsqueeze(1)
    if gamma is not None:
        y = y.clamp_min(1e-4) ** gamma.view(-1, 1, 1, 1)
    return (y - y.mean(dim=(2, 3), keepdim=True)) / y.std(dim=(2, 3), keepdim=True).clamp_min(1e-3)


MARKED_SHARE_IN_TRAINING = 1 / 6
"""The share of marked objects among an evaluator's training images by default (a cube or sphere marked
with probability 0.5). One trained with another ``--marked-share`` keeps its share in its checkpoint."""


MAP_SIZE = EVAL_RESOLUTION // 4  # the colour branch's feature map is 8×8
REGIONS = ("background", "body", "mark")  # what a region evaluator labels each cell of that map


class ToyEvaluator(nn.Module):
    """images [B, 3, 32, 32] in [0, 1] → logits for shape [B, 6], colour [B, 7], mark [B, 8] (0 = no mark).

    With ``camera``, the colour branch also sees the camera (camera_features [B, 6]) and pools its 8×8
    feature map twice more with attention maps drawn from the camera alone: one view of a marked
    object shows its front where the camera puts it, and which part is the front (the mark) and which
    the rest (the body colour) cannot be told from the pixels alone.

    With ``regions`` (which implies the camera), the camera enters the colour branch as 6 more input
    channels, and a region head labels each cell of its 8×8 map background, body or mark; it is
    trained on the true regions of each render (``mark_and_body_masks``). The colour head sees the
    features pooled over the body cells, their mean over all cells and the camera; the mark head sees
    those pooled over the mark cells and over the body cells, the body's and the mark's shares of the
    cells, and the camera."""

    def __init__(self, width: int = 32, colour_width: int = 16, camera: bool = False, regions: bool = False):
        super().__init__()
        if camera and regions:
            raise ValueError("an evaluator has camera attention or a region head, not both: pass camera=True or regions=True")
        self.uses_camera = camera or regions
        self.uses_regions = regions
        self.marked_share = MARKED_SHARE_IN_TRAINING  # of its training images; set from the checkpoint by load_evaluator
        self.shape_features = _cnn(1, width)
        self.colour_features = _cnn(3 + (CAMERA_DIM if regions else 0), colour_width, pooled=not self.uses_camera)
        c = 4 * colour_width
        colour_in = mark_in = c
        if regions:
            self.region_head = nn.Conv2d(c, len(REGIONS), 1)
            colour_in = 2 * c + CAMERA_DIM  # [body-pooled, mean, camera]
            mark_in = 2 * c + 2 + CAMERA_DIM  # [mark-pooled, body-pooled, body and mark shares, camera]
        elif camera:
            self.camera_attention = nn.Sequential(nn.Linear(CAMERA_DIM, 64), nn.SiLU(), nn.Linear(64, 2 * MAP_SIZE * MAP_SIZE))
            colour_in = mark_in = 3 * c + CAMERA_DIM
        self.shape_head = nn.Linear(4 * width, len(SHAPES))
        self.colour_head = nn.Linear(colour_in, len(COLOURS))
        self.mark_head = nn.Linear(mark_in, len(COLOURS) + 1)

    def forward(self, images: torch.Tensor, camera: torch.Tensor | None = None, gamma: torch.Tensor | None = None,
                return_regions: bool = False) -> tuple[torch.Tensor, ...]:
        """→ (shape [B, 6], colour [B, 7], mark [B, 8]) logits, and with ``return_regions`` (a region
        evaluator only) the region logits [B, 3, 8, 8] as a fourth."""
        if images.shape[-1] != EVAL_RESOLUTION:
            images = nn.functional.interpolate(images, size=(EVAL_RESOLUTION,) * 2, mode="bilinear", antialias=True, align_corners=False)
        fs = self.shape_features(standardised_luminance(images, gamma))
        if self.uses_camera and camera is None:
            raise ValueError("this evaluator judges a view together with its camera: pass camera_features [B, 6]")
        if self.uses_camera and tuple(camera.shape) != (images.shape[0], CAMERA_DIM):
            raise ValueError(f"camera must be camera_features [B, {CAMERA_DIM}] for {images.shape[0]} images, got {tuple(camera.shape)}")
        if self.uses_regions:
            b, _, h, w = images.shape
            fc = self.colour_features(torch.cat([images * 2 - 1, camera[:, :, None, None].expand(b, CAMERA_DIM, h, w)], dim=1))
            region_logits = self.region_head(fc)  # [B, 3, 8, 8]
            share = region_logits.softmax(1).flatten(2)  # [B, 3, 64]
            pooled = torch.einsum("brp,bcp->brc", share, fc.flatten(2)) / share.sum(-1, keepdim=True).clamp_min(1e-3)  # [B, 3, C]
            body, mark = pooled[:, REGIONS.index("body")], pooled[:, REGIONS.index("mark")]
            shares = share.mean(-1)[:, [REGIONS.index("body"), REGIONS.index("mark")]]  # [B, 2]
            colour = self.colour_head(torch.cat([body, fc.mean(dim=(2, 3)), camera], dim=1))
            mark_logits = self.mark_head(torch.cat([mark, body, shares, camera], dim=1))
            out = (self.shape_head(fs), colour, mark_logits)
            return out + (region_logits,) if return_regions else out
        if return_regions:
            raise ValueError("only a region evaluator (regions=True) labels regions")
        fc = self.colour_features(images * 2 - 1)  # [B, C] or, with the camera, [B, C, 8, 8]
        if self.uses_camera:
            attention = self.camera_attention(camera).view(-1, 2, MAP_SIZE * MAP_SIZE).softmax(-1)  # [B, 2, 64]
            pooled = torch.einsum("bkp,bcp->bkc", attention, fc.flatten(2)).flatten(1)  # [B, 2C]
            fc = torch.cat([fc.mean(dim=(2, 3)), pooled, camera], dim=1)
        return self.shape_head(fs), self.colour_head(fc), self.mark_head(fc)


def evaluator_camera(cameras) -> torch.Tensor:
    """camera_features [B, 6] of meshfusion.cameras.Cameras, the camera input of a camera-aware evaluator."""
    return camera_features(cameras.azimuth_deg, cameras.elevation_deg, cameras.distance)


MARK_PRIOR_WEIGHT = 0.5
"""The share of the naive-Bayes prior correction that multi_view_log_probs applies to the mark."""


def mark_log_prior(marked_share: float = MARKED_SHARE_IN_TRAINING) -> torch.Tensor:
    """log p(mark) [8] over the evaluator's training labels: no mark, or one of the 7 colours (uniform)."""
    p = torch.full((len(COLOURS) + 1,), marked_share / len(COLOURS))
    p[0] = 1 - marked_share
    return p.log()


def _camera_input(model: ToyEvaluator, cameras) -> torch.Tensor | None:
    return evaluator_camera(cameras) if model.uses_camera and cameras is not None else None


def multi_view_log_probs(model: ToyEvaluator, images: torch.Tensor, cameras=None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """log p(shape | views) [6], p(colour | views) [7], p(mark | views) [8] up to constants, for views [V, 3, H, W] of one object
    seen from ``cameras`` (meshfusion.cameras.Cameras [V]; needed by a camera-aware evaluator).

    Independent views would combine as Σ_v log p(y | view v) − (V − 1) log p(y) (naive Bayes). Shape and
    colour were uniform in training, so only the mark's prior matters: without it, a marked cube's
    back and side views, which cannot see the mark, outvote its front view and "no mark" wins. Views of
    one object overlap, so half of the correction is applied (MARK_PRIOR_WEIGHT). On the four preview
    views of the 126 ground-truth objects the mark was named right in 83% with no correction, 93% with
    the full one (plain cubes gained marks) and 96% with half (every plain object unmarked)."""
    with torch.no_grad():
        s, c, m = (x.log_softmax(-1).sum(0) for x in model(images, _camera_input(model, cameras)))
    return s, c, m - MARK_PRIOR_WEIGHT * (images.shape[0] - 1) * mark_log_prior(model.marked_share)


def prompt_log_scores(model: ToyEvaluator, images: torch.Tensor, prompts: list[ToyPrompt], use_colour: bool = True, cameras=None) -> torch.Tensor:
    """Multi-view log-probability of each prompt: images [V, 3, H, W] of one object (from ``cameras`` [V]) → scores [P] for each prompt."""
    s, c, m = multi_view_log_probs(model, images, cameras)  # [6], [7], [8]
    scores = []
    for p in prompts:
        v = s[SHAPES.index(p.shape)]
        if use_colour:
            if p.colour:
                v = v + c[COLOURS.index(p.colour)]
            v = v + m[COLOURS.index(p.mark) + 1 if p.mark else 0]
        scores.append(v)
    return torch.stack(scores)


def judge(model: ToyEvaluator, images: torch.Tensor, cameras=None) -> dict:
    """The evaluator's verdict on views [V, 3, H, W] of one object (from ``cameras`` [V]): shape, colour, mark (or None)."""
    s, c, m = multi_view_log_probs(model, images, cameras)
    mk = int(m.argmax())
    return {"shape": SHAPES[int(s.argmax())], "colour": COLOURS[int(c.argmax())], "mark": COLOURS[mk - 1] if mk else None}


def load_evaluator(path: Path | None = None) -> ToyEvaluator:
    from meshfusion.checkpoint import CheckpointError, load_checkpoint, load_state_strict
    from meshfusion.errors import UserError

    path = Path(path or WEIGHTS)
    if not path.exists():
        raise UserError(f"the evaluator's weights are missing ({path}); train them: python -m meshfusion.eval.evaluator --out {path}")
    try:
        tensors, meta = load_checkpoint(path)
    except CheckpointError as e:
        raise UserError(f"the evaluator's weights are corrupt ({e})") from e
    for key in ("colour_head.weight", "colour_features.0.0.weight"):
        if key not in tensors:
            raise UserError(f"{path} is not evaluator weights (no {key})")
    colour_width = tensors["colour_features.0.0.weight"].shape[0]  # the colour branch's first convolution
    model = ToyEvaluator(colour_width=colour_width, camera="camera_attention.0.weight" in tensors, regions="region_head.weight" in tensors)
    load_state_strict(model, tensors, "evaluator")
    model.marked_share = float(meta.get("marked_share", MARKED_SHARE_IN_TRAINING))
    return model.eval().requires_grad_(False)


VISIBLE_PIXELS = 8
"""A marked object's body colour and mark count as visible in a view when each covers this many pixels (of 32×32)."""
VISIBLE_PIXEL_STEPS = (8, 16, 32, 64)
"""evaluator_accuracy also reports the views of marked objects whose mark and body each cover at least each of these
pixel counts: at 8 a mark is often a sliver at the rim, which a 32×32 view barely shows."""


def _jittered_batch(renderer, objs, gen, rng, textureless_p=0.25, jitter=True, with_masks=False):
    """Renders [B, 3, 32, 32], textureless flags [B] and their cameras' features [B, 6], with extra
    jitter (wider light cone and background range, slight scale changes), or, with ``jitter=False``,
    exactly as toyworld.md samples them.

    With ``with_masks``, also where each object's mark and its body show ([B, 32, 32] bool each,
    from a second render without the mark: the mark is where the two differ)."""
    from meshfusion.cameras import Cameras, light_directions, sample_cameras

    b = len(objs)
    cams = sample_cameras(b, gen, distance_range=(1.8, 2.9) if jitter else (2.0, 2.6))
    lights = light_directions(cams, gen, max_angle_deg=70.0 if jitter else 45.0).numpy()
    bgs = ((0.15 + 0.9 * torch.rand(b, generator=gen)).clamp(0, 1) if jitter else 0.25 + 0.75 * torch.rand(b, generator=gen)).numpy()
    tex = [rng.random() < textureless_p for _ in range(b)]
    items = [(o.shape, o.colour, o.mark) for o in objs]
    imgs = np.empty((b, EVAL_RESOLUTION, EVAL_RESOLUTION, 4), dtype=np.float32)
    for flag in (False, True):
        idx = [i for i in range(b) if tex[i] == flag]
        if idx:
            sub = Cameras(cams.azimuth_deg[idx], cams.elevation_deg[idx], cams.distance[idx])
            imgs[idx] = renderer.render([items[i] for i in idx], sub, lights[idx], bgs[idx], textureless=flag)
    x = torch.from_numpy(imgs[..., :3]).permute(0, 3, 1, 2).contiguous()
    cam = evaluator_camera(cams)
    if not with_masks:
        return x, torch.tensor(tex), cam
    # The colour rows of imgs are the marked renders already; the textureless rows' masks are never used.
    mark, body = mark_and_body_masks(renderer, items, cams, lights, bgs, marked=imgs)
    return x, torch.tensor(tex), cam, mark, body


def mark_and_body_masks(renderer, items, cameras, light_dirs, backgrounds, marked: np.ndarray | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Where each object's mark and the rest of it show, [B, H, W] bool each, for items = [(shape, colour, mark)]:
    the mark is where the render (``marked`` [B, H, W, 4] when already made) differs from a render of
    the same object without it."""
    if marked is None:
        marked = renderer.render(items, cameras, light_dirs, backgrounds)
    plain = renderer.render([(shape, colour, None) for shape, colour, _ in items], cameras, light_dirs, backgrounds)
    mark = np.abs(marked[..., :3] - plain[..., :3]).max(-1) > 0.02
    body = (marked[..., 3] > 0.5) & ~mark
    return torch.from_numpy(mark), torch.from_numpy(body)


def region_shares(mark: torch.Tensor, body: torch.Tensor) -> torch.Tensor:
    """Masks [B, 32, 32] → each cell's shares of background, body and mark [B, 3, 8, 8] (REGIONS' order):
    what a region evaluator's region head is trained to predict."""
    m, b = mark.float(), body.float()
    regions = torch.stack([1 - m - b, b, m], dim=1)
    return nn.functional.avg_pool2d(regions, EVAL_RESOLUTION // MAP_SIZE)


def _augment(x: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    """Blur, noise and slight brightness changes: generated meshes render softer and noisier than the ground truth."""
    import kornia

    b = x.shape[0]
    sigma = 0.1 + 1.2 * torch.rand(b, generator=gen)
    blurred = kornia.filters.gaussian_blur2d(x, (5, 5), torch.stack([sigma, sigma], dim=1))
    x = torch.where((torch.rand(b, 1, 1, 1, generator=gen) < 0.5), blurred, x)
    x = x * (0.85 + 0.3 * torch.rand(b, 1, 1, 1, generator=gen))
    x = x + 0.04 * torch.rand(b, 1, 1, 1, generator=gen) * torch.randn(x.shape, generator=gen)
    return x.clamp(0, 1)


def train_evaluator(out: Path, steps: int = 3000, batch: int = 96, seed: int = 1234, colour_width: int = 16,
                    marked_share: float | None = None, camera: bool = False, regions: bool = False) -> dict:
    """Train the evaluator; returns its held-out accuracy (fresh renders of a seed never used in training).

    ``marked_share``: that share of each batch shows a marked cube or sphere (None: a cube or sphere is
    marked with probability 0.5, so 1/6 of the objects are marked). ``regions``: a region evaluator,
    also trained on each colour render's true regions (soft cross-entropy per cell)."""
    from meshfusion.checkpoint import atomic_write_text, save_checkpoint
    from meshfusion.toyworld.dataset import sample_objects
    from meshfusion.toyworld.renderer import ToyRenderer

    torch.manual_seed(seed)
    rng = random.Random(seed)
    gen = torch.Generator().manual_seed(seed)
    renderer = ToyRenderer(size=EVAL_RESOLUTION, max_batch=batch)
    model = ToyEvaluator(colour_width=colour_width, camera=camera, regions=regions)
    opt = torch.optim.AdamW(model.parameters(), lr=2e-3, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=2e-3, total_steps=steps, pct_start=0.1)
    ce = nn.CrossEntropyLoss(reduction="none")
    t0 = time.time()
    for step in range(steps):
        objs = sample_objects(batch, rng, mark_probability=0.5, marked_share=marked_share)
        if regions:
            x, tex, cam, mark_mask, body_mask = _jittered_batch(renderer, objs, gen, rng, with_masks=True)
        else:
            x, tex, cam = _jittered_batch(renderer, objs, gen, rng)
        x = _augment(x, gen)
        ys = torch.tensor([SHAPES.index(o.shape) for o in objs])
        yc = torch.tensor([COLOURS.index(o.colour) for o in objs])
        ym = torch.tensor([COLOURS.index(o.mark) + 1 if o.mark else 0 for o in objs])
        logits = model(x, cam, gamma=torch.exp(0.5 * torch.randn(batch, generator=gen)), return_regions=regions)  # gamma ~ logN(0, 0.5)
        ls, lc, lm = logits[:3]
        keep = (~tex).float()
        per_image = ce(lc, yc) + ce(lm, ym)
        if regions:  # soft cross-entropy per cell, averaged over the 8×8 cells
            per_image = per_image - (region_shares(mark_mask, body_mask) * logits[3].log_softmax(1)).sum(1).mean((1, 2))
        loss = ce(ls, ys).mean() + (keep * per_image).sum() / keep.sum().clamp_min(1)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        if step % 100 == 0:
            print(f"evaluator step {step} loss {loss.item():.4f} {time.time() - t0:.0f}s", flush=True)
    model.eval()
    acc = {"jittered": evaluator_accuracy(model, renderer, seed=seed + 999),
           "spec_renders": evaluator_accuracy(model, renderer, seed=seed + 998, jitter=False),
           "held_out_combinations": evaluator_accuracy(model, renderer, seed=seed + 997, jitter=False, held_out_only=True)}
    acc["train_steps"], acc["train_seconds"] = steps, round(time.time() - t0, 1)
    share = MARKED_SHARE_IN_TRAINING if marked_share is None else marked_share
    save_checkpoint(out, dict(model.state_dict()), {"kind": "meshfusion-toy-evaluator", "marked_share": share})
    atomic_write_text(Path(out).with_suffix(".json"), json.dumps(acc, indent=2) + "\n")
    return acc


def evaluator_accuracy(model: ToyEvaluator, renderer, seed: int, n: int = 2000, jitter: bool = True, held_out_only: bool = False) -> dict:
    """Single-view accuracy on fresh renders (25% textureless: shape only) from an unseen seed.

    All plain and marked prompts (held-out combinations included), or only the held-out ones."""
    from meshfusion.toyworld.world import HELD_OUT, marked_prompts, plain_prompts

    rng = random.Random(seed)
    gen = torch.Generator().manual_seed(seed)
    everything = sorted(HELD_OUT, key=lambda p: p.caption()) if held_out_only else plain_prompts() + marked_prompts()
    objs = [rng.choice(everything) for _ in range(n)]
    correct = {"shape": 0, "colour": 0, "mark": 0, "coloured": 0, "plain": 0, "plain_colour": 0, "plain_mark": 0}
    by_pixels = {least: [0, 0, 0] for least in VISIBLE_PIXEL_STEPS}  # views, colour right, mark right
    with torch.no_grad():
        for i in range(0, n, 100):
            chunk = objs[i : i + 100]
            x, tex, cam, mark_mask, body_mask = _jittered_batch(renderer, chunk, gen, rng, textureless_p=0.25, jitter=jitter, with_masks=True)
            mark_px, body_px = mark_mask.sum((1, 2)), body_mask.sum((1, 2))
            ls, lc, lm = model(x, cam if model.uses_camera else None)
            for k, o in enumerate(chunk):
                correct["shape"] += int(ls[k].argmax()) == SHAPES.index(o.shape)
                if tex[k]:
                    continue
                correct["coloured"] += 1
                colour_right = int(lc[k].argmax()) == COLOURS.index(o.colour)
                mark_right = int(lm[k].argmax()) == (COLOURS.index(o.mark) + 1 if o.mark else 0)
                correct["colour"] += colour_right
                correct["mark"] += mark_right
                if not o.mark:
                    correct["plain"] += 1
                    correct["plain_colour"] += colour_right
                    correct["plain_mark"] += mark_right
                    continue
                shown = min(int(mark_px[k]), int(body_px[k]))
                for least in VISIBLE_PIXEL_STEPS:
                    if shown >= least:
                        by_pixels[least][0] += 1
                        by_pixels[least][1] += colour_right
                        by_pixels[least][2] += mark_right
    nc = max(correct["coloured"], 1)
    visible, visible_colour, visible_mark = by_pixels[VISIBLE_PIXELS]
    # A marked object seen from its front shows mostly the mark, and from behind none of it: one view
    # cannot always tell its body colour or its mark. The *_visible figures keep the views that show both.
    return {"shape_acc": correct["shape"] / n, "colour_acc": correct["colour"] / nc,
            "colour_acc_plain_objects": correct["plain_colour"] / max(correct["plain"], 1),
            "mark_acc_plain_objects": correct["plain_mark"] / max(correct["plain"], 1),
            "mark_acc_single_view": correct["mark"] / nc,
            "colour_acc_marked_visible": visible_colour / max(visible, 1),
            "mark_acc_marked_visible": visible_mark / max(visible, 1),
            "marked_views_visible": visible,
            "marked_by_visible_pixels": {str(k): {"views": v, "colour_acc": c / max(v, 1), "mark_acc": m / max(v, 1)}
                                         for k, (v, c, m) in by_pixels.items()},
            "renders": n, "seed": seed}


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description="train the toy-world evaluator")
    ap.add_argument("--out", type=Path, default=WEIGHTS)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--colour-width", type=int, default=16, help="channels of the colour branch's first block")
    ap.add_argument("--marked-share", type=float, default=None, help="share of marked objects per batch (default: 1/6)")
    kind = ap.add_mutually_exclusive_group()
    kind.add_argument("--camera", action="store_true", help="the colour branch also sees the camera (camera-pooled features)")
    kind.add_argument("--regions", action="store_true", help="the colour branch sees the camera and labels background, body and mark")
    args = ap.parse_args()
    torch.set_num_threads(1)
    print(json.dumps(train_evaluator(args.out, steps=args.steps, colour_width=args.colour_width, marked_share=args.marked_share,
                                     camera=args.camera, regions=args.regions), indent=2))
