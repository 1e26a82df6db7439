"""Analytic synthetic RGB-D cameras (a table plane plus boxes) for tests and benchmarks.

No renderer: depth is ray-cast exactly against the plane ``z = plane_z`` and axis-aligned boxes,
so tests know the true geometry of every pixel.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tasks.types import CameraObs

__all__ = ["look_at", "pinhole_intrinsics", "Box", "render_plane_and_boxes", "default_rig"]

#: Depth written for pixels that hit nothing (beyond the default max depth -> dropped).
BACKGROUND_DEPTH: float = 10.0


def look_at(eye: Sequence[float], target: Sequence[float], up: Sequence[float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """4x4 camera-to-world transform of a camera at ``eye`` looking at ``target`` (OpenCV axes:
    x right, y down, z forward)."""
    eye_a, tgt = np.asarray(eye, np.float64), np.asarray(target, np.float64)
    z = tgt - eye_a
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, np.float64))
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("view direction parallel to up")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye_a
    return T


def pinhole_intrinsics(height: int, width: int, fov_y_deg: float = 60.0) -> np.ndarray:
    """K with square pixels, vertical field of view ``fov_y_deg`` and the principal point at the
    image centre (pixel centres at integer (u, v))."""
    f = 0.5 * height / np.tan(np.deg2rad(fov_y_deg) / 2)
    return np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])


@dataclass
class Box:
    centre: tuple[float, float, float]
    half_extents: tuple[float, float, float]
    body_id: int = 1
    rgb: tuple[int, int, int] = (200, 40, 40)


def render_plane_and_boxes(
    intrinsics: np.ndarray,
    extrinsics: np.ndarray,
    height: int,
    width: int,
    plane_z: float = 0.76,
    boxes: Sequence[Box] = (),
    plane_id: int = 0,
    depth_noise: float = 0.0,
    seed: int = 0,
) -> CameraObs:
    """A CameraObs of the plane ``z = plane_z`` (seg ``plane_id``) and ``boxes``; background
    pixels get depth :data:`BACKGROUND_DEPTH` and seg -1. ``depth_noise`` adds N(0, s^2) metres."""
    K, T = np.asarray(intrinsics, np.float64), np.asarray(extrinsics, np.float64)
    rows, cols = np.indices((height, width))
    pix = np.stack([cols, rows, np.ones_like(cols)], -1).reshape(-1, 3).astype(np.float64)
    dirs = pix @ (T[:3, :3] @ np.linalg.inv(K)).T  # world direction per unit camera-z
    eye = T[:3, 3]
    n = dirs.shape[0]
    depth = np.full(n, np.inf)
    seg = np.full(n, -1, np.int32)
    rgb = np.zeros((n, 3), np.uint8)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_plane = (plane_z - eye[2]) / dirs[:, 2]
    hit = np.isfinite(t_plane) & (t_plane > 0)
    depth[hit], seg[hit] = t_plane[hit], plane_id
    hit_pts = eye + t_plane[hit, None] * dirs[hit]
    checker = ((np.floor(hit_pts[:, 0] / 0.1) + np.floor(hit_pts[:, 1] / 0.1)) % 2).astype(np.uint8)
    rgb[hit] = np.stack([120 + 60 * checker, 110 + 60 * checker, 100 + 60 * checker], 1)
    for box in boxes:
        lo = np.asarray(box.centre) - np.asarray(box.half_extents)
        hi = np.asarray(box.centre) + np.asarray(box.half_extents)
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (lo - eye) / dirs, (hi - eye) / dirs
        t_near = np.nanmax(np.minimum(t1, t2), 1)
        t_far = np.nanmin(np.maximum(t1, t2), 1)
        hit = (t_near <= t_far) & (t_near > 0) & (t_near < depth)
        depth[hit], seg[hit], rgb[hit] = t_near[hit], box.body_id, box.rgb
    depth[~np.isfinite(depth)] = BACKGROUND_DEPTH
    if depth_noise > 0:
        depth = depth + np.random.default_rng(seed).normal(0.0, depth_noise, n) * (seg >= 0)
    return CameraObs(
        rgb=rgb.reshape(height, width, 3),
        depth=depth.reshape(height, width).astype(np.float32),
        seg=seg.reshape(height, width),
        intrinsics=K,
        extrinsics=T,
    )


def default_rig(
    height: int = 128,
    width: int = 128,
    plane_z: float = 0.76,
    depth_noise: float = 0.001,
    seed: int = 0,
) -> dict[str, CameraObs]:
    """Three cameras named as ``tasks.scene.CAMERA_NAMES`` (front, left_wrist, right_wrist) over a
    table with a box - a stand-in for a task observation."""
    box = Box(centre=(0.0, 0.0, plane_z + 0.1), half_extents=(0.1, 0.15, 0.1), body_id=1)
    poses = {
        "front": ((1.3, 0.0, plane_z + 0.8), (0.0, 0.0, plane_z)),
        "left_wrist": ((0.35, -0.55, plane_z + 0.45), (0.0, 0.0, plane_z + 0.05)),
        "right_wrist": ((0.35, 0.55, plane_z + 0.45), (0.0, 0.0, plane_z + 0.05)),
    }
    K = pinhole_intrinsics(height, width, 60.0)
    return {
        name: render_plane_and_boxes(K, look_at(eye, tgt), height, width, plane_z, [box],
                                     depth_noise=depth_noise, seed=seed + i)
        for i, (name, (eye, tgt)) in enumerate(poses.items())
    }
