"""Diffusion Policy (Chi et al., RSS 2023) as Runners: ``diffusion_policy`` (CNN-based 1-D temporal
U-Net with FiLM; ``backbone: transformer`` for the time-series diffusion transformer) and
``diffusion_policy_transformer``. Noise schedules from ``diffusers`` (DDPM, DDIM as an option);
EMA from ``diffusers.training_utils``. The dataset, normalisation, image encoder, augmentation and
chunked execution are shared with ACT (``methods.joint_chunk``)."""
from __future__ import annotations

from methods.diffusion_policy.config import DiffusionPolicyConfig, DiffusionTransformerConfig
from methods.diffusion_policy.runner import DiffusionPolicyRunner, DiffusionTransformerRunner, make_noise_scheduler


__all__ = ["DiffusionPolicyConfig", "DiffusionTransformerConfig", "DiffusionPolicyRunner",
           "DiffusionTransformerRunner", "make_noise_scheduler"]
