"""ACT (Action Chunking with Transformers, Zhao et al. RSS 2023) as a Runner: ``act``.

``methods.act.common`` and ``methods.act.base`` hold what it shares with Diffusion Policy (the
joint-space demo dataset, normalisation, the transformers ResNet-18 encoder, the image
augmentation, chunked execution, the training loop)."""
from __future__ import annotations

from typing import Any

from methods.act.config import ACTConfig
from methods.act.runner import ACTRunner


def bench_train(profile: str = "smoke", iterations: int | None = None, **kw: Any) -> dict:
    """Iterations/s, peak memory and per-chunk inference latency of ACT at a profile's sizes."""
    return ACTRunner.bench_train(profile, iterations, **kw)


__all__ = ["ACTConfig", "ACTRunner", "bench_train"]
