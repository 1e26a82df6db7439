"""ACT's typed configuration and its smoke / cpu / paper profiles.

``paper`` holds the values of the paper's hyperparameter table (Table "hparam_combined": lr 3e-5,
4 encoder / 7 decoder layers, feedforward 3200, hidden 512, 8 heads, chunk 100, beta 10,
dropout 0.1), of its text (batch 32, 128x128 images, temporal aggregation off, ResNet-18) and,
for the backbone's learning rate (1e-5, a second parameter group), of act-plus-plus.
``TABLE_ROWS`` maps the table's row names to the fields the reports render them from. Values the
paper does not give (training steps, weight decay, latent size) follow the Mobile ALOHA repository
the paper adapted and are marked as such. The training, observation and acting fields it shares
with Diffusion Policy are ``methods.joint_chunk.config.JointChunkConfig``'s.
"""
from __future__ import annotations

from typing import ClassVar

from pydantic import PositiveInt, model_validator
from pydantic.dataclasses import dataclass

from methods.config import ConfigError, Number
from methods.joint_chunk.common import RESNET18_DEPTHS, RESNET18_WIDTHS
from methods.joint_chunk.config import JointChunkConfig


@dataclass
class ACTConfig(JointChunkConfig):
    # training (steps, batch_size, lr, ...: JointChunkConfig)
    lr_backbone: Number | None = None   # the backbone's group; None: the same as lr (paper: 1e-5, act-plus-plus)
    weight_decay: Number = 1e-4         # Mobile ALOHA's default (not in the paper's table)
    # model
    hidden_dim: PositiveInt = 32
    nheads: PositiveInt = 2
    dim_feedforward: PositiveInt = 64
    enc_layers: PositiveInt = 1
    dec_layers: PositiveInt = 1
    dropout: Number = 0.1
    latent_dim: PositiveInt = 32        # Mobile ALOHA's default (not in the paper's table)
    chunk_size: PositiveInt = 10
    kl_weight: Number = 10.0            # the paper's "beta"
    # observations (image_size, cameras, the backbone, augment: JointChunkConfig; Mobile ALOHA trains
    # ACT without image augmentation, augment's default)
    # acting (execute_steps, device, num_threads: JointChunkConfig)
    temporal_agg: bool = False          # the paper: off (it did not help)
    temporal_agg_k: Number = 0.01

    CHUNK_FIELD: ClassVar[str] = "chunk_size"
    TABLE_ROWS: ClassVar[dict[str, str]] = {
        "learning rate": "lr", "# encoder layers": "enc_layers", "# decoder layers": "dec_layers",
        "feedforward dimension": "dim_feedforward", "hidden dimension": "hidden_dim", "# heads": "nheads",
        "chunk size": "chunk_size", "beta": "kl_weight", "dropout": "dropout"}
    RUNTIME_FIELDS: ClassVar[tuple[str, ...]] = JointChunkConfig.RUNTIME_FIELDS + ("temporal_agg", "temporal_agg_k")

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
        "paper": dict(device="cuda", steps=100_000, checkpoint_every=10_000, log_every=100, batch_size=32, lr=3e-5, lr_backbone=1e-5,
                      hidden_dim=512, nheads=8, dim_feedforward=3200, enc_layers=4, dec_layers=7, dropout=0.1,
                      chunk_size=100, kl_weight=10.0, image_size=128, backbone_depths=RESNET18_DEPTHS,
                      backbone_widths=RESNET18_WIDTHS, temporal_agg=False),
    }

    @model_validator(mode="after")
    def _heads(self):
        if self.hidden_dim % self.nheads or self.hidden_dim % 2:
            raise ConfigError(f"hidden_dim: {self.hidden_dim} must be even and divisible by nheads ({self.nheads})")
        return self
