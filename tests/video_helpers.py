"""A test-only keyframe method for the video and report-page tests, named in sweeps as
``tests.video_helpers:ProbeKeyframeRunner``: it "trains" through the shared training loop (CSV +
TensorBoard logs, real checkpoints) and acts like a voxel keyframe method (the ``voxel_bounds`` / ``voxel_grid`` hooks over
the whole scene at ``config.voxel_size``, ``PoseAction`` targets a few centimetres above the left
gripper)."""
from __future__ import annotations

import numpy as np
import torch
from pydantic.dataclasses import dataclass

from methods.checkpoint import save_checkpoint
from methods.config import ListOrTuple, MethodConfig, Number
from methods.runner import Runner


@dataclass
class ProbeConfig(MethodConfig):
    voxel_size: int = 8
    cameras: ListOrTuple[tuple[str, ...]] = ("front", "left_wrist", "right_wrist")
    keyframes: int = 2            # keyframe actions per episode
    rise: Number = 0.03           # metres above the left gripper per keyframe
    steps: int = 4                # training steps (a checkpoint at the last)


class ProbeKeyframeRunner(Runner):
    name = "probe_keyframe"
    config_cls = ProbeConfig
    policies = ("policy",)

    def train(self, datasets, out_dir, policy=None, progress=True):
        from methods.joint_chunk.common import train_loop
        c = self.config

        def save(step):
            return save_checkpoint(self.checkpoint_path(out_dir, "policy", step),
                                   {"w": torch.zeros(1)}, method=self.name, policy="policy", step=step,
                                   config=c.to_dict())

        ckpts = train_loop(steps=c.steps, checkpoint_every=0, log_every=1, out_dir=out_dir,
                           log_path=self.train_log_path(out_dir, "policy"), desc="probe",
                           step_fn=lambda s: {"loss": 1.0 / s, "lr": 1e-3}, save_fn=save, fields=["loss", "lr"],
                           progress=False)
        return {"policy": ckpts}

    def load(self, checkpoints):
        return None

    def reset(self, env, obs, info):
        from methods.perception.voxel import bounds_for
        self.bounds = bounds_for(1.0)
        self.count = 0

    def voxel_bounds(self):
        return getattr(self, "bounds", None)

    def voxel_grid(self, obs, bounds):
        from methods.perception import fuse_cameras, voxelize
        cloud = fuse_cameras({c: obs.cameras[c] for c in self.config.cameras if c in obs.cameras})
        return voxelize(cloud.points, cloud.colours, bounds, self.config.voxel_size)

    def act(self, obs):
        from tasks.types import PoseAction
        if self.count >= self.config.keyframes:
            return None
        self.count += 1
        pose = np.asarray(obs.arms["left"].gripper_pose, float)
        target = pose[:3] + np.array([0.0, 0.0, self.config.rise])
        return {"left": PoseAction(position=target, quaternion=pose[3:], gripper_open=True)}
