"""The discretised action space of VoxAct-B / PerAct: a gripper pose as (next-best voxel,
rotation bins) and back.

Rotations are ``R = 5`` degree Euler bins, ``360 / R = 72`` per axis, converted exactly as
PerAct's ``helpers/utils.py`` does (scipy's extrinsic 'xyz' angles shifted by 180 degrees); the
translation is the voxel of the grid that holds the gripper's position
(:func:`~methods.perception.voxel.point_to_voxel_index`), and back its centre.
"""
from __future__ import annotations

import warnings

import numpy as np
from scipy.spatial.transform import Rotation

from .voxel import (ROTATION_RESOLUTION, VOXEL_SIZE, ArrayLike, BoundsLike, as_float64, point_to_voxel_index,
                    voxel_index_to_point)

__all__ = ["quaternion_to_discrete_euler", "discrete_euler_to_quaternion", "canonical_rotation_bins",
           "gripper_pose_to_voxel_action", "voxel_action_to_gripper_pose"]


# --------------------------------------------------------------------------------------------
# Rotation: quaternion (xyzw) <-> discrete Euler bins (PerAct helpers/utils.py)
# --------------------------------------------------------------------------------------------


def quaternion_to_discrete_euler(quaternion: ArrayLike, resolution: int = ROTATION_RESOLUTION) -> np.ndarray:
    """Euler bins (int64, (..., 3)) of quaternion(s) ``(x, y, z, w)``, exactly as PerAct.

    ``euler = Rotation.as_euler('xyz', degrees=True) + 180`` (in [0, 360]),
    ``bin = round(euler / resolution)`` with ``360 / resolution`` wrapped to 0. So bin ``b``
    means the angle ``b * resolution - 180`` degrees (bin 36 is 0 degrees for R = 5).
    scipy's 'xyz' is the extrinsic x-y-z sequence; the middle angle lies in [-90, 90].
    """
    q = as_float64(quaternion)
    with warnings.catch_warnings():  # gimbal lock (middle angle +-90) is expected: scipy sets
        warnings.filterwarnings("ignore", message="Gimbal lock detected")  # the third angle to 0
        euler = Rotation.from_quat(q.reshape(-1, 4)).as_euler("xyz", degrees=True) + 180.0
    disc = np.around(euler / resolution).astype(np.int64)
    disc[disc == int(360 // resolution)] = 0
    return disc.reshape(q.shape[:-1] + (3,))


def discrete_euler_to_quaternion(discrete_euler: ArrayLike, resolution: int = ROTATION_RESOLUTION) -> np.ndarray:
    """Quaternion(s) ``(x, y, z, w)`` (float64, (..., 4)) of Euler bins, exactly as PerAct."""
    d = as_float64(discrete_euler)
    euler = d.reshape(-1, 3) * resolution - 180.0
    return Rotation.from_euler("xyz", euler, degrees=True).as_quat().reshape(d.shape[:-1] + (4,))


def canonical_rotation_bins(discrete_euler: ArrayLike, resolution: int = ROTATION_RESOLUTION) -> np.ndarray:
    """The bins that :func:`quaternion_to_discrete_euler` yields for the rotation of these bins.

    Euler angles are not unique: bins whose middle (y) angle lies outside (-90, 90) degrees
    (for R = 5: y bin outside 19..53) describe the same rotation as another triple with y inside
    it, and that canonical triple is what demonstrations produce. At gimbal lock (y bin 18 or
    54, i.e. -90 / +90 degrees) only a sum/difference of the outer angles is determined and
    scipy (hence PerAct) puts it all in the first angle, the third bin becoming 36 (0 degrees).
    Bins with y bin in 19..53 are returned unchanged (bins -> quaternion -> bins is the identity
    on them); the map is idempotent everywhere.
    """
    return quaternion_to_discrete_euler(discrete_euler_to_quaternion(discrete_euler, resolution), resolution)


# --------------------------------------------------------------------------------------------
# Gripper pose <-> discrete voxel action
# --------------------------------------------------------------------------------------------


def gripper_pose_to_voxel_action(
    pose: ArrayLike,
    bounds: BoundsLike,
    V: int = VOXEL_SIZE,
    resolution: int = ROTATION_RESOLUTION,
    *,
    clip: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Gripper pose(s) ``(..., 7)`` = position xyz + quaternion xyzw -> (voxel index, Euler bins).

    This is the label of the translation value map ``Q_trans`` (the "next best voxel") and the
    rotation value map ``Q_rot`` (``(psi, theta, phi)`` bins) of each arm.
    """
    p = as_float64(pose)
    return (
        point_to_voxel_index(p[..., :3], bounds, V, clip=clip),
        quaternion_to_discrete_euler(p[..., 3:7], resolution),
    )


def voxel_action_to_gripper_pose(
    voxel_index: ArrayLike,
    rotation_bins: ArrayLike,
    bounds: BoundsLike,
    V: int = VOXEL_SIZE,
    resolution: int = ROTATION_RESOLUTION,
) -> np.ndarray:
    """(voxel index, Euler bins) -> gripper pose(s) ``(..., 7)``: voxel centre + quaternion xyzw."""
    pos = voxel_index_to_point(voxel_index, bounds, V)
    quat = discrete_euler_to_quaternion(rotation_bins, resolution)
    lead = np.broadcast_shapes(pos.shape[:-1], quat.shape[:-1])
    return np.concatenate([np.broadcast_to(pos, lead + (3,)), np.broadcast_to(quat, lead + (4,))], -1)
