"""Timing of fuse + voxelise: the torch implementation beside the numpy reference, same run.

``bench_voxelize`` is a library function (the harness wraps it in its CLI / reports). It builds
a synthetic three-camera observation (:func:`synthetic.default_rig`) holding about ``n_points``
valid pixels, then for each grid size ``V`` times, with ``torch.set_num_threads(1)``:

* ``fuse``: back-projection + fusion of the cameras (torch :func:`pointcloud.fuse_cameras` vs
  :func:`reference.fuse_cameras_numpy`);
* ``voxelize``: the (10, V, V, V) grid of the fused cloud over the full 2 m scene
  (:func:`voxel.voxelize` vs :func:`reference.voxelize_numpy`);

and checks the two grids agree (computed from the same float32 cloud). Times are medians in ms.
``voxelize_ms["torch_out"]`` is the torch call writing into a preallocated ``out=`` buffer: for
V = 100 most of the difference to ``"torch"`` is the page faults of a fresh 40 MB output.
"""
from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch

from .pointcloud import fuse_cameras
from .reference import fuse_cameras_numpy, voxelize_numpy
from .synthetic import default_rig
from .voxel import SCENE_CENTRE, SCENE_SIZE_X, bounds_for, voxelize

__all__ = ["bench_voxelize"]


def _median_ms(fn: Callable[[], Any], repeats: int, warmup: int = 2) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e3)


def bench_voxelize(
    n_points: int = 3 * 128 * 128,
    sizes: Sequence[int] = (50, 100),
    repeats: int = 20,
    *,
    n_cameras: int = 3,
    alpha: float = 1.0,
    scene_centre: Sequence[float] = SCENE_CENTRE,
    x: float = SCENE_SIZE_X,
    threads: int = 1,
    device: str = "cpu",
    seed: int = 0,
) -> dict[str, Any]:
    """Time fuse + voxelise (torch vs numpy) for each ``V`` in ``sizes``.

    Args:
        n_points: pixels in total; each of the ``n_cameras`` (3: front + two wrists) is a square
            image of ``round(sqrt(n_points / n_cameras))`` pixels a side.
        alpha: crop fraction of the bounds (1 = the full ``x`` m scene, centred on ``scene_centre``).
        threads: torch intra-op threads during the run (restored afterwards).
        device: torch device for the torch implementation ("cuda" synchronises around each call).

    Returns:
        ``{"n_points", "n_valid", "n_inside", "threads", "device", "torch_version",
        "fuse_ms": {"torch", "numpy"}, "sizes": {V: {"voxelize_ms": {"torch", "torch_out", "numpy"},
        "total_ms": {"torch", "numpy"}, "speedup", "occupied", "max_abs_diff",
        "occupancy_equal"}}}``.
    """
    side = max(1, int(round(math.sqrt(n_points / n_cameras))))
    rig = default_rig(side, side, plane_z=float(scene_centre[2]), seed=seed)
    if not 1 <= n_cameras <= len(rig):
        raise ValueError(f"the synthetic rig has {len(rig)} cameras, asked for {n_cameras}")
    cams = dict(list(rig.items())[:n_cameras])
    bounds = bounds_for(alpha, None, x=x, scene_centre=scene_centre)
    is_cuda = device.startswith("cuda")

    def sync() -> None:
        if is_cuda:
            torch.cuda.synchronize()

    prev_threads = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        cloud = fuse_cameras(cams, device=device)

        def torch_fuse() -> None:
            fuse_cameras(cams, device=device)
            sync()

        result: dict[str, Any] = {
            "n_points": int(n_cameras * side * side),
            "n_valid": len(cloud),
            "n_inside": int(bounds.contains(cloud.points.cpu().numpy()).sum()),
            "threads": threads,
            "device": device,
            "torch_version": torch.__version__,
            "fuse_ms": {
                "torch": _median_ms(torch_fuse, repeats),
                "numpy": _median_ms(lambda: fuse_cameras_numpy(cams), repeats),
            },
            "sizes": {},
        }
        pts_np = cloud.points.cpu().numpy()
        col_np = cloud.colours.cpu().numpy()
        for V in sizes:

            def torch_vox() -> None:
                voxelize(cloud.points, cloud.colours, bounds, V)
                sync()

            buffer = torch.empty((1, 10, V, V, V), dtype=cloud.points.dtype, device=device)

            def torch_vox_out() -> None:
                voxelize(cloud.points, cloud.colours, bounds, V, out=buffer)
                sync()

            t_ms = _median_ms(torch_vox, repeats)
            t_out_ms = _median_ms(torch_vox_out, repeats)
            n_ms = _median_ms(lambda: voxelize_numpy(pts_np, col_np, bounds, V), repeats)
            grid_t = voxelize(cloud.points, cloud.colours, bounds, V).cpu().numpy()
            grid_n = voxelize_numpy(pts_np, col_np, bounds, V)
            result["sizes"][int(V)] = {
                "voxelize_ms": {"torch": t_ms, "torch_out": t_out_ms, "numpy": n_ms},
                "total_ms": {
                    "torch": result["fuse_ms"]["torch"] + t_ms,
                    "numpy": result["fuse_ms"]["numpy"] + n_ms,
                },
                "speedup": n_ms / t_ms if t_ms > 0 else float("inf"),
                "occupied": int(grid_t[9].sum()),
                "max_abs_diff": float(np.abs(grid_t - grid_n).max()),
                "occupancy_equal": bool(np.array_equal(grid_t[9], grid_n[9])),
            }
    finally:
        torch.set_num_threads(prev_threads)
    return result
