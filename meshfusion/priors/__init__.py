"""Priors: the Prior interface, the embedded toy prior, and (later) diffusers priors.

``--prior toy`` (default) is the embedded toy prior. ``sd:DIR`` and ``if:DIR`` name local diffusers
folders (Stable Diffusion, DeepFloyd IF).
"""

from __future__ import annotations

from meshfusion.errors import UserError
from meshfusion.prompt import check_prompt_text

PRIOR_NAMES_HELP = "toy (the embedded prior), sd:DIR (Stable Diffusion folder), if:DIR (DeepFloyd IF folder)"


def validate_prompt(prior_name: str, prompt: str) -> None:
    """Raise UserError if the prompt is empty, too long, or not representable by the named prior."""
    check_prompt_text(prompt)
    if prior_name == "toy":
        from meshfusion.prompt import parse_toy_prompt

        parse_toy_prompt(prompt)
        return
    if prior_name.startswith(("sd:", "if:")):
        raise UserError(f"the diffusers prior '{prior_name}' is not available in this version of meshfusion; use --prior toy")
    raise UserError(f"unknown prior '{prior_name}'; choose {PRIOR_NAMES_HELP}")


def load_prior(prior_name: str, device: str = "cpu", **kwargs):
    """Load the named prior (frozen)."""
    if prior_name == "toy":
        from meshfusion.priors.toy import ToyPrior

        return ToyPrior(device=device, **kwargs)
    validate_prompt(prior_name, "x")  # raises the same clear error for other names
    raise UserError(f"unknown prior '{prior_name}'")
