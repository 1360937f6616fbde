"""Priors: the Prior interface, the embedded toy prior, and diffusers priors from local folders.

``--prior toy`` (default) is the embedded toy prior. ``sd:DIR`` names a local Stable Diffusion
1.x/2.x folder as diffusers saves it, ``if:DIR`` a DeepFloyd IF stage-I folder (see
``meshfusion.priors.diffusers_prior``; needs ``pip install meshfusion[diffusers]``).
"""

from __future__ import annotations

from meshfusion.errors import UserError
from meshfusion.prompt import check_prompt_text

PRIOR_NAMES_HELP = "toy (the embedded prior), sd:DIR (Stable Diffusion folder), if:DIR (DeepFloyd IF folder)"


def parse_prior_name(prior_name: str) -> tuple[str, str | None]:
    """'toy' -> ('toy', None); 'sd:DIR' -> ('sd', 'DIR'); 'if:DIR' -> ('if', 'DIR'); else UserError."""
    if prior_name == "toy":
        return "toy", None
    kind, sep, folder = prior_name.partition(":")
    if sep and kind in ("sd", "if") and folder:
        return kind, folder
    raise UserError(f"unknown prior '{prior_name}'; choose {PRIOR_NAMES_HELP}")


def validate_prompt(prior_name: str, prompt: str) -> None:
    """Raise UserError if the prompt is empty, too long, or not representable by the named prior,
    or if the prior itself cannot be used (a missing or incomplete diffusers folder)."""
    check_prompt_text(prompt)
    kind, folder = parse_prior_name(prior_name)
    if kind == "toy":
        from meshfusion.prompt import parse_toy_prompt

        parse_toy_prompt(prompt)
        return
    from meshfusion.priors import diffusers_prior

    diffusers_prior.validate_folder(kind, folder)


def load_prior(prior_name: str, device: str = "cpu", **kwargs):
    """Load the named prior (frozen). Toy-only keyword arguments (use_camera) are ignored by others."""
    kind, folder = parse_prior_name(prior_name)
    if kind == "toy":
        from meshfusion.priors.toy import ToyPrior

        return ToyPrior(device=device, **kwargs)
    from meshfusion.priors import diffusers_prior

    return diffusers_prior.load_diffusers_prior(kind, folder, device=device)


def prior_from_config(config, use_camera: bool = True):
    """The prior a run asks for (``config`` is a RunConfig), with its device and memory options."""
    kind, folder = parse_prior_name(config.prior)
    if kind == "toy":
        return load_prior("toy", config.device, use_camera=use_camera)
    from meshfusion.priors import diffusers_prior

    return diffusers_prior.load_diffusers_prior(
        kind, folder, device=config.device, dtype=None if config.prior_dtype == "auto" else config.prior_dtype,
        attention_slicing=config.prior_attention_slicing, cpu_offload=config.prior_cpu_offload,
        negative_prompt=config.prior_negative_prompt, perp_neg=config.prior_perp_neg)


def check_prior_available(prior_name: str) -> None:
    """Cheap check, before a run folder is created, that the prior's weights are there."""
    kind, folder = parse_prior_name(prior_name)
    if kind == "toy":
        from meshfusion.priors.toy import toy_weights_path

        path = toy_weights_path()
        if not path.exists():
            raise UserError(f"the toy prior's weights are missing ({path}); reinstall meshfusion or train them: meshfusion prior train --out DIR")
        return
    from meshfusion.priors import diffusers_prior

    diffusers_prior.validate_folder(kind, folder)


def preflight_prompt_and_prior(config, prompt: str) -> None:
    """A stage's preflight: before anything is written, the prior's weights exist and it can represent the prompt."""
    check_prior_available(config.prior)
    validate_prompt(config.prior, prompt)
