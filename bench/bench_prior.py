"""Benchmark of the embedded toy prior: sample accuracy judged by the evaluator, the view word's effect, SDS speed.

    python bench/bench_prior.py [--samples 16] [--weights PATH] [--update-card]
    python bench/bench_prior.py --camera-only [--weights PATH]   (how far the prior follows the camera, seconds)
    python bench/bench_prior.py --train-step-only [--threads 2]   (one training step and one batch's renders, ms)

Targets (issue 4): shape and colour right ≥ 95% over 16 samples per training prompt, ≥ 80% on the
held-out combinations; the view word visibly changes the sample; one SDS call at batch 1 with CFG
≤ 15 ms at 32×32 and ≤ 40 ms at 64×64 on 2 cores.
"""

from __future__ import annotations

import argparse
import functools
import json
import time
from pathlib import Path

import torch

from meshfusion.eval.evaluator import load_evaluator
from meshfusion.priors.sampling import cameras_for_prompts, ddim_sample
from meshfusion.priors.toy import ToyPrior, load_toy_model, toy_weights_path
from meshfusion.toyworld.world import HELD_OUT, ToyPrompt, training_prompts


def judge_batch(evaluator, images, cams):
    """The evaluator's single-view shape, colour and mark indices [B] each for images [B, 3, H, W] from cameras cams [B]."""
    from meshfusion.eval.evaluator import evaluator_camera

    with torch.no_grad():
        ls, lc, lm = evaluator(images, evaluator_camera(cams) if evaluator.uses_camera else None)
    return ls.argmax(-1), lc.argmax(-1), lm.argmax(-1)


class _Tally:
    """Counts of the evaluator's verdicts on images of known prompts."""

    def __init__(self):
        self.n = self.marked = self.shape = self.colour = self.plain_colour = self.mark = 0
        self.per_prompt: dict[str, list[int]] = {}

    def add(self, evaluator, images, cams, prompts, keep=None) -> list[bool]:
        """Tally the verdicts on images of prompts seen from cams (only where ``keep``); returns whether each colour was named right."""
        from meshfusion.toyworld.world import COLOURS, SHAPES

        s, c, m = judge_batch(evaluator, images, cams)
        for k, p in enumerate(prompts):
            if keep is not None and not keep[k]:
                continue
            ok_s, ok_c = int(s[k]) == SHAPES.index(p.shape), int(c[k]) == COLOURS.index(p.colour)
            self.n += 1
            self.shape += ok_s
            self.colour += ok_c
            self.per_prompt.setdefault(p.caption(), []).append(int(ok_s and ok_c))
            if p.mark:
                self.marked += 1
                self.mark += int(m[k]) == COLOURS.index(p.mark) + 1
            else:
                self.plain_colour += ok_c
        return [int(c[k]) == COLOURS.index(p.colour) for k, p in enumerate(prompts)]

    def summary(self) -> dict:
        return {"shape_acc": self.shape / self.n, "colour_acc": self.colour / self.n,
                "colour_acc_plain_prompts": self.plain_colour / max(self.n - self.marked, 1),
                "mark_acc_single_view": self.mark / max(self.marked, 1)}


def sample_accuracy(model, evaluator, prompts, n, steps, guidance, seed=0, chunk=192):
    """The evaluator's verdicts on n samples per prompt, and on true renders of the same cameras (the
    ceiling the evaluator allows: one view of a marked object does not always show its colour and mark)."""
    g = torch.Generator().manual_seed(seed)
    g_true = torch.Generator().manual_seed(seed + 100)  # lights and backgrounds of the true renders, apart from the sampler's stream
    flat = [p for p in prompts for _ in range(n)]
    samples, truth, where_truth_right = _Tally(), _Tally(), _Tally()
    for i in range(0, len(flat), chunk):
        ps = flat[i : i + chunk]
        ps_v, cams = cameras_for_prompts(ps, g)
        images = ddim_sample(model, ps_v, cams, guidance=guidance, steps=steps, generator=g)
        samples.add(evaluator, images, cams, ps)
        truth_colour_right = truth.add(evaluator, _true_renders(ps, cams, g_true), cams, ps)
        where_truth_right.add(evaluator, images, cams, ps, keep=truth_colour_right)
    worst = sorted(((sum(v) / len(v), k) for k, v in samples.per_prompt.items()))[:5]
    return {"samples": len(flat), **samples.summary(), "worst_prompts": [(k, round(a, 3)) for a, k in worst],
            "true_renders": truth.summary(),
            # the samples whose camera shows the true object's colour to the evaluator
            "where_true_render_colour_right": {"samples": where_truth_right.n, **where_truth_right.summary()}}


@functools.lru_cache(maxsize=1)
def _renderer():
    """One GL renderer for the whole benchmark (creating one opens an EGL context)."""
    from meshfusion.priors.toy_model import RESOLUTION
    from meshfusion.toyworld.renderer import ToyRenderer

    return ToyRenderer(RESOLUTION)


def _true_renders(prompts, cams, generator):
    """Renders of the toy world for (prompt, camera) pairs, with the spec's light and background: [B, 3, H, W]."""
    import numpy as np

    from meshfusion.cameras import light_directions

    lights = light_directions(cams, generator).numpy()
    backgrounds = (0.25 + 0.75 * torch.rand(len(prompts), generator=generator)).numpy()
    im = _renderer().render([(p.shape, p.colour, p.mark) for p in prompts], cams, lights, backgrounds)
    return torch.from_numpy(np.ascontiguousarray(im[..., :3].transpose(0, 3, 1, 2)))


def evaluator_on_ground_truth(evaluator):
    """The evaluator's four-view verdict (the one stage results get) on the ground-truth mesh of every
    plain and marked prompt, held-out ones included: the share named right, overall and held out."""
    from meshfusion.cameras import four_views
    from meshfusion.eval.evaluator import judge
    from meshfusion.eval.metrics import four_view_images
    from meshfusion.toyworld.shapes import ground_truth_mesh
    from meshfusion.toyworld.world import marked_prompts, plain_prompts

    out = {}
    prompts = plain_prompts() + marked_prompts()
    verdicts = [(p, judge(evaluator, four_view_images(ground_truth_mesh(p)), four_views())) for p in prompts]
    for name, sel in (("all", verdicts), ("held_out", [v for v in verdicts if v[0] in HELD_OUT]), ("marked", [v for v in verdicts if v[0].mark])):
        out[name] = {"prompts": len(sel), **{f"{k}_acc": sum(j[k] == getattr(p, k) for p, j in sel) / len(sel) for k in ("shape", "colour", "mark")}}
    return {"evaluator_four_views_ground_truth": out}


def red_share(images):
    """Share of pixels that are red: red channel above 0.25 and over twice green and blue (shading keeps the hue)."""
    r, g, b = images[:, 0], images[:, 1], images[:, 2]
    return float(((r > 0.25) & (r > 2 * g) & (r > 2 * b)).float().mean())


def view_word_effect(model, evaluator, n=32, steps=20, guidance=7.5):
    """'a white cube with a red front' by view word, in samples and in true renders of the same cameras:
    the share of red pixels, and the share of images the evaluator judges to have a red mark."""
    from meshfusion.toyworld.world import COLOURS

    def judged_red_mark(images, cams):
        return round(float((judge_batch(evaluator, images, cams)[2] == COLOURS.index("red") + 1).float().mean()), 4)

    pixels, judged = {}, {}
    for view in ("front", "side", "back", "overhead"):
        g = torch.Generator().manual_seed(1)
        ps, cams = cameras_for_prompts([ToyPrompt("cube", "white", "red", view)] * n, g)
        imgs = ddim_sample(model, ps, cams, guidance=guidance, steps=steps, generator=g)
        truth = _true_renders(ps, cams, g)
        pixels[view] = {"samples": round(red_share(imgs), 4), "true_renders": round(red_share(truth), 4)}
        judged[view] = {"samples": judged_red_mark(imgs, cams), "true_renders": judged_red_mark(truth, cams)}
    return {"red_pixel_share": pixels, "judged_red_mark": judged}


def silhouette_bias(model, n=48, steps=20, guidances=(7.5, 20.0)):
    """How the samples' silhouettes differ from true renders of the same cameras, in pixel rows (32×32 images).

    The silhouette is where an image differs from its border's median colour by more than 0.2 in some
    channel. A positive 'bottom' means the samples reach lower than the object does; SDS inherits
    such a bias (stage 1's flat-based shapes extend below their base)."""
    out = {}
    for guidance in guidances:
        rows = {}
        for shape, colour in [("cube", "blue"), ("cylinder", "red"), ("cone", "purple"), ("pyramid", "green"), ("sphere", "blue"), ("torus", "red")]:
            g = torch.Generator().manual_seed(0)
            ps, cams = cameras_for_prompts([ToyPrompt(shape, colour)] * n, g)
            samples = ddim_sample(model, ps, cams, guidance=guidance, steps=steps, generator=g)
            truth = _true_renders(ps, cams, g)
            (ts, bs, hs), (tt, bt, ht) = _silhouette_rows(samples), _silhouette_rows(truth)
            ok = (hs > 0) & (ht > 0)
            rows[shape] = {"top": round(float((tt - ts)[ok].mean()), 2), "bottom": round(float((bs - bt)[ok].mean()), 2),
                           "height_ratio": round(float((hs / ht.clamp_min(1))[ok].mean()), 3)}
        out[str(guidance)] = rows
    return {"silhouette_bias_rows": out, "note": "top > 0: the sample reaches higher than the object; bottom > 0: lower"}


def camera_sensitivity(model, n=32, turn_deg=45.0, ts=(950, 800, 600)):
    """How far the prior follows the camera: the change of its clean-image estimate x̂0 when the camera
    turns by ``turn_deg`` of azimuth, as a share of how much true renders change (at each t in ``ts``).

    x_t is the same noised true render for both cameras, so only the camera features differ (no view
    word). "samples": the same share for DDIM samples (20 steps, guidance 7.5) from the same noise. At high t the image says little about the pose, so a prior that follows the camera
    should move x̂0 by a good share of the truth's change; one that ignores it scores near 0. The
    control is the same measure for the shape token (cube → sphere at one camera)."""
    import numpy as np

    from meshfusion.cameras import Cameras
    from meshfusion.priors.toy_model import camera_features, make_scheduler, prompt_tokens

    ac = make_scheduler().alphas_cumprod.float()
    g = torch.Generator().manual_seed(0)
    dist, el = torch.full((n,), 2.3), torch.full((n,), 15.0)

    def renders(objs, cams):  # light from each camera, mid-grey background: only the pose differs
        az, e = torch.deg2rad(cams.azimuth_deg), torch.deg2rad(cams.elevation_deg)
        light = torch.stack([e.cos() * az.sin(), e.sin(), e.cos() * az.cos()], dim=1).numpy().astype(np.float32)
        im = _renderer().render(objs, cams, light, np.full(len(objs), 0.6))
        return torch.from_numpy(np.ascontiguousarray(im[..., :3].transpose(0, 3, 1, 2))) * 2 - 1

    def x0_hat(x_t, t, a, tokens, cams):
        with torch.no_grad():
            eps = model(x_t, torch.full((len(x_t),), t), tokens, camera_features(cams.azimuth_deg, cams.elevation_deg, cams.distance))
        return (x_t - (1 - a).sqrt() * eps) / a.sqrt()

    def share(x0_a, x0_b, truth_a, truth_b):
        return round(float((x0_b - x0_a).flatten(1).norm(dim=1).mean() / (truth_b - truth_a).flatten(1).norm(dim=1).mean()), 3)

    out = {}
    for prompt in (ToyPrompt("cube", "white", "red"), ToyPrompt("cube", "blue"), ToyPrompt("pyramid", "orange"), ToyPrompt("torus", "green")):
        az = torch.rand(n, generator=g) * 360
        cam_a, cam_b = Cameras(az, el, dist), Cameras((az + turn_deg) % 360, el, dist)
        objs = [(prompt.shape, prompt.colour, prompt.mark)] * n
        truth_a, truth_b = renders(objs, cam_a), renders(objs, cam_b)
        tokens = prompt_tokens([prompt] * n)
        row = {}
        for t in ts:
            a = ac[t]
            x_t = a.sqrt() * truth_a + (1 - a).sqrt() * torch.randn(truth_a.shape, generator=g)
            row[f"t{t}"] = share(x0_hat(x_t, t, a, tokens, cam_a), x0_hat(x_t, t, a, tokens, cam_b), truth_a, truth_b)
        # the samples themselves: DDIM from the same noise for both cameras
        s_a, s_b = (ddim_sample(model, [prompt] * n, c, guidance=7.5, steps=20, generator=torch.Generator().manual_seed(1)) * 2 - 1
                    for c in (cam_a, cam_b))
        row["samples"] = share(s_a, s_b, truth_a, truth_b)
        out[prompt.caption()] = row
    cams = Cameras(torch.rand(n, generator=g) * 360, el, dist)
    cube, sphere = renders([("cube", "blue", None)] * n, cams), renders([("sphere", "blue", None)] * n, cams)
    control = {}
    for t in ts:
        a = ac[t]
        x_t = a.sqrt() * cube + (1 - a).sqrt() * torch.randn(cube.shape, generator=g)
        control[f"t{t}"] = share(x0_hat(x_t, t, a, prompt_tokens([ToyPrompt("cube", "blue")] * n), cams),
                                 x0_hat(x_t, t, a, prompt_tokens([ToyPrompt("sphere", "blue")] * n), cams), cube, sphere)
    return {"camera_sensitivity": {f"{turn_deg:g} degree turn": out, "control: cube -> sphere token": control,
                                   "note": "change of x0-hat as a share of the true renders' change; 0 = the camera is ignored"}}


def _silhouette_rows(images):
    """(top row, bottom row, height) of each image's silhouette [B] each; empty silhouettes have height 0."""
    border = torch.cat([images[:, :, 0], images[:, :, -1], images[:, :, :, 0], images[:, :, :, -1]], dim=2)
    bg = border.median(dim=2).values[:, :, None, None]
    mask = (images - bg).abs().amax(1) > 0.2  # [B, H, W]
    rows = mask.sum(2) >= 2  # [B, H]: a row with at least two object pixels
    idx = torch.arange(images.shape[-2]).float()
    top = torch.where(rows, idx, torch.full_like(idx, 1e9)).amin(1)
    bottom = torch.where(rows, idx, torch.full_like(idx, -1e9)).amax(1)
    height = rows.sum(1).float()
    return top, bottom, height


def sds_speed(res, weights=None, reps=30):
    prior = ToyPrior(weights=weights)
    from meshfusion.cameras import sample_cameras

    cams = sample_cameras(1, torch.Generator().manual_seed(0))
    cond = prior.condition("a red cube", cams)
    img = torch.rand(1, 3, res, res, requires_grad=True)
    for _ in range(3):
        prior.sds(img, cond).loss.backward()
    t = time.perf_counter()
    for _ in range(reps):
        prior.sds(img, cond).loss.backward()
    return (time.perf_counter() - t) / reps * 1000


def sds_speeds(weights=None) -> dict:
    """ms per SDS call at batch 1 with CFG (a UNet batch of 2), renders of 32² and 64² (resized to the prior's 32²)."""
    return {"sds_ms_batch1_cfg": {str(r): round(sds_speed(r, weights), 2) for r in (32, 64)}}


def train_step_speed(weights=None, reps=12) -> dict:
    """Median ms of one training step of `meshfusion prior train` (batch 64, the v-weighted loss of
    the shipped prior's command) on the shipped network, from random images, prompts and cameras,
    and of rendering one training batch (most of the rest of a loop iteration: the captions' tokens
    and the dropout and noise draws are left out)."""
    import copy
    import statistics

    from meshfusion.priors.toy_model import RESOLUTION, camera_features, make_scheduler
    from meshfusion.priors.training import BATCH, LR, loss_weights, training_step
    from meshfusion.toyworld.dataset import TrainingBatches
    from meshfusion.toyworld.renderer import ToyRenderer

    model = load_toy_model(weights).train().requires_grad_(True)
    ema = copy.deepcopy(model).requires_grad_(False)
    opt = torch.optim.AdamW(model.parameters(), lr=LR, weight_decay=0.0)
    alphas_cumprod = make_scheduler().alphas_cumprod
    t_weights = loss_weights(alphas_cumprod, "v")
    g = torch.Generator().manual_seed(0)
    step_ms = []
    for step in range(reps + 3):  # the first 3 warm up
        x = torch.rand(BATCH, 3, RESOLUTION, RESOLUTION, generator=g) * 2 - 1
        tokens = torch.randint(0, 5, (BATCH, 4), generator=g)
        cam = camera_features(torch.rand(BATCH, generator=g) * 360, torch.rand(BATCH, generator=g) * 90 - 10, torch.full((BATCH,), 2.3))
        t = torch.randint(0, 1000, (BATCH,), generator=g)
        noise = torch.randn(x.shape, generator=g)
        t0 = time.perf_counter()
        training_step(model, ema, opt, x, tokens, cam, t, noise, alphas_cumprod, t_weights, "v", step)
        step_ms.append((time.perf_counter() - t0) * 1000)
    data = TrainingBatches(ToyRenderer(size=RESOLUTION, max_batch=BATCH), seed=1, marked_share=0.4)
    render_ms = []
    for _ in range(reps + 1):
        t0 = time.perf_counter()
        data.next(BATCH)
        render_ms.append((time.perf_counter() - t0) * 1000)
    return {"batch": BATCH, "train_step_ms": round(statistics.median(step_ms[3:]), 1),
            "render_batch_ms": round(statistics.median(render_ms[1:]), 1)}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=16)
    ap.add_argument("--steps", type=int, default=20, help="DDIM steps")
    # 7.5, as `meshfusion prior sample`: at 3 the samples drift in colour (a red cube comes out orange, brown or purple).
    ap.add_argument("--guidance", type=float, default=7.5)
    ap.add_argument("--weights", type=Path, default=None)
    ap.add_argument("--evaluator", type=Path, default=None, help="evaluator weights (default: the shipped ones)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--update-card", action="store_true")
    ap.add_argument("--sds-only", action="store_true", help="only time the SDS call (a few seconds)")
    ap.add_argument("--camera-only", action="store_true", help="only measure how far the prior follows the camera (seconds)")
    ap.add_argument("--plain-only", action="store_true", help="training prompts without marks only (a quick check mid-training)")
    ap.add_argument("--train-step-only", action="store_true",
                    help="only time one training step and one training batch's renders (a minute)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    if args.train_step_only:
        print(json.dumps({"threads": args.threads, **train_step_speed(args.weights)}, indent=2))
        return
    if args.sds_only:
        print(json.dumps({"threads": args.threads, **sds_speeds(args.weights)}, indent=2))
        return
    model = load_toy_model(args.weights)
    if args.camera_only:
        print(json.dumps(camera_sensitivity(model), indent=2))
        return
    evaluator = load_evaluator(args.evaluator)
    t0 = time.time()
    res = {
        "training_prompts": sample_accuracy(model, evaluator, [p for p in training_prompts() if not (args.plain_only and p.mark)],
                                            args.samples, args.steps, args.guidance),
        "held_out_prompts": sample_accuracy(model, evaluator, sorted(HELD_OUT, key=lambda p: p.caption()), args.samples, args.steps, args.guidance, seed=1),
        "view_word": view_word_effect(model, evaluator, guidance=args.guidance),
        **evaluator_on_ground_truth(evaluator),
        **silhouette_bias(model),
        **camera_sensitivity(model),
        **sds_speeds(args.weights),
        "evaluator": {"weights": str(args.evaluator or "the shipped evaluator.safetensors"),
                      "kind": "regions" if evaluator.uses_regions else "camera" if evaluator.uses_camera else "plain"},
        "ddim_steps": args.steps, "guidance": args.guidance, "threads": args.threads,
        "bench_seconds": round(time.time() - t0, 1),
    }
    print(json.dumps(res, indent=2))
    if args.update_card:
        card_path = (args.weights or toy_weights_path()).with_suffix(".json")
        card = json.loads(card_path.read_text())
        card["measured_sample_accuracy"] = res
        card_path.write_text(json.dumps(card, indent=2, sort_keys=True) + "\n")


if __name__ == "__main__":
    main()
