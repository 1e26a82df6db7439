"""Plain-numpy reference implementations of back-projection, fusion and voxelisation.

Written independently of the torch code (per-pixel pinhole formula, per-channel
``np.bincount``) so that tests and :func:`methods.perception.bench.bench_voxelize` can check the
torch implementation against it and time the two side by side. The voxel index is computed in
the points' float32 dtype with the same ``lo``/``res`` values (:func:`voxel.bounds_arrays`), so on
identical float32 input the two produce identical occupancy and features equal to float32
rounding.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np

from .pointcloud import DEFAULT_MAX_DEPTH, DEFAULT_MIN_DEPTH
from .voxel import NUM_VOXEL_FEATURES, BoundsLike, bounds_arrays

if TYPE_CHECKING:  # pragma: no cover
    from tasks.types import CameraObs

__all__ = ["backproject_numpy", "fuse_cameras_numpy", "voxelize_numpy"]


def backproject_numpy(
    camera: "CameraObs", min_depth: float = DEFAULT_MIN_DEPTH, max_depth: float = DEFAULT_MAX_DEPTH
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(points (N,3) float32, colours (N,3) float32 in [0,1], seg (N,) int32)`` of valid pixels."""
    depth = np.asarray(camera.depth, np.float64)
    K = np.asarray(camera.intrinsics, np.float64)
    T = np.asarray(camera.extrinsics, np.float64)
    rows, cols = np.indices(depth.shape)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(depth) & (depth > min_depth) & (depth < max_depth)
    u, v, d = cols[valid].astype(np.float64), rows[valid].astype(np.float64), depth[valid]
    fx, fy, cx, cy, skew = K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]
    y_c = (v - cy) / fy * d
    x_c = ((u - cx) * d - skew * y_c) / fx
    p_cam = np.stack([x_c, y_c, d], 1)
    p_world = p_cam @ T[:3, :3].T + T[:3, 3]
    colours = np.asarray(camera.rgb)[valid].astype(np.float32) / np.float32(255.0)
    seg = np.asarray(camera.seg)[valid].astype(np.int32)
    return p_world.astype(np.float32), colours, seg


def fuse_cameras_numpy(
    cameras: Mapping[str, "CameraObs"] | Sequence["CameraObs"],
    names: Sequence[str] | None = None,
    min_depth: float = DEFAULT_MIN_DEPTH,
    max_depth: float = DEFAULT_MAX_DEPTH,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Concatenation of :func:`backproject_numpy` over the selected cameras."""
    if isinstance(cameras, Mapping):
        selected = [cameras[n] for n in (names if names is not None else list(cameras))]
    else:
        selected = list(cameras)
    parts = [backproject_numpy(c, min_depth, max_depth) for c in selected]
    return tuple(np.concatenate([p[i] for p in parts], 0) for i in range(3))  # type: ignore[return-value]


def voxelize_numpy(points: np.ndarray, colours: np.ndarray, bounds: BoundsLike, V: int) -> np.ndarray:
    """Reference (10, V, V, V) float32 grid of one cloud; see :mod:`methods.perception.voxel`."""
    p = np.asarray(points, np.float32).reshape(-1, 3)
    c = np.asarray(colours)
    c = (c.astype(np.float32) / np.float32(255.0) if c.dtype == np.uint8 else c.astype(np.float32)).reshape(-1, 3)
    lo64, res64 = bounds_arrays(bounds, V)
    lo, res = lo64[0].astype(np.float32), res64[0].astype(np.float32)
    with np.errstate(invalid="ignore"):
        q = np.floor((p - lo) / res)
        inside = np.all((q >= 0) & (q < V), axis=1)
    q = q[inside].astype(np.int64)
    lin = np.ravel_multi_index((q[:, 0], q[:, 1], q[:, 2]), (V, V, V))
    M = V**3
    count = np.bincount(lin, minlength=M).astype(np.float64)
    out = np.zeros((NUM_VOXEL_FEATURES, M), np.float64)
    feats = np.concatenate([p[inside], c[inside]], 1).astype(np.float64)
    for ch in range(6):
        out[ch] = np.bincount(lin, weights=feats[:, ch], minlength=M)
    occupied = count > 0
    out[:6, occupied] /= count[occupied]
    i, j, k = np.unravel_index(np.arange(M), (V, V, V))
    out[6], out[7], out[8] = i / V, j / V, k / V
    out[9] = occupied
    return out.reshape(NUM_VOXEL_FEATURES, V, V, V).astype(np.float32)
