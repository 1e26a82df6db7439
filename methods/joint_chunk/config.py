"""The configuration ACT and Diffusion Policy share: ``JointChunkConfig``, the fields and checks of
a joint-space chunking method (training loop sizes, the camera images and their ResNet encoder,
the image augmentation, chunked execution). A method's own config subclasses it, adds its model's
fields, names the field that holds its chunk length (``CHUNK_FIELD``) and lists its own fields
that must be positive as ``PositiveInt``.
"""
from __future__ import annotations

from dataclasses import field
from typing import ClassVar, Literal

from pydantic import PositiveInt, field_validator, model_validator
from pydantic.dataclasses import dataclass

from methods.config import ConfigError, ListOrTuple, MethodConfig, Number


@dataclass
class JointChunkConfig(MethodConfig):
    #: the subclass's field that holds the predicted chunk's length (``execute_steps`` is at most it)
    CHUNK_FIELD: ClassVar[str]
    # runtime options a loaded checkpoint takes from the current config, not from its own header
    RUNTIME_FIELDS: ClassVar[tuple[str, ...]] = ("execute_steps", "device", "num_threads", "seed", "profile")

    # training
    steps: PositiveInt = 20
    checkpoint_every: int = 10
    log_every: int = 1
    batch_size: PositiveInt = 8
    lr: Number = 1e-4
    # observations
    image_size: PositiveInt = 32
    cameras: ListOrTuple[list[str]] | None = None      # None: every camera of the training demos
    backbone_depths: ListOrTuple[list[int]] = field(default_factory=lambda: [1, 1, 1, 1])
    backbone_widths: ListOrTuple[list[int]] = field(default_factory=lambda: [8, 16, 32, 64])
    backbone_norm: Literal["group", "batch"] = "group"  # "group": GroupNorm for BatchNorm | "batch": transformers'
    backbone_path: str | None = None    # local dir of a pretrained transformers ResNet
    augment: bool = False               # ACT's (Mobile ALOHA's) image augmentation: random crop, rotation, colour
    crop_ratio: Number = 0.95
    rotate_deg: Number = 5.0
    color_jitter: bool = True
    # acting
    execute_steps: int | None = None    # None: the whole chunk, then re-plan
    device: str = "cpu"
    num_threads: int = 0                # >0: torch.set_num_threads (1 on shared CPUs: OpenMP spins badly)

    @field_validator("crop_ratio")
    @classmethod
    def _crop_ratio(cls, v):
        if not 0 < v <= 1:
            raise ConfigError(f"crop_ratio: must be in (0, 1], got {v}")
        return v

    @model_validator(mode="after")
    def _execute_steps(self):
        chunk = getattr(self, self.CHUNK_FIELD)
        if self.execute_steps is not None and not 1 <= self.execute_steps <= chunk:
            raise ConfigError(f"execute_steps: must be in 1..{self.CHUNK_FIELD} ({chunk}), got {self.execute_steps}")
        return self
