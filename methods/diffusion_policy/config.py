"""Diffusion Policy's typed configuration and its smoke / cpu / paper profiles.

``paper`` holds the values of the paper's hyperparameter table (lr 1e-4, weight decay 1e-3 for
the transformer, 8 layers, embedding 256, 4 heads, chunk (action horizon) 100, attention dropout
0.3, 100 train and 100 test diffusion steps, EMA power 0.75) and its text (batch 32, 128x128
images, the image augmentation of ACT). ``TABLE_ROWS`` maps the table's rows to fields. Values
the paper does not give follow Chi et al.'s reference implementation (and the Mobile ALOHA
repository's Diffusion Policy the paper adapted) and are marked so. The training, observation and
acting fields it shares with ACT are ``methods.joint_chunk.config.JointChunkConfig``'s.
"""
from __future__ import annotations

from dataclasses import field
from typing import ClassVar, Literal

from pydantic import PositiveInt, model_validator
from pydantic.dataclasses import dataclass

from methods.config import ConfigError, ListOrTuple, Number
from methods.joint_chunk.common import RESNET18_DEPTHS, RESNET18_WIDTHS
from methods.joint_chunk.config import JointChunkConfig


@dataclass
class DiffusionPolicyConfig(JointChunkConfig):
    # "cnn": 1-D temporal U-Net with FiLM | "transformer": time-series diffusion transformer
    backbone: Literal["cnn", "transformer"] = "cnn"
    # training (steps, batch_size, lr, ...: JointChunkConfig)
    weight_decay: Number = 1e-6         # the U-Net's (Chi et al.); the transformer uses transformer_weight_decay
    transformer_weight_decay: Number = 1e-3
    obs_encoder_weight_decay: Number = 1e-6
    # None: (0.95, 0.999) for the U-Net, (0.9, 0.95) for the transformer (Chi et al.)
    betas: ListOrTuple[list[Number]] | None = None
    warmup_steps: int = 5               # cosine schedule with linear warm-up (Chi et al.: 500 / 1000)
    ema_power: Number = 0.75
    ema_max_decay: Number = 0.9999
    # diffusion
    horizon: PositiveInt = 16           # the action prediction horizon (the table's "chunk size")
    train_diffusion_steps: PositiveInt = 100
    inference_diffusion_steps: PositiveInt = 100
    scheduler: Literal["ddpm", "ddim"] = "ddpm"     # both from diffusers
    beta_schedule: str = "squaredcos_cap_v2"
    # U-Net
    down_dims: ListOrTuple[list[int]] = field(default_factory=lambda: [32, 64, 128])
    kernel_size: int = 5
    n_groups: int = 8
    diffusion_step_embed_dim: int = 32
    # transformer
    n_layer: PositiveInt = 2
    n_head: PositiveInt = 2
    n_emb: PositiveInt = 32
    p_drop_attn: Number = 0.3
    p_drop_emb: Number = 0.0
    causal_attn: bool = True
    # observations (image_size, cameras, the backbone: JointChunkConfig; Chi et al. swap BatchNorm
    # for GroupNorm (EMA), backbone_norm's default)
    num_keypoints: int = 32             # spatial softmax keypoints per camera
    feature_dim: int = 64               # per-camera image feature
    augment: bool = True                # ACT's (Mobile ALOHA's) augmentation, as the paper did
    # acting (execute_steps: None, the whole horizon, then re-plan; device, num_threads: JointChunkConfig)

    CHUNK_FIELD: ClassVar[str] = "horizon"
    TABLE_ROWS: ClassVar[dict[str, str]] = {
        "learning rate": "lr", "weight decay (for transformer only)": "transformer_weight_decay",
        "# layers": "n_layer", "embedding dimension": "n_emb", "# heads": "n_head", "chunk size": "horizon",
        "attention dropout probability": "p_drop_attn", "train diffusion steps": "train_diffusion_steps",
        "test diffusion steps": "inference_diffusion_steps", "ema power": "ema_power"}
    RUNTIME_FIELDS: ClassVar[tuple[str, ...]] = JointChunkConfig.RUNTIME_FIELDS + ("inference_diffusion_steps",
                                                                                   "scheduler")

    PROFILES: ClassVar[dict] = {
        "smoke": {},
        "cpu": dict(steps=3000, checkpoint_every=500, log_every=10, batch_size=16, lr=1e-4, warmup_steps=200,
                    horizon=48, down_dims=[64, 128, 256], diffusion_step_embed_dim=64, n_layer=4, n_head=4, n_emb=128,
                    image_size=64, backbone_widths=[32, 64, 128, 256], inference_diffusion_steps=100),
        "paper": dict(device="cuda", steps=100_000, checkpoint_every=10_000, log_every=100, batch_size=32, lr=1e-4,
                      transformer_weight_decay=1e-3, warmup_steps=500, horizon=100, train_diffusion_steps=100,
                      inference_diffusion_steps=100, scheduler="ddpm", ema_power=0.75,
                      down_dims=[256, 512, 1024], diffusion_step_embed_dim=256, n_layer=8, n_head=4, n_emb=256,
                      p_drop_attn=0.3, image_size=128, backbone_depths=RESNET18_DEPTHS,
                      backbone_widths=RESNET18_WIDTHS),
    }

    @model_validator(mode="after")
    def _networks(self):
        if self.inference_diffusion_steps > self.train_diffusion_steps:
            raise ConfigError(f"inference_diffusion_steps: {self.inference_diffusion_steps} exceeds "
                              f"train_diffusion_steps ({self.train_diffusion_steps})")
        if self.backbone == "cnn":
            k = 2 ** (len(self.down_dims) - 1)
            if self.horizon % k:
                raise ConfigError(f"horizon: the U-Net with {len(self.down_dims)} levels needs a multiple of {k}, "
                                  f"got {self.horizon}")
        if self.n_emb % self.n_head:
            raise ConfigError(f"n_emb: {self.n_emb} must be divisible by n_head ({self.n_head})")
        return self


@dataclass
class DiffusionTransformerConfig(DiffusionPolicyConfig):
    """The same options with the time-series diffusion transformer as default (the paper's
    better variant on Open Drawer and Open Jar)."""
    backbone: Literal["cnn", "transformer"] = "transformer"
    PROFILES: ClassVar[dict] = {k: {**v, "backbone": "transformer"} for k, v in DiffusionPolicyConfig.PROFILES.items()}
