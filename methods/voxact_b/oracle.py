"""The keyframe-replay oracle: the ceiling of VoxAct-B's action space on a task.

Each demo's own keyframes are replayed on the demo's layout in the rollout's schedule (the
stabilizing arm's k-th keyframe, then the acting arm's k-th), every target snapped as a perfect
policy would predict it: the position to the centre of its voxel in the crop (or the full scene)
and the rotation to its 5-degree bins. A failure here is one no amount of training can fix; it is
the action space (voxel size, bins), the executor or the task's tolerance.

Measured with it (10 open_drawer demos): with a contact test for the cabinet-top stabilization,
the snapped replay at 50^3 over the 0.8 m crop succeeded 4 of 10 times (the hand hovered up to
half a voxel above the top); with the paper's proximity sensor, 10 of 10, and 8 of 10 at 50^3
over the full 2 m scene (4 cm voxels).
"""
from __future__ import annotations

import h5py
import numpy as np

from methods.perception.voxel import PAPER_ALPHA, bounds_for, point_to_voxel_index, voxel_index_to_point
from methods.voxact_b.data import merge_repeated_keyframes as merge, rotation_bins, rotation_from_bins


def replay_keyframes(path: str, voxel_size: int | None = 50, crop: bool = True, alpha: float | None = None,
                     rotation_resolution: int | None = 5, episodes=None,
                     merge_repeated_keyframes: bool = False) -> list[dict]:
    """Replays the episodes of a demo file; ``voxel_size=None`` keeps the exact positions and
    ``rotation_resolution=None`` the exact rotations; ``merge_repeated_keyframes`` replays the
    keyframes a policy trained with that option learns. Returns one dict per episode."""
    from tasks.env import BimanualEnv
    from tasks.types import PoseAction
    out = []
    with h5py.File(path, "r") as f:
        task = f.attrs["task"]
        names = sorted(k for k in f if k.startswith("episode_"))
        if episodes is not None:
            names = [names[i] for i in episodes]
        for name in names:
            ep = f[name]
            acting = ep.attrs["acting_arm"]
            stab = "right" if acting == "left" else "left"
            env = BimanualEnv(task, seed=int(ep.attrs["seed"]), acting_arm=acting, cameras=("front",), image_size=32)
            try:
                env.reset()
                b = bounds_for(alpha or PAPER_ALPHA[task], ep["object_position"][0]) if crop else bounds_for(1.0)
                kfs = {a: [int(k) for k in ep[f"keyframes/{a}"][()]] for a in ("left", "right")}
                if merge_repeated_keyframes:
                    kfs = {a: merge(v, ep[f"arms/{a}/gripper_pose"][:, :3], ep[f"arms/{a}/gripper_open"][()])
                           for a, v in kfs.items()}
                for j in range(max(len(v) for v in kfs.values())):
                    for arm in (stab, acting):
                        if j >= len(kfs[arm]):
                            continue
                        k = kfs[arm][j]
                        pose = ep[f"arms/{arm}/gripper_pose"][k]
                        p, q = pose[:3], pose[3:]
                        if voxel_size:
                            p = voxel_index_to_point(point_to_voxel_index(p, b, voxel_size), b, voxel_size)
                        if rotation_resolution:
                            q = rotation_from_bins(rotation_bins(q, rotation_resolution), rotation_resolution)
                        act = PoseAction(position=np.asarray(p, float), quaternion=np.asarray(q, float),
                                         gripper_open=bool(ep[f"arms/{arm}/gripper_open"][k] >= 0.5),
                                         collide=bool(ep[f"actions/{arm}/collide"][k]))
                        env.executor.execute_keyframe({arm: act, acting if arm == stab else stab: None})
                out.append({"episode": name, "acting_arm": acting, "keyframes": {a: len(v) for a, v in kfs.items()},
                            "success": bool(env.task.success())})
            finally:
                env.close()
    return out
