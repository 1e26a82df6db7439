"""RGB-D back-projection and multi-camera fusion into one world-frame point cloud.

The VoxAct-B voxel grid ``v`` "is reconstructed from RGB-D sensors" (paper, Problem Statement):
every valid depth pixel of the selected cameras (front, left wrist, right wrist in the paper's
default setup; front only in the single-camera ablation) is lifted to a world point carrying the
pixel's colour, and the clouds of all selected cameras are concatenated.

Camera conventions are those of :mod:`tasks.types` (OpenCV pinhole): the pixel at image row ``r``
and column ``c`` has coordinates ``(u, v) = (c, r)``; ``K`` maps a camera-frame point ``p`` to
``(u, v) = (K @ p)[:2] / p[2]``; depth is the camera-frame ``z`` of the surface point; the
extrinsics are the camera-to-world transform. Hence, for a pixel with depth ``d``::

    p_cam   = d * K^-1 @ [u, v, 1]
    p_world = R @ p_cam + t          (R, t from the 4x4 extrinsics)

Everything returns torch tensors; numpy inputs are accepted. Computation runs on ``device``
(default CPU) in ``dtype`` (default float32).
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING, Union

import numpy as np
import torch

if TYPE_CHECKING:  # pragma: no cover - typing only
    from tasks.types import CameraObs

ArrayLike = Union[np.ndarray, torch.Tensor]

#: Depth values at or beyond this distance (metres) are treated as invalid (sky / far plane).
DEFAULT_MAX_DEPTH: float = 4.0
#: Depth values at or below this distance (metres) are invalid (no return / near plane).
DEFAULT_MIN_DEPTH: float = 0.0

__all__ = [
    "DEFAULT_MAX_DEPTH",
    "DEFAULT_MIN_DEPTH",
    "PointCloud",
    "valid_depth_mask",
    "backproject",
    "fuse_cameras",
    "deproject",
    "project",
]


@dataclass
class PointCloud:
    """A coloured, segmented world-frame point cloud.

    Attributes:
        points: (N, 3) world coordinates in metres.
        colours: (N, 3) RGB in [0, 1].
        seg: (N,) int32 PyBullet body unique id of each point (-1 background).
    """

    points: torch.Tensor
    colours: torch.Tensor
    seg: torch.Tensor

    def __len__(self) -> int:
        return int(self.points.shape[0])

    @property
    def device(self) -> torch.device:
        return self.points.device

    def to(self, device: torch.device | str) -> "PointCloud":
        return PointCloud(self.points.to(device), self.colours.to(device), self.seg.to(device))

    def select(self, mask: torch.Tensor) -> "PointCloud":
        """The sub-cloud where ``mask`` (N,) bool is true."""
        return PointCloud(self.points[mask], self.colours[mask], self.seg[mask])

    def of_body(self, body_id: int) -> "PointCloud":
        """The points whose segmentation id equals ``body_id`` (e.g. the object of interest)."""
        return self.select(self.seg == int(body_id))

    @staticmethod
    def concatenate(clouds: Sequence["PointCloud"]) -> "PointCloud":
        if len(clouds) == 0:
            raise ValueError("cannot concatenate an empty list of point clouds")
        return PointCloud(
            torch.cat([c.points for c in clouds], 0),
            torch.cat([c.colours for c in clouds], 0),
            torch.cat([c.seg for c in clouds], 0),
        )


def _as_tensor(x: ArrayLike, device: torch.device | str | None, dtype: torch.dtype | None) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        return x.to(device=device if device is not None else x.device, dtype=dtype or x.dtype)
    arr = np.asarray(x)
    t = torch.from_numpy(np.ascontiguousarray(arr))
    return t.to(device=device or "cpu", dtype=dtype or t.dtype)


@lru_cache(maxsize=16)
def _pixel_grid(height: int, width: int, device: str, dtype: torch.dtype) -> torch.Tensor:
    """(H*W, 3) homogeneous pixel coordinates [u, v, 1] in row-major (row, column) order."""
    v, u = torch.meshgrid(
        torch.arange(height, dtype=dtype, device=device),
        torch.arange(width, dtype=dtype, device=device),
        indexing="ij",
    )
    return torch.stack([u, v, torch.ones_like(u)], -1).reshape(-1, 3)


def valid_depth_mask(
    depth: torch.Tensor, min_depth: float = DEFAULT_MIN_DEPTH, max_depth: float = DEFAULT_MAX_DEPTH
) -> torch.Tensor:
    """True where ``min_depth < depth < max_depth`` and depth is finite (NaN/inf compare false)."""
    return torch.isfinite(depth) & (depth > min_depth) & (depth < max_depth)


def _np64(x: ArrayLike) -> np.ndarray:
    return np.asarray(x.detach().cpu() if isinstance(x, torch.Tensor) else x, np.float64)


def _camera_matrix(intrinsics: ArrayLike, extrinsics: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """``(R @ K^-1, t)`` in float64: world point = ``d * (R K^-1) [u, v, 1] + t``."""
    K = _np64(intrinsics)
    T = _np64(extrinsics)
    return T[:3, :3] @ np.linalg.inv(K), T[:3, 3].copy()


def backproject(
    camera: "CameraObs",
    *,
    min_depth: float = DEFAULT_MIN_DEPTH,
    max_depth: float = DEFAULT_MAX_DEPTH,
    device: torch.device | str | None = None,
    dtype: torch.dtype = torch.float32,
) -> PointCloud:
    """Lift every valid depth pixel of one camera to a world point.

    Pixels whose depth is non-finite, ``<= min_depth`` or ``>= max_depth`` are dropped.
    The surviving points keep row-major pixel order.

    Args:
        camera: a :class:`tasks.types.CameraObs` (rgb (H,W,3) uint8, depth (H,W) metres,
            seg (H,W) int32, intrinsics K, extrinsics camera-to-world); numpy or torch arrays.
        device: where to compute and return (default: the depth tensor's device, else CPU).
        dtype: floating dtype of points and colours.

    Returns:
        :class:`PointCloud` with N = number of valid pixels.
    """
    if device is None:
        device = camera.depth.device if isinstance(camera.depth, torch.Tensor) else "cpu"
    device = torch.device(device)
    depth = _as_tensor(camera.depth, device, dtype)
    height, width = depth.shape
    depth = depth.reshape(-1)
    valid = valid_depth_mask(depth, min_depth, max_depth)
    idx = valid.nonzero().squeeze(1)

    M, t = _camera_matrix(camera.intrinsics, camera.extrinsics)
    M_t = torch.as_tensor(M.T, dtype=dtype, device=device)
    t_t = torch.as_tensor(t, dtype=dtype, device=device)
    pix = _pixel_grid(int(height), int(width), str(device), dtype).index_select(0, idx)
    d = depth.index_select(0, idx).unsqueeze(1)
    points = torch.addmm(t_t, pix * d, M_t)  # (N,3) = t + (d*[u,v,1]) @ (R K^-1)^T

    rgb = _as_tensor(camera.rgb, device, None).reshape(-1, 3).index_select(0, idx)
    colours = rgb.to(dtype) / 255.0 if not torch.is_floating_point(rgb) else rgb.to(dtype)
    seg = _as_tensor(camera.seg, device, torch.int32).reshape(-1).index_select(0, idx)
    return PointCloud(points, colours, seg)


def fuse_cameras(
    cameras: Mapping[str, "CameraObs"] | Sequence["CameraObs"],
    names: Sequence[str] | None = None,
    *,
    min_depth: float = DEFAULT_MIN_DEPTH,
    max_depth: float = DEFAULT_MAX_DEPTH,
    device: torch.device | str | None = None,
    dtype: torch.dtype = torch.float32,
) -> PointCloud:
    """Back-project and concatenate the selected cameras into one world-frame cloud.

    Args:
        cameras: ``Observation.cameras`` (name -> CameraObs) or a plain sequence of cameras.
        names: for a mapping, which cameras to fuse and in what order (default: all, in the
            mapping's order). A KeyError names a missing camera. Must be None for a sequence.
    """
    if isinstance(cameras, Mapping):
        selected = [cameras[n] for n in (names if names is not None else list(cameras.keys()))]
    else:
        if names is not None:
            raise ValueError("names selects cameras of a mapping; got a sequence of cameras")
        selected = list(cameras)
    if not selected:
        raise ValueError("no cameras selected")
    clouds = [
        backproject(c, min_depth=min_depth, max_depth=max_depth, device=device, dtype=dtype)
        for c in selected
    ]
    return clouds[0] if len(clouds) == 1 else PointCloud.concatenate(clouds)


def deproject(
    uv: ArrayLike,
    depth: ArrayLike,
    intrinsics: ArrayLike,
    extrinsics: ArrayLike,
    *,
    dtype: torch.dtype = torch.float64,
) -> torch.Tensor:
    """World points (N, 3) of pixels ``uv`` (N, 2) = (column, row) at camera-z depth ``depth`` (N,).

    Sub-pixel ``uv`` are allowed (e.g. a segmentation mask's centroid). Float64 by default.
    """
    uv_t = _as_tensor(uv, None, dtype).reshape(-1, 2)
    d = _as_tensor(depth, uv_t.device, dtype).reshape(-1, 1)
    M, t = _camera_matrix(intrinsics, extrinsics)
    pix = torch.cat([uv_t, torch.ones_like(uv_t[:, :1])], 1)
    return (pix * d) @ torch.as_tensor(M.T, dtype=dtype, device=uv_t.device) + torch.as_tensor(
        t, dtype=dtype, device=uv_t.device
    )


def project(
    points: ArrayLike,
    intrinsics: ArrayLike,
    extrinsics: ArrayLike,
    *,
    dtype: torch.dtype = torch.float64,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Project world points (N, 3) into a camera.

    Returns:
        ``(uv, depth)``: (N, 2) pixel coordinates (column, row) and (N,) camera-frame z.
        Points behind the camera have depth <= 0 (their uv is meaningless).
    """
    p = _as_tensor(points, None, dtype).reshape(-1, 3)
    K = torch.as_tensor(_np64(intrinsics), dtype=dtype, device=p.device)
    T = torch.as_tensor(_np64(extrinsics), dtype=dtype, device=p.device)
    R, t = T[:3, :3], T[:3, 3]
    p_cam = (p - t) @ R  # R^T (p - t), row-vector form
    z = p_cam[:, 2]
    uvw = p_cam @ K.T
    uv = uvw[:, :2] / uvw[:, 2:3]
    return uv, z
