"""ACT's typed configuration and its smoke / cpu / paper profiles.

``paper`` holds the values of the paper's hyperparameter table (Table "hparam_combined": lr 3e-5,
4 encoder / 7 decoder layers, feedforward 3200, hidden 512, 8 heads, chunk 100, beta 10,
dropout 0.1), of its text (batch 32, 128x128 images, temporal aggregation off, ResNet-18) and,
for the backbone's learning rate (1e-5, a second parameter group), of act-plus-plus.
``TABLE_ROWS`` maps the table's row names to the fields the reports render them from. Values the
paper does not give (training steps, weight decay, latent size) follow the Mobile ALOHA repository
the paper adapted and are marked as such.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

from methods.config import ConfigError, MethodConfig
from methods.joint_chunk.common import RESNET18_DEPTHS, RESNET18_WIDTHS


@dataclass
class ACTConfig(MethodConfig):
    # training
    steps: int = 20
    checkpoint_every: int = 10
    log_every: int = 1
    batch_size: int = 8
    lr: float = 1e-4
    lr_backbone: float | None = None   # the backbone's group; None: the same as lr (paper: 1e-5, act-plus-plus)
    weight_decay: float = 1e-4          # Mobile ALOHA's default (not in the paper's table)
    # model
    hidden_dim: int = 32
    nheads: int = 2
    dim_feedforward: int = 64
    enc_layers: int = 1
    dec_layers: int = 1
    dropout: float = 0.1
    latent_dim: int = 32                # Mobile ALOHA's default (not in the paper's table)
    chunk_size: int = 10
    kl_weight: float = 10.0             # the paper's "beta"
    # observations
    image_size: int = 32
    cameras: list[str] | None = None    # None: every camera of the training demos
    backbone_depths: list[int] = field(default_factory=lambda: [1, 1, 1, 1])
    backbone_widths: list[int] = field(default_factory=lambda: [8, 16, 32, 64])
    backbone_norm: str = "group"        # "group" (random init) | "batch" (transformers' BatchNorm)
    backbone_path: str | None = None    # local dir of a pretrained transformers ResNet
    augment: bool = False               # Mobile ALOHA trains ACT without image augmentation
    crop_ratio: float = 0.95
    rotate_deg: float = 5.0
    color_jitter: bool = True
    # acting
    execute_steps: int | None = None    # None: the whole chunk, then re-plan
    temporal_agg: bool = False          # the paper: off (it did not help)
    temporal_agg_k: float = 0.01
    device: str = "cpu"
    num_threads: int = 0                # >0: torch.set_num_threads (1 on shared CPUs: OpenMP spins badly)

    TABLE_ROWS: ClassVar[dict[str, str]] = {
        "learning rate": "lr", "# encoder layers": "enc_layers", "# decoder layers": "dec_layers",
        "feedforward dimension": "dim_feedforward", "hidden dimension": "hidden_dim", "# heads": "nheads",
        "chunk size": "chunk_size", "beta": "kl_weight", "dropout": "dropout"}
    # runtime options a loaded checkpoint takes from the current config, not from its own header
    RUNTIME_FIELDS: ClassVar[tuple[str, ...]] = ("execute_steps", "temporal_agg", "temporal_agg_k", "device", "num_threads",
                                                 "seed", "profile")

    PROFILES: ClassVar[dict] = {
        "smoke": {},
        "cpu": dict(steps=5000, checkpoint_every=1000, log_every=10, batch_size=16, lr=1e-4,
                    hidden_dim=128, nheads=4, dim_feedforward=512, enc_layers=2, dec_layers=3, dropout=0.1,
                    chunk_size=50, kl_weight=10.0, image_size=64, backbone_depths=[1, 1, 1, 1],
                    backbone_widths=[32, 64, 128, 256]),
        # paper: act-plus-plus trains the backbone at lr_backbone 1e-5 beside the main rate (its
        # ImageNet ResNet-18 is fine-tuned). cpu keeps one rate for both groups: it trains a
        # randomly initialised backbone, which must learn its features from scratch in 5,000 steps,
        # and its committed results were trained so.
        "paper": dict(steps=100_000, checkpoint_every=10_000, log_every=100, batch_size=32, lr=3e-5, lr_backbone=1e-5,
                      hidden_dim=512, nheads=8, dim_feedforward=3200, enc_layers=4, dec_layers=7, dropout=0.1,
                      chunk_size=100, kl_weight=10.0, image_size=128, backbone_depths=RESNET18_DEPTHS,
                      backbone_widths=RESNET18_WIDTHS, temporal_agg=False),
    }

    def __post_init__(self) -> None:
        for k in ("steps", "batch_size", "hidden_dim", "nheads", "dim_feedforward", "enc_layers", "dec_layers",
                  "chunk_size", "image_size", "latent_dim"):
            if getattr(self, k) <= 0:
                raise ConfigError(f"{k}: must be positive, got {getattr(self, k)}")
        if self.hidden_dim % self.nheads or self.hidden_dim % 2:
            raise ConfigError(f"hidden_dim: {self.hidden_dim} must be even and divisible by nheads ({self.nheads})")
        if self.execute_steps is not None and not 1 <= self.execute_steps <= self.chunk_size:
            raise ConfigError(f"execute_steps: must be in 1..chunk_size ({self.chunk_size}), got {self.execute_steps}")
        if not 0 < self.crop_ratio <= 1:
            raise ConfigError(f"crop_ratio: must be in (0, 1], got {self.crop_ratio}")
        if self.cameras is not None:
            self.cameras = list(self.cameras)
