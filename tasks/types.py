"""Typed observations and actions shared by the tasks, the executor and every method.

Conventions (fixed; every room relies on them):
- World frame: z up, metres. The table top is the plane z = 0 (``tasks.scene.TABLE_Z``).
  Both arms face +x; the LEFT arm's base is at +y, the RIGHT arm's at -y (as the robots see it);
  the front camera looks over the arms from behind. ``tasks.scene`` has the exact poses.
- Quaternions are (x, y, z, w), as PyBullet writes them.
- Cameras follow the OpenCV pinhole convention: camera frame x right, y down, z forward;
  ``intrinsics`` K maps a camera-frame point p to pixel (u, v) = (K @ p)[:2] / p[2], with u the
  column and v the row of the image arrays. ``extrinsics`` is the 4x4 camera-to-world transform.
- Depth is metric distance along the camera's z axis (linearised, not the z-buffer).
- Segmentation holds the PyBullet body unique id of what each pixel sees (-1 for background);
  ``Observation.object_ids`` names the task's bodies.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

Arm = Literal["left", "right"]
ARMS: tuple[Arm, Arm] = ("left", "right")


def other_arm(arm: Arm) -> Arm:
    return "right" if arm == "left" else "left"


@dataclass
class CameraObs:
    rgb: np.ndarray          # (H, W, 3) uint8
    depth: np.ndarray        # (H, W) float32, metres along the optical axis
    seg: np.ndarray          # (H, W) int32, body unique id, -1 background
    intrinsics: np.ndarray   # (3, 3) float64
    extrinsics: np.ndarray   # (4, 4) float64, camera-to-world (OpenCV camera axes)


@dataclass
class ArmObs:
    joint_positions: np.ndarray   # (7,) rad
    joint_velocities: np.ndarray  # (7,) rad/s
    gripper_open: float           # 1.0 open (or opening), 0.0 closed (or closing): the commanded state
    gripper_pose: np.ndarray      # (7,) position xyz + quaternion xyzw of the grasp frame (between the fingertips)
    finger_positions: np.ndarray  # (2,) metres, each finger's joint position (0 closed .. 0.04 open)


@dataclass
class Observation:
    cameras: dict[str, CameraObs]
    arms: dict[str, ArmObs]             # keys "left", "right"
    timestep: int                        # control steps since reset
    object_position: np.ndarray          # (3,) world position of the object of interest (ground truth)
    object_ids: dict[str, int] = field(default_factory=dict)  # body name -> seg id
    goal: str = ""                       # the language goal of this episode (l_as or l_sa)
    acting_arm: str = "left"             # the task's own label (methods must not read it at test time)


@dataclass
class PoseAction:
    """One arm's keyframe action: a gripper pose target, gripper open state and collide flag."""
    position: np.ndarray     # (3,)
    quaternion: np.ndarray   # (4,) xyzw
    gripper_open: bool
    collide: bool = False    # True: plan a collision-free path (RRT-Connect) to the pose


@dataclass
class JointAction:
    """One arm's low-level action: joint position targets (7,) and a gripper command in [0, 1]."""
    joint_positions: np.ndarray
    gripper_open: float
