"""Checkpoints: tensors in safetensors, everything else in JSON, nothing unpickled.

One checkpoint is one ``.safetensors`` file. Its header metadata holds two strings:
``meta`` (JSON: step, config, RNG states that are not tensors, anything small) and
``sha256`` (a checksum over the tensor payload, so a truncated or bit-flipped file
is detected on load). Writes are atomic: temp file, fsync, rename.
"""

from __future__ import annotations

import hashlib
import json
import re
import warnings
from pathlib import Path
from typing import Any

import torch

from meshfusion.atomic import atomic_write_bytes, atomic_write_text  # noqa: F401  (re-exported)

CHECKPOINT_PATTERN = re.compile(r"^ckpt_(\d{8})\.safetensors$")


class CheckpointError(Exception):
    """A checkpoint file is missing, truncated, corrupt or does not match what is expected."""


def _payload_checksum(tensors: dict[str, torch.Tensor]) -> str:
    digest = hashlib.sha256()
    for name in sorted(tensors):
        t = tensors[name].detach().contiguous().cpu()
        digest.update(name.encode())
        digest.update(str(t.dtype).encode())
        digest.update(str(tuple(t.shape)).encode())
        # reshape(-1): a 0-dim tensor (Adam's step) cannot be viewed as bytes; same bytes otherwise.
        digest.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return digest.hexdigest()


def save_checkpoint(path: Path, tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> None:
    """Save tensors + JSON-able ``meta`` atomically to ``path``."""
    from safetensors.torch import save

    clean = {k: v.detach().contiguous().cpu() for k, v in tensors.items()}
    header = {"meta": json.dumps(meta, sort_keys=True), "sha256": _payload_checksum(clean)}
    atomic_write_bytes(Path(path), save(clean, metadata=header))


def load_checkpoint(path: Path) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Load and verify a checkpoint. Raises CheckpointError if it is unreadable or corrupt."""
    from safetensors import safe_open
    from safetensors.torch import load

    path = Path(path)
    try:
        data = path.read_bytes()
        tensors = load(data)
        with safe_open(str(path), framework="pt") as f:
            header = f.metadata() or {}
    except FileNotFoundError as e:
        raise CheckpointError(f"checkpoint not found: {path}") from e
    except Exception as e:  # safetensors raises several types on truncated input
        raise CheckpointError(f"checkpoint {path} is unreadable ({type(e).__name__}: {e})") from e
    if "sha256" not in header or "meta" not in header:
        raise CheckpointError(f"checkpoint {path} has no meshfusion header")
    if _payload_checksum(tensors) != header["sha256"]:
        raise CheckpointError(f"checkpoint {path} fails its checksum (corrupt)")
    return tensors, json.loads(header["meta"])


def checkpoint_path(folder: Path, step: int) -> Path:
    return Path(folder) / f"ckpt_{step:08d}.safetensors"


def list_checkpoints(folder: Path) -> list[Path]:
    """Checkpoint files in ``folder``, newest (highest step) first."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in folder.iterdir() if (m := CHECKPOINT_PATTERN.match(p.name))]
    return [p for _, p in sorted(found, reverse=True)]


def latest_checkpoint(folder: Path) -> tuple[Path, dict[str, torch.Tensor], dict[str, Any]] | None:
    """The newest checkpoint in ``folder`` that loads and verifies; corrupt ones are skipped with a warning."""
    for path in list_checkpoints(folder):
        try:
            tensors, meta = load_checkpoint(path)
        except CheckpointError as e:
            warnings.warn(f"{e}; falling back to the previous checkpoint", stacklevel=2)
            continue
        return path, tensors, meta
    return None


def prune_checkpoints(folder: Path, keep: int = 2) -> None:
    """Delete all but the ``keep`` newest checkpoints (keeping one older than the newest guards against corruption)."""
    for path in list_checkpoints(folder)[keep:]:
        path.unlink(missing_ok=True)


# --- optimiser and RNG state as tensors + JSON -------------------------------------------------


def optimizer_to_tensors(opt: torch.optim.Optimizer, prefix: str = "optim") -> tuple[dict[str, torch.Tensor], dict]:
    """Split ``opt.state_dict()`` into tensors and a JSON-able remainder."""
    sd = opt.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    state_meta: dict[str, dict] = {}
    for pid, pstate in sd["state"].items():
        entry = {}
        for key, value in pstate.items():
            if torch.is_tensor(value):
                tensors[f"{prefix}.{pid}.{key}"] = value
                entry[key] = "__tensor__"
            else:
                entry[key] = value
        state_meta[str(pid)] = entry
    return tensors, {"state": state_meta, "param_groups": sd["param_groups"]}


def optimizer_from_tensors(
    opt: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], meta: dict, prefix: str = "optim"
) -> None:
    state = {}
    for pid, entry in meta["state"].items():
        state[int(pid)] = {
            k: (tensors[f"{prefix}.{pid}.{k}"] if v == "__tensor__" else v) for k, v in entry.items()
        }
    opt.load_state_dict({"state": state, "param_groups": meta["param_groups"]})


def rng_to_tensors(generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
    out = {"rng.torch": torch.get_rng_state()}
    if generator is not None:
        out["rng.generator"] = generator.get_state()
    return out


def rng_from_tensors(tensors: dict[str, torch.Tensor], generator: torch.Generator | None = None) -> None:
    torch.set_rng_state(tensors["rng.torch"])
    if generator is not None and "rng.generator" in tensors:
        generator.set_state(tensors["rng.generator"])


def split_prefix(tensors: dict[str, torch.Tensor], prefix: str) -> dict[str, torch.Tensor]:
    """The entries under ``prefix.`` with the prefix removed."""
    n = len(prefix) + 1
    return {k[n:]: v for k, v in tensors.items() if k.startswith(prefix + ".")}


def load_state_strict(module: torch.nn.Module, state: dict[str, torch.Tensor], what: str) -> None:
    """``module.load_state_dict`` that names missing and unexpected keys in a CheckpointError."""
    expected = set(module.state_dict())
    got = set(state)
    missing, unexpected = sorted(expected - got), sorted(got - expected)
    if missing or unexpected:
        raise CheckpointError(f"{what}: missing keys {missing[:5]}, unexpected keys {unexpected[:5]}")
    module.load_state_dict(state, strict=True)
