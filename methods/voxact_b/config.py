"""VoxAct-B's configuration: one (pydantic) dataclass, three profiles. The ``paper`` profile is the paper's
appendix ("Additional Implementation Details") and PerAct's defaults where the paper is silent.

Two networks (``network``): ``peract``, the official one (``methods/voxact_b/perceiver_io.py``:
PerAct's PerceiverIO encoder layer for layer, with VoxAct-B's arm prediction), which the ``paper``
profile runs; and ``compact`` (``methods/voxact_b/model.py``), this project's own smaller design
(GELU, 1x1x1 stem, voxel tokens of ``token_dim`` channels with the proprioception, arm-ID and
keyframe-index embeddings added, max-pooled heads), which the ``cpu`` and ``smoke`` profiles keep:
the cpu profile's committed results were trained with it, and at the cpu sizes it learns in the
time a laptop has (measurements below). Both train and act through the same runner code."""
from __future__ import annotations

from dataclasses import field
from typing import ClassVar, Literal

from pydantic import field_validator, model_validator
from pydantic.dataclasses import dataclass

from methods.config import ConfigError, ListOrTuple, MethodConfig, Number

# paper: the official network at VoxAct-B's configuration (peract/conf/method/PERACT_BC.yaml and the
# training scripts: 50^3 voxels, patches 5 / stride 5, 2048 x 512 latents, depth 6, 8 latent heads,
# im_channels 64 -> tokens of 64 voxel + 64 proprioception channels, final_dim 64, arm prediction)
_PAPER = dict(network="peract", voxel_size=50, stem_channels=64, token_dim=128, latents=2048, latent_dim=512,
              layers=6, heads=8, lr=5e-4, batch_size=1, steps=400_000, checkpoint_every=10_000,
              device="cuda")   # a GPU training: never silently on the CPU (harness/sweep/stages.py)
# cpu: PerAct's +-12.5 cm / +-45 degree augmentation is far more than 10 demos and a few thousand
# steps can absorb (measured on open_drawer, acting policy, 1500 steps, held-out keyframes: mean
# translation error 6.4 cm with +-6 cm / +-20 degrees, 4.8 cm with +-3 cm / +-10 degrees, and the
# paper's range left the training error at 9.4 cm); +-3 cm covers the detector's centroid error.
# No dropout: the heads read max-pooled tokens, and the max over dropout-scaled activations is
# larger than over the same activations in eval mode, so heads fitted with dropout misread eval
# features (measured after 5000 steps with dropout 0.1, acting policy, 30 training samples: the
# collide cross-entropy 0.001 in train mode, 16.1 in eval mode; rotation 1.5 vs 12.9).
# Measured on open_drawer (acting policy, 2000 steps, 77 keyframe samples of 6 validation demos,
# `python -m harness keyframe-error`): merging the repeated "stopped" keyframes and a Gaussian
# next-best-voxel target alone, 5.3 cm mean error and the gripper state right 88% of the time; with
# the keyframe-index embedding 4.5 cm one-hot / 3.6 cm Gaussian, gripper and collide 100% (the
# handle keyframe: 2.9 cm instead of 8.8 cm, where the policy had stayed at the pre-grasp);
# PerAct's 3x3x3 final block 4.4 cm at half the training speed (3.4 vs 7.6 it/s), left out.
_CPU = dict(network="compact", voxel_size=50, stem_channels=8, token_dim=64, latents=128, latent_dim=128, layers=2, heads=4,
            lr=1e-3, optimizer="adam", batch_size=2, steps=10_000, checkpoint_every=2000,
            aug_translation=0.03, aug_yaw_deg=10.0, dropout=0.0, final_conv=False,
            merge_repeated_keyframes=True, step_embedding=True, trans_label_sigma=1.0)
_SMOKE = dict(network="compact", voxel_size=20, stem_channels=4, token_dim=16, latents=8, latent_dim=16, layers=1, heads=2,
              lr=1e-3, batch_size=2, steps=6, checkpoint_every=3, image_size=96, episode_length=4,
              final_conv=False, merge_repeated_keyframes=True, step_embedding=True, trans_label_sigma=1.0)


@dataclass
class VoxActBConfig(MethodConfig):
    PROFILES: ClassVar[dict] = {"smoke": _SMOKE, "cpu": _CPU, "paper": _PAPER}
    # fields added after the committed results were recorded, at the value that reproduces the
    # code from before them (methods.config.MethodConfig.identity)
    ADDED_FIELDS: ClassVar[dict] = {"network": "compact", "proprio": "both_arms", "keyframe_buffers": None,
                                    "arm_order": "stabilizing_first", "test_detector": None, "test_detector_config": {}}
    #: fields only evaluation reads: left out of the training stages' identity, so a cell that
    #: changes them evaluates the same trainings (harness.sweep.plan)
    EVALUATION_ONLY: ClassVar[tuple[str, ...]] = ("test_detector", "test_detector_config")

    # --- perception (the VLM stage and the alpha crop)
    voxel_size: int = 50                  # V: V^3 voxels
    crop: bool = True                     # False: "w/o VLMs", the full 2 m scene cube with the same V
    alpha: Number | None = None           # crop side = alpha * 2 m; None: the paper's per-task alpha
    auto_alpha: bool = False              # appendix "Automatic Selection of alpha"
    detector: str = "sim_mask"            # evaluation detector; the paper's is owlvit_sam (needs weights)
    detector_config: dict = field(default_factory=dict)
    # the detector of validation and test where it differs from the one training's auto-alpha
    # reads (e.g. learned, on sim_mask's trainings: the gap is perception's cost); None: detector
    test_detector: str | None = None
    test_detector_config: dict = field(default_factory=dict)
    cameras: ListOrTuple[tuple[str, ...]] = ("front", "left_wrist", "right_wrist")
    image_size: int = 128
    # --- the policies
    # "left_right": "w/o acting and stabilizing", PerActs
    policy_mode: Literal["acting_stabilizing", "left_right"] = "acting_stabilizing"
    arm_id_loss: bool = True                   # False: "w/o arm ID"
    # --- the Perceiver (PerAct's PerceiverIO)
    network: Literal["peract", "compact"] = "peract"   # the official network or this project's: module doc
    stem_channels: int = 64
    patch: int = 5
    token_dim: int = 128                  # peract: 2 x stem_channels (voxel + proprioception channels)
    latents: int = 2048
    latent_dim: int = 512
    layers: int = 6
    heads: int = 8
    dropout: Number = 0.1
    final_conv: bool = True                # PerAct's 3x3x3 conv block before the translation head
    step_embedding: bool = False           # a learned embedding of the keyframe index (model.py)
    text_encoder: str = "learned"          # or a local path of a transformers CLIP text model
    # "both_arms": 7 inputs (VoxAct-B's); "own_arm": 4 (PerAct's single-arm policy)
    proprio: Literal["both_arms", "own_arm"] = "both_arms"
    rotation_resolution: int = 5
    # --- training
    lr: Number = 5e-4
    optimizer: Literal["lamb", "adam"] = "lamb"
    weight_decay: Number = 1e-6
    batch_size: int = 1
    steps: int = 400_000
    checkpoint_every: int = 10_000
    trans_label_sigma: Number = 0.0       # > 0: Gaussian next-best-voxel target (voxels); 0: one-hot (paper)
    aug_translation: Number = 0.125       # metres, each axis (PerAct's SE(3) augmentation)
    aug_yaw_deg: Number = 45.0
    demo_augmentation_every: int = 10     # extra inputs every k frames between keyframes (PerAct)
    merge_repeated_keyframes: bool = False  # drop "stopped" keyframes that repeat the previous pose (data.py)
    # None: the demos' stored keyframes (stopped buffer 4 for the acting arm, 12 for the
    # stabilizing arm: VoxAct-B's); {"left": n, "right": m}: recomputed from the recorded gripper
    # states and joint velocities with a buffer by physical arm (PerAct's single-arm policies)
    keyframe_buffers: dict | None = None
    # --- rollout
    episode_length: int = 25              # keyframe predictions per arm (official code: 25)
    execution: Literal["alternate", "concurrent"] = "alternate"   # "alternate": one arm a turn, arm_order
    # the turns: stabilizing, acting, ... (VoxAct-B) or left, right, ... (PerActs)
    arm_order: Literal["stabilizing_first", "left_first"] = "stabilizing_first"
    device: str = "cpu"
    num_threads: int = 1                  # torch intra-op threads, as ACT's (0: torch's default; 1: one worker a core)

    @field_validator("keyframe_buffers")
    @classmethod
    def _keyframe_buffers(cls, kb):
        if kb is not None:
            if set(kb) != {"left", "right"} or \
                    not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in kb.values()):
                raise ConfigError(f"keyframe_buffers: a positive integer for each of left and right, got {kb!r}")
            kb = {"left": kb["left"], "right": kb["right"]}
        return kb

    @model_validator(mode="after")
    def _network(self):
        if self.voxel_size % self.patch:
            raise ConfigError(f"voxel_size: {self.voxel_size} is not a multiple of patch {self.patch}")
        if self.network == "peract":
            if self.token_dim != 2 * self.stem_channels:
                raise ConfigError(f"token_dim: the official network's tokens are the {self.stem_channels} voxel "
                                  f"channels beside as many proprioception channels: {2 * self.stem_channels}, "
                                  f"got {self.token_dim}")
            if self.latent_dim % self.heads:
                raise ConfigError(f"heads: latent_dim {self.latent_dim} is not a multiple of {self.heads} heads")
            if self.step_embedding:
                raise ConfigError("step_embedding: the official network reads the keyframe index as the "
                                  "proprioception's timestep; it has no keyframe-index embedding")
            if not self.final_conv:
                raise ConfigError("final_conv: the official network always has PerAct's 3x3x3 final block")
        return self
