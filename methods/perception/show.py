"""What the policy sees, as PNGs: the front image with the detection's box and mask drawn, and the
full-scene and cropped voxel grids rendered in 3-D (matplotlib)."""
from __future__ import annotations

import os

import numpy as np


def _voxel_figure(grid, title: str, path: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    g = grid.numpy() if hasattr(grid, "numpy") else np.asarray(grid)
    occ = g[9] > 0
    rgb = np.clip(np.moveaxis(g[3:6], 0, -1), 0, 1)
    colours = np.concatenate([rgb, np.ones(rgb.shape[:-1] + (1,))], -1)
    fig = plt.figure(figsize=(5, 5))
    ax = fig.add_subplot(projection="3d")
    ax.voxels(occ, facecolors=colours, edgecolor=None)
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_zlabel("z")
    ax.view_init(elev=35, azim=200)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def show(task: str, seed: int, out_dir: str, *, alpha: float | None = None, detector: str = "sim_mask",
         voxel_size: int = 50, acting_arm: str | None = None, image_size: int = 128, detector_config=None,
         sim: str = "pybullet") -> list[str]:
    """Writes front.png (box + mask), voxels_full.png, voxels_crop.png; returns their paths."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.patches as patches
    import matplotlib.pyplot as plt

    import tasks
    from methods.perception import assign_roles, bounds_for, fuse_cameras, make_detector, voxelize
    from methods.perception.detection import TASK_QUERY
    from methods.perception.voxel import PAPER_ALPHA

    os.makedirs(out_dir, exist_ok=True)
    env = tasks.make(task, seed=seed, acting_arm=acting_arm, image_size=image_size, sim=sim)
    try:
        obs, _ = env.reset()
        det = make_detector(detector, stand_in=env.stand_in, **(detector_config or {})).detect(obs, TASK_QUERY[task])
        acting = assign_roles(task, det)
        a = alpha if alpha is not None else PAPER_ALPHA[task]
        cloud = fuse_cameras(obs.cameras)
        full = voxelize(cloud.points, cloud.colours, bounds_for(1.0), voxel_size)
        crop = voxelize(cloud.points, cloud.colours, bounds_for(a, det.centroid), voxel_size)
        err = float(np.linalg.norm(det.centroid - env.privileged().object_position))
        fig, ax = plt.subplots(figsize=(5, 5))
        ax.imshow(obs.cameras["front"].rgb)
        if det.mask.any():
            overlay = np.zeros(det.mask.shape + (4,))
            overlay[det.mask] = (0.0, 1.0, 1.0, 0.45)
            ax.imshow(overlay)
        x0, y0, x1, y1 = det.box
        ax.add_patch(patches.Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, color="yellow", lw=1.5))
        ax.set_title(f"{task} seed {seed}: {detector} ({TASK_QUERY[task]!r}), acting {acting} "
                     f"(label {env.task.acting_arm}); centroid error {err * 100:.1f} cm", fontsize=7)
        ax.axis("off")
        paths = [os.path.join(out_dir, n) for n in ("front.png", "voxels_full.png", "voxels_crop.png")]
        fig.savefig(paths[0], dpi=110, bbox_inches="tight")
        plt.close(fig)
        _voxel_figure(full, f"full scene: 2 m cube, {voxel_size}^3 voxels ({voxel_size / 2:.0f} per m)", paths[1])
        _voxel_figure(crop, f"crop: alpha={a:g} ({2 * a:.2f} m cube), {voxel_size}^3 voxels "
                            f"({voxel_size / (2 * a):.0f} per m)", paths[2])
        return paths
    finally:
        env.close()
