"""The keyframe-replay oracle: the ceiling of VoxAct-B's action space on a task.

Each demo's own keyframes are replayed on the demo's layout in the rollout's schedule (the
stabilizing arm's k-th keyframe, then the acting arm's k-th), every target snapped as a perfect
policy would predict it: the position to the centre of its voxel in the crop (or the full scene)
and the rotation to its 5-degree bins. A failure here is one no amount of training can fix; it is
the action space (voxel size, bins), the executor or the task's tolerance. The replay runs through
``env.step`` under the official rollout rules: 25 actions in all, success checked during motion,
a failed motion ends the episode (its cause is the result's ``failure``). The demo's starting
state (its unrecorded start-noise move) is not replayed: the arms start at HOME, as in
evaluation.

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
from tasks.demos import check_schema


def moving_keyframes(keyframes, poses, gripper_open, tol: float = 0.005, rot_tol: float = 0.09) -> list[int]:
    """The keyframes whose pose or gripper state differs from the previous kept one's (and from
    the arm's pose at frame 0)."""
    out, prev = [], 0
    for k in keyframes:
        d = np.linalg.norm(poses[k, :3] - poses[prev, :3])
        r = 2 * np.arccos(min(1.0, abs(float(poses[k, 3:7] @ poses[prev, 3:7]))))
        if d > tol or r > rot_tol or (gripper_open[k] >= 0.5) != (gripper_open[prev] >= 0.5):
            out.append(int(k))
            prev = k
    return out


def replay_keyframes(path: str, voxel_size: int | None = 50, crop: bool = True, alpha: float | None = None,
                     rotation_resolution: int | None = 5, episodes=None,
                     merge_repeated_keyframes: bool = False, time_order: bool = True) -> list[dict]:
    """Replays the episodes of a demo file; ``voxel_size=None`` keeps the exact positions and
    ``rotation_resolution=None`` the exact rotations; ``merge_repeated_keyframes`` replays the
    keyframes a policy trained with that option learns. ``time_order`` (a perfect policy under the
    official alternating schedule): each arm replays only the keyframes that move it, and on its
    turn an arm whose next one comes later in the demo than the other arm's next one, or that has
    none left, stays where it is (the turn is spent, as in a rollout); without it the k-th
    keyframes are paired blindly. Returns one dict per episode."""
    from tasks.env import BimanualEnv
    from tasks.types import PoseAction
    out = []
    with h5py.File(path, "r") as f:
        check_schema(f, path)
        task, sim = f.attrs["task"], str(f.attrs["sim"])
        names = sorted(k for k in f if k.startswith("episode_"))
        if episodes is not None:
            names = [names[i] for i in episodes]
        for name in names:
            ep = f[name]
            acting = ep.attrs["acting_arm"]
            stab = "right" if acting == "left" else "left"
            env = BimanualEnv(task, seed=int(ep.attrs["seed"]), acting_arm=acting, cameras=("front",), image_size=32,
                              sim=sim)
            try:
                env.reset()
                b = bounds_for(alpha or PAPER_ALPHA[task], ep["object_position"][0]) if crop else bounds_for(1.0)
                kfs = {a: [int(k) for k in ep[f"keyframes/{a}"][()]] for a in ("left", "right")}
                if merge_repeated_keyframes:
                    kfs = {a: merge(v, ep[f"arms/{a}/gripper_pose"][()], ep[f"arms/{a}/gripper_open"][()])
                           for a, v in kfs.items()}
                def action(arm: str, k: int) -> PoseAction:
                    pose = ep[f"arms/{arm}/gripper_pose"][k]
                    p, q = pose[:3], pose[3:]
                    if voxel_size:
                        p = voxel_index_to_point(point_to_voxel_index(p, b, voxel_size), b, voxel_size)
                    if rotation_resolution:
                        q = rotation_from_bins(rotation_bins(q, rotation_resolution), rotation_resolution)
                    return PoseAction(position=np.asarray(p, float), quaternion=np.asarray(q, float),
                                      gripper_open=bool(ep[f"arms/{arm}/gripper_open"][k] >= 0.5),
                                      collide=bool(ep[f"actions/{arm}/collide"][k]))

                if time_order:    # only the keyframes that move: holding needs no target of its own
                    kfs = {a: moving_keyframes(v, ep[f"arms/{a}/gripper_pose"][()], ep[f"arms/{a}/gripper_open"][()])
                           for a, v in kfs.items()}
                nxt, turn, done = {"left": 0, "right": 0}, 0, False
                while not done and any(nxt[a] < len(kfs[a]) for a in kfs):
                    arm = (stab, acting)[turn % 2]
                    other = acting if arm == stab else stab
                    turn += 1
                    mine = kfs[arm][nxt[arm]] if nxt[arm] < len(kfs[arm]) else None
                    theirs = kfs[other][nxt[other]] if nxt[other] < len(kfs[other]) else None
                    if not time_order and mine is None:
                        continue
                    if mine is None or (time_order and theirs is not None and theirs < mine):
                        p, q = env.scene.grasp_pose(arm)     # a perfect policy stays: it spends the action
                        act = PoseAction(p, q, gripper_open=bool(env.scene.arms[arm].gripper_cmd >= 0.5))
                    else:
                        act = action(arm, mine)
                        nxt[arm] += 1
                    _, _, terminated, truncated, _ = env.step({arm: act, other: None})
                    done = terminated or truncated
                failure = env.failure or env.task.unmet() or "success"
                out.append({"episode": name, "acting_arm": acting, "keyframes": {a: len(v) for a, v in kfs.items()},
                            "actions": int(env.keyframe_steps), "success": failure == "success", "failure": failure})
            finally:
                env.close()
    return out
