"""Which torch device a run trains on (``--device``), for the trainer and its CLI."""

from __future__ import annotations

import torch

from apr_learning.rl.config import ConfigError


def resolve_device(name: str) -> torch.device:
    """cpu / cuda / auto (CUDA when present); asking for missing CUDA is an error."""
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("--device cuda requested but torch sees no CUDA device: use --device cpu")
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    return torch.device(name)
