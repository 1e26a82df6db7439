"""Perception for VoxAct-B: RGB-D -> world point cloud -> (cropped) PerAct voxel grid, and the
discretised action space (next-best voxel, 5-degree Euler bins).

Geometry only; the VLM object detection (OWL-ViT + Segment Anything) lives elsewhere and hands
the object position to :func:`bounds_for` as the crop centre.
"""
from .pointcloud import (
    DEFAULT_MAX_DEPTH,
    DEFAULT_MIN_DEPTH,
    PointCloud,
    backproject,
    deproject,
    fuse_cameras,
    project,
    valid_depth_mask,
)
from .actions import (
    canonical_rotation_bins,
    discrete_euler_to_quaternion,
    gripper_pose_to_voxel_action,
    quaternion_to_discrete_euler,
    voxel_action_to_gripper_pose,
)
from .voxel import (
    AUTO_ALPHA_PADDING,
    INDEX,
    NUM_ROTATION_BINS,
    NUM_VOXEL_FEATURES,
    OCCUPANCY,
    PAPER_ALPHA,
    PERACT_VOXEL_SIZE,
    RGB,
    ROTATION_RESOLUTION,
    SCENE_CENTRE,
    SCENE_SIZE_X,
    VOXEL_SIZE,
    XYZ,
    SceneBounds,
    as_bounds,
    auto_alpha,
    bounds_for,
    crop_contains,
    object_extent,
    point_to_voxel_index,
    required_alpha,
    scene_bounds,
    voxel_index_to_point,
    voxelize,
    voxelize_cloud,
)

__all__ = [
    "DEFAULT_MAX_DEPTH", "DEFAULT_MIN_DEPTH", "PointCloud", "backproject", "deproject",
    "fuse_cameras", "project", "valid_depth_mask",
    "AUTO_ALPHA_PADDING", "INDEX", "NUM_ROTATION_BINS", "NUM_VOXEL_FEATURES", "OCCUPANCY",
    "PAPER_ALPHA", "PERACT_VOXEL_SIZE", "RGB", "ROTATION_RESOLUTION", "SCENE_CENTRE",
    "SCENE_SIZE_X", "VOXEL_SIZE", "XYZ", "SceneBounds", "as_bounds", "auto_alpha", "bounds_for",
    "canonical_rotation_bins", "crop_contains", "discrete_euler_to_quaternion",
    "gripper_pose_to_voxel_action", "object_extent", "point_to_voxel_index",
    "quaternion_to_discrete_euler", "required_alpha", "scene_bounds",
    "voxel_action_to_gripper_pose", "voxel_index_to_point", "voxelize", "voxelize_cloud",
]

from .detection import (  # noqa: E402  (OWL-ViT / SAM imports are lazy, inside the detectors)
    DETECTORS,
    Detection,
    Detector,
    DetectorConfigError,
    make_detector,
)
from .roles import assign_roles, goal_for, measure  # noqa: E402

__all__ += ["DETECTORS", "Detection", "Detector", "DetectorConfigError", "make_detector",
            "assign_roles", "goal_for", "measure"]
