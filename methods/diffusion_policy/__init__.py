"""Diffusion Policy (Chi et al., RSS 2023) as Runners: ``diffusion_policy`` (CNN-based 1-D temporal
U-Net with FiLM; ``backbone: transformer`` for the time-series diffusion transformer) and
``diffusion_policy_transformer``. Noise schedules from ``diffusers`` (DDPM, DDIM as an option);
EMA from ``diffusers.training_utils``. The dataset, normalisation, image encoder, augmentation and
chunked execution are ACT's (``methods.act.common``)."""
from __future__ import annotations

from typing import Any

from methods.diffusion_policy.config import DiffusionPolicyConfig, DiffusionTransformerConfig
from methods.diffusion_policy.runner import DiffusionPolicyRunner, DiffusionTransformerRunner, make_noise_scheduler


def bench_train(profile: str = "smoke", iterations: int | None = None, backbone: str = "cnn", **kw: Any) -> dict:
    """Iterations/s, peak memory and per-chunk inference latency (the full reverse diffusion)."""
    cls = DiffusionTransformerRunner if backbone == "transformer" else DiffusionPolicyRunner
    return cls.bench_train(profile, iterations, **kw)


__all__ = ["DiffusionPolicyConfig", "DiffusionTransformerConfig", "DiffusionPolicyRunner",
           "DiffusionTransformerRunner", "bench_train", "make_noise_scheduler"]
