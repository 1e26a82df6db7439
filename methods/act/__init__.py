"""ACT (Action Chunking with Transformers, Zhao et al. RSS 2023) as a Runner: ``act``.

``methods.joint_chunk`` holds what it shares with Diffusion Policy (the
joint-space demo dataset, normalisation, the transformers ResNet-18 encoder, the image
augmentation, chunked execution, the training loop)."""
from __future__ import annotations

from methods.act.config import ACTConfig
from methods.act.runner import ACTRunner

__all__ = ["ACTConfig", "ACTRunner"]
