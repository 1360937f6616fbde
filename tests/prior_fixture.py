"""A toy prior for stage tests: the shipped weights when built, else random weights (fast, deterministic)."""

import pytest
import torch


@pytest.fixture(scope="session")
def prior_env(tmp_path_factory):
    """Environment variables for a child `meshfusion` process that make it use a usable toy prior."""
    from meshfusion.priors.toy import DEFAULT_WEIGHTS
    from meshfusion.priors.toy_model import ToyDiffusionModel
    from meshfusion.priors.training import export_weights

    if DEFAULT_WEIGHTS.exists():
        return {}
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("prior") / "toy_prior.safetensors"
    export_weights(ToyDiffusionModel(), path, {"test": True})
    return {"MESHFUSION_TOY_PRIOR": str(path)}
