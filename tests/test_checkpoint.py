"""Checkpoints: tensors + JSON round trip (model, optimiser, RNG), atomic writes, corruption detection."""

from __future__ import annotations

import json
import random
import warnings

import numpy as np
import pytest
import torch

from meshfusion import checkpoint as ckpt
from meshfusion.runner import _rng_state, _set_rng_state


def _model_and_opt(seed: int = 0):
    torch.manual_seed(seed)
    model = torch.nn.Sequential(torch.nn.Linear(3, 8), torch.nn.Tanh(), torch.nn.Linear(8, 1))
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    return model, opt


def _train(model, opt, gen: torch.Generator, n: int) -> list[float]:
    losses = []
    for _ in range(n):
        x = torch.randn(16, 3, generator=gen)  # [16, 3]
        loss = (model(x).squeeze(-1) - x.sum(-1) + 0.1 * torch.randn(16)).pow(2).mean()  # global RNG too
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    return losses


def _state(model, opt, gen):
    opt_t, opt_meta = ckpt.optimizer_to_tensors(opt)
    tensors = {f"model.{k}": v for k, v in model.state_dict().items()} | opt_t | ckpt.rng_to_tensors(gen)
    return tensors, {"step": 5, "optim": opt_meta, "config": {"stage1": {"steps": 10}}}


def test_round_trip_with_optimiser_and_rng_continues_identically(tmp_path):
    model, opt = _model_and_opt()
    gen = torch.Generator().manual_seed(1)
    _train(model, opt, gen, 5)
    tensors, meta = _state(model, opt, gen)
    path = ckpt.checkpoint_path(tmp_path, 5)
    ckpt.save_checkpoint(path, tensors, meta)
    reference = _train(model, opt, gen, 5)

    model2, opt2 = _model_and_opt(seed=123)  # different init: everything must come from the file
    gen2 = torch.Generator().manual_seed(999)
    loaded, meta2 = ckpt.load_checkpoint(path)
    assert meta2 == json.loads(json.dumps(meta))  # JSON turns tuples (Adam betas) into lists
    ckpt.load_state_strict(model2, ckpt.split_prefix(loaded, "model"), "model")
    ckpt.optimizer_from_tensors(opt2, loaded, meta2["optim"])
    ckpt.rng_from_tensors(loaded, gen2)
    assert _train(model2, opt2, gen2, 5) == reference  # bit-identical


def test_zero_dim_tensors_are_checksummed(tmp_path):
    path = tmp_path / "c.safetensors"
    ckpt.save_checkpoint(path, {"step": torch.tensor(3.0), "empty": torch.zeros(0)}, {})
    tensors, _ = ckpt.load_checkpoint(path)
    assert tensors["step"].item() == 3.0 and tensors["empty"].numel() == 0


def test_runner_rng_state_covers_torch_generator_numpy_python():
    gen = torch.Generator().manual_seed(5)
    torch.manual_seed(1), np.random.seed(2), random.seed(3)
    tensors, meta = _rng_state(gen, "cpu")

    meta = json.loads(json.dumps(meta))  # it must survive the JSON header
    first = (torch.rand(3).tolist(), torch.rand(3, generator=gen).tolist(), np.random.rand(3).tolist(), random.random())
    torch.manual_seed(7), np.random.seed(7), random.seed(7), gen.manual_seed(7)
    _set_rng_state(tensors, meta, gen)
    again = (torch.rand(3).tolist(), torch.rand(3, generator=gen).tolist(), np.random.rand(3).tolist(), random.random())
    assert again == first


def _two_checkpoints(tmp_path):
    for step in (10, 20):
        ckpt.save_checkpoint(ckpt.checkpoint_path(tmp_path, step), {"w": torch.full((64,), float(step))}, {"step": step})
    return ckpt.checkpoint_path(tmp_path, 20)


@pytest.mark.parametrize("damage", ["truncate", "bitflip-payload", "bitflip-header", "empty", "garbage"])
def test_corrupt_newest_checkpoint_falls_back_with_a_warning(tmp_path, damage):
    newest = _two_checkpoints(tmp_path)
    data = bytearray(newest.read_bytes())
    if damage == "truncate":
        data = data[: len(data) - 7]
    elif damage == "bitflip-payload":
        data[-3] ^= 0x01
    elif damage == "bitflip-header":
        data[12] ^= 0x20
    elif damage == "empty":
        data = bytearray()
    else:
        data = bytearray(b"not a checkpoint at all" * 10)
    newest.write_bytes(bytes(data))
    with pytest.raises(ckpt.CheckpointError):
        ckpt.load_checkpoint(newest)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        path, tensors, meta = ckpt.latest_checkpoint(tmp_path)
    assert path == ckpt.checkpoint_path(tmp_path, 10)
    assert meta["step"] == 10 and tensors["w"][0].item() == 10.0
    assert any(newest.name in str(w.message) and "previous" in str(w.message) for w in caught)


def test_all_corrupt_gives_none(tmp_path):
    for p in (ckpt.checkpoint_path(tmp_path, s) for s in (10, 20)):
        p.write_bytes(b"\x00" * 50)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert ckpt.latest_checkpoint(tmp_path) is None
    assert ckpt.latest_checkpoint(tmp_path / "missing") is None


def test_plain_safetensors_without_meshfusion_header_is_refused(tmp_path):
    from safetensors.torch import save_file

    save_file({"w": torch.zeros(2)}, str(tmp_path / "ckpt_00000001.safetensors"))
    with pytest.raises(ckpt.CheckpointError, match="header"):
        ckpt.load_checkpoint(tmp_path / "ckpt_00000001.safetensors")


def test_atomic_write_leaves_no_temp_files_and_prune_keeps_newest_two(tmp_path):
    for step in (1, 2, 3, 4):
        ckpt.save_checkpoint(ckpt.checkpoint_path(tmp_path, step), {"w": torch.zeros(1)}, {"step": step})
    ckpt.prune_checkpoints(tmp_path, keep=2)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt_00000003.safetensors", "ckpt_00000004.safetensors"]


def test_strict_loading_names_missing_and_unexpected_keys():
    model = torch.nn.Linear(2, 2)
    with pytest.raises(ckpt.CheckpointError, match="missing keys \\['bias'\\].*unexpected keys \\['extra'\\]"):
        ckpt.load_state_strict(model, {"weight": torch.zeros(2, 2), "extra": torch.zeros(1)}, "model")
